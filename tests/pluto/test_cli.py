"""The ``pluto`` command line, run as a user would (real files, real exit codes)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pluto.cli import main


def test_data_check_reports_every_problem_and_fails(
    small_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "set"
    shutil.copytree(small_set, root)
    acc = root / "raw" / "train" / "subject_01" / "accelerometer.csv"
    lines = acc.read_text().splitlines(keepends=True)
    lines[10] = " ".join([*lines[10].split()[:2], "nan", *lines[10].split()[3:]]) + "\n"
    lines[20] = "1 2 3\n"
    acc.write_text("".join(lines))
    (root / "md" / "test" / "subject_02" / "gt.csv").unlink()
    assert main(["data", "check", str(root)]) == 1
    out = capsys.readouterr().out
    assert "accelerometer.csv:11: error: field 'ax': nan is not a finite number" in out
    assert "accelerometer.csv:21: error: expected 5 fields" in out
    assert "gt.csv: error: missing file" in out
    assert "3 errors" in out


def test_data_check_clean_set_passes(small_set: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "check", str(small_set)]) == 0
    assert " 0 errors" in capsys.readouterr().out


def test_data_info_table_and_json(small_set: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "info", str(small_set)]) == 0
    out = capsys.readouterr().out
    assert "train/subject_01" in out and "test/subject_02" in out and "lat50 ms" in out
    assert main(["data", "info", str(small_set / "raw" / "test" / "subject_02"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 1 and rows[0]["name"] == "subject_02" and rows[0]["imu_rate_hz"] > 490


def test_bad_input_is_one_line_and_exit_code_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "pluto.cli", "data", "info", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "no Pluto subjects found" in proc.stderr


def test_synth_md_and_demo_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "synth"
    assert main(["data", "synth", "--out", str(out), "--subjects", "2", "--minutes", "0.5"]) == 0
    assert (out / "synth.json").is_file()
    assert main(["data", "synth", "--out", str(out), "--subjects", "2", "--minutes", "0.5"]) == 2
    assert main(["data", "md", str(out / "raw"), "--out", str(tmp_path / "conv")]) == 0
    assert (tmp_path / "conv" / "md" / "test" / "subject_02" / "gt.csv").is_file()
    capsys.readouterr()
    assert main(["demo", "--quick", "--out", str(tmp_path / "demo")]) == 0
    text = capsys.readouterr().out
    assert "not built yet" in text
    assert "hardware-in-the-loop" in text and "identical detector states and trajectory" in text
    assert (tmp_path / "demo" / "data" / "md" / "test").is_dir()
    listed = [line.split()[-1].rstrip("/") for line in text.split("written:")[1].splitlines()
              if line.strip()]
    assert listed and all(Path(p).exists() for p in listed)
    from pluto.demo import DEFAULT_REAL_DATA

    report = (tmp_path / "demo" / "report" / "report.md").read_text()
    # run from the checkout: the real recordings beside it go into the report when present
    assert ("Real-data sanity check" in report) == DEFAULT_REAL_DATA.is_dir()
    assert ("real data, walking" in text) == DEFAULT_REAL_DATA.is_dir()


def test_eval_with_a_missing_real_data_folder_is_a_one_line_error(tmp_path: Path) -> None:
    out = tmp_path / "synth"
    assert main(["data", "synth", "--out", str(out), "--subjects", "2", "--minutes", "0.5"]) == 0
    proc = subprocess.run(
        [sys.executable, "-m", "pluto.cli", "eval", "--data", str(out), "--out",
         str(tmp_path / "rep"), "--sequences", "2", "--real-data", str(tmp_path / "nowhere")],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "nowhere: real-data folder not found" in proc.stderr
