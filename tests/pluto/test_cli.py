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
    assert "[4/6] firmware simulation" in text and "cortex-m4f-84" in text
    for prof in ("cortex-m4f-168", "cortex-m4f-84"):
        assert (tmp_path / "demo" / "sim" / prof / "timing.json").is_file()
        assert (tmp_path / "demo" / "sim" / prof / "trace.json").is_file()
    assert "hardware-in-the-loop" in text and "identical detector states and trajectory" in text
    assert (tmp_path / "demo" / "data" / "md" / "test").is_dir()
    listed = [line.split()[-1].rstrip("/") for line in text.split("written:")[1].splitlines()
              if line.strip()]
    assert listed and all(Path(p).exists() for p in listed)
    from pluto.demo import DEFAULT_REAL_DATA

    _key_figures_are_plausible(tmp_path / "demo", text)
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


def test_demo_refuses_a_folder_it_did_not_write(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    mine = tmp_path / "mine"
    (mine / "data").mkdir(parents=True)
    (mine / "data" / "thesis.tex").write_text("keep me")
    assert main(["demo", "--quick", "--out", str(mine)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "was not written by `pluto demo`" in err and "--force" in err
    assert [p.name for p in mine.rglob("*")] == ["data", "thesis.tex"]
    taken = tmp_path / "file"
    taken.write_text("x")
    assert main(["demo", "--quick", "--out", str(taken)]) == 2
    assert "names an existing file" in capsys.readouterr().err


def test_demo_accepts_its_own_folder_and_force(tmp_path: Path) -> None:
    from pluto import demo

    own = tmp_path / "own"
    own.mkdir()
    (own / demo.MARKER).write_text("{}")
    (own / "report").mkdir()
    demo.check_out(own)  # an earlier demo's folder: replaced stage by stage
    other = tmp_path / "other"
    other.mkdir()
    (other / "x").write_text("x")
    demo.check_out(other, force=True)
    demo.check_out(tmp_path / "new")


def test_oserror_and_valueerror_at_the_boundary_are_one_line_naming_the_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from pluto.recordings import info

    def denied(path: Path) -> list[info.SubjectInfo]:
        raise PermissionError(13, "Permission denied", str(path / "raw" / "x.csv"))

    monkeypatch.setattr(info, "dataset_info", denied)
    assert main(["data", "info", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == f"pluto: error: {tmp_path}/raw/x.csv: Permission denied\n"

    def bad_value(path: Path) -> list[info.SubjectInfo]:
        raise ValueError("could not convert string to float: 'x'\nmore detail")

    monkeypatch.setattr(info, "dataset_info", bad_value)
    assert main(["data", "info", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == (f"pluto: error: {tmp_path}: ValueError: could not convert string to "
                   "float: 'x'\n")
    monkeypatch.setenv("PLUTO_TRACEBACK", "1")
    with pytest.raises(ValueError, match="could not convert"):
        main(["data", "info", str(tmp_path)])


def _key_figures_are_plausible(out: Path, text: str) -> None:
    """The quick demo's figures (measured, seed 0: Otsu 0.724; TCN fp32 0.571, int8 0.569;
    drift KF+STF 68 %, oracle+STF 42 %; flash 34,592 B, RAM 11,184 B). The quick demo
    trains for one epoch, so its networks are near chance; what must hold regardless is
    checked here: the classical detector's range, int8 fidelity and kernel exactness, the
    tracking-failure experiment's direction, and an MCU-sized payload."""
    rep = json.loads((out / "report" / "report.json").read_text())
    acc = {d["name"]: d["classification"]["accuracy"] for d in rep["detectors"]}
    assert set(acc) >= {"Otsu", "TCN (ORT)", "TCN int8 (ORT)", "TCN int8 (kernels)",
                        "Pluto fp32 (ORT)", "Pluto int8 (kernels)"}, acc
    for name, value in acc.items():
        assert f"{name:22s} accuracy {value:.3f}" in text  # printed as key figures
    assert 0.65 <= acc["Otsu"] <= 0.85, acc
    assert acc["TCN int8 (kernels)"] == acc["TCN int8 (ORT)"]  # bit-exact kernels
    assert abs(acc["TCN int8 (ORT)"] - acc["TCN (ORT)"]) <= 0.02, acc
    drift = {r["condition"]: r["mean_pct"] for r in rep["drift"]}
    assert drift["KF, STF"] > 10 * drift["KF, no STF"], drift  # tracking failure hurts
    assert drift["Oracle, STF"] < drift["KF, STF"], drift  # true stillness helps
    model = json.loads((out / "artifacts" / "pluto" / "model_report.json").read_text())
    assert model["accuracy"]["label_agreement"] >= 0.95, model["accuracy"]
    flash = model["totals"]["flash_bytes"]["total"]
    ram = model["totals"]["activation_ram_bytes"]["total"]
    assert 10_000 < flash < 256_000 and 1_000 < ram < 64_000, (flash, ram)
    assert f"flash {flash:,} B, activation RAM {ram:,} B" in text
