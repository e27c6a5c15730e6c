"""The tracking-failure experiment: drift definition, segments, conditions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pluto.evaluation import navigation as nav
from pluto.recordings import dataset
from pluto.runtime.errors import ConfigError


def test_relative_drift_definition() -> None:
    t = np.arange(0, 10, 0.01)
    truth = np.column_stack([0.5 * t, np.zeros_like(t), np.zeros_like(t)])  # 0.5 m/s
    path = 0.5 * t
    est = truth.copy()
    est[:, 1] = 0.01 * t  # a 1 cm/s lateral error: 2 cm per metre of path (2 s)
    d = nav.relative_drift(t, est, truth, path, 1.0)
    assert np.isnan(d[t < 1.99]).all()
    assert np.nanmax(np.abs(d[t > 2.05] - 2.0)) < 0.1
    assert np.allclose(nav.relative_drift(t, truth, truth, path, 1.0)[t > 2.05], 0.0)


def test_settings_validated() -> None:
    with pytest.raises(ConfigError):
        nav.StfSettings(min_failure_s=13.0)
    with pytest.raises(ConfigError):
        nav.StfSettings(sequences=0)


def test_experiment_on_synthetic_subject(small_set: Path) -> None:
    raw = dataset.read_raw_subject(small_set / "raw" / "test" / "subject_02")
    md = dataset.read_md_subject(small_set / "md" / "test" / "subject_02")
    truth = nav.ground_truth(raw, md)
    settings = nav.StfSettings(sequences=3, seed=1)
    segs, rows, tracks = nav.experiment(md, truth, {"KF": None, "Oracle": md.motion == 0}, settings)
    assert len(segs) == 3
    for s in segs:
        assert 5.0 <= s.end_s - s.start_s <= 12.0
        assert 2.0 <= s.fail_end_s - s.fail_start_s <= 8.0
        assert s.start_s <= s.fail_start_s and s.fail_end_s <= s.end_s
    by = {r.condition: r for r in rows}
    assert set(by) == {"KF, no STF", "KF, STF", "Oracle, no STF", "Oracle, STF"}
    # with tracking everywhere the filter follows the mocap velocity closely
    assert by["KF, no STF"].mean_pct < 5.0
    # losing tracking makes the plain KF drift more than with tracking
    assert by["KF, STF"].mean_pct > by["KF, no STF"].mean_pct
    # same segments for every condition: deterministic for a seed
    segs2, rows2, _ = nav.experiment(md, truth, {"KF": None}, settings)
    assert segs2 == segs and rows2[1].per_segment_pct == by["KF, STF"].per_segment_pct
    assert len(tracks["Oracle, STF"]) == 3
