"""Importing the real ClassyGlass head-IMU recordings (../shared/data)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pluto.cli import main
from pluto.recordings import dataset, importers
from pluto.runtime.errors import RecordingFormatError

SRC = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "classyglass_head_imu"
needs_data = pytest.mark.skipif(not SRC.is_dir(), reason="../shared/data not present")


@needs_data
def test_import_units_clock_and_labels(tmp_path: Path) -> None:
    subjects = importers.import_classyglass(SRC, tmp_path)
    assert [s.activity for s in subjects] == ["sitting", "standing_head_turns", "walking"]
    for s in subjects:
        raw = dataset.read_raw_subject(tmp_path / "raw" / "test" / s.name)
        g = np.median(np.linalg.norm(raw.accel_m_s2.values, axis=1))
        assert 9.3 < g < 10.3  # m/s², gravity included
        assert np.array_equal(raw.gyro_rad_s.t_s, raw.accel_m_s2.t_s)
        assert raw.mocap is None and raw.temperature_c is None
        assert raw.mag_ut is not None
        assert 100 < np.median(np.linalg.norm(raw.mag_ut.values, axis=1)) < 500  # µT, hard iron
        meta = json.loads((tmp_path / "raw" / "test" / s.name / "source.json").read_text())
        assert meta["data"] == "real" and meta["activity"] == s.activity
    walk = dataset.read_raw_subject(tmp_path / "raw" / "test" / subjects[2].name)
    sit = dataset.read_raw_subject(tmp_path / "raw" / "test" / subjects[0].name)
    assert np.std(np.linalg.norm(walk.accel_m_s2.values, axis=1)) > 5 * np.std(
        np.linalg.norm(sit.accel_m_s2.values, axis=1)
    )


@needs_data
def test_resampling_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["data", "import", "classyglass", str(SRC), "--out", str(tmp_path), "--rate", "500"])
        == 0
    )
    assert "(real data)" in capsys.readouterr().out
    raw = dataset.read_raw_subject(tmp_path / "raw" / "test" / "classyglass_exp009_walking")
    assert np.median(np.diff(raw.accel_m_s2.t_s)) == pytest.approx(0.002, abs=1e-6)
    with pytest.raises(RecordingFormatError, match="needs mocap poses"):
        from pluto.recordings import md

        md.md_from_raw(raw)


@needs_data
def test_malformed_source_is_refused_and_nothing_written(tmp_path: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(SRC / "Dataset_1A_User1", src)
    acc = next(src.glob("9_*Accelerometer*.csv"))
    acc.write_text(acc.read_text().replace("x-axis (g)", "x-axis (m/s^2)", 1))
    with pytest.raises(RecordingFormatError, match=r"9_MetaWear.*Accelerometer.*:1: header"):
        importers.import_classyglass(src, tmp_path / "out")
    assert not (tmp_path / "out" / "raw").exists()
