"""Labels from mocap poses: threshold, smoothing, gaps, events."""

from __future__ import annotations

import numpy as np
import pytest

from pluto.recordings import labels
from pluto.runtime.errors import ConfigError


def _track(speed_m_s: np.ndarray, rate_hz: float = 125.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(len(speed_m_s)) / rate_hz
    x = np.cumsum(speed_m_s) / rate_hz
    return t, np.column_stack([x, np.zeros_like(x), np.full_like(x, 1.6)])


def test_constant_speed_is_recovered_with_noise() -> None:
    rng = np.random.default_rng(0)
    t, p = _track(np.full(1000, 0.5))
    p += rng.normal(0, 0.0003, p.shape)
    v = labels.head_velocity(t, p)
    assert np.abs(v[10:-10, 0] - 0.5).max() < 0.03
    assert np.abs(v[10:-10, 1]).max() < 0.03


def test_threshold_and_events_on_imu_times() -> None:
    speed = np.concatenate([np.zeros(250), np.full(250, 0.5), np.zeros(250)])
    t, p = _track(speed)
    t_imu = np.arange(0, t[-1], 0.002)
    motion = labels.motion_labels(t_imu, t, p)
    assert motion[t_imu < 1.9].max() == 0
    assert motion[(t_imu > 2.1) & (t_imu < 3.9)].min() == 1
    assert motion[t_imu > 4.1].max() == 0
    starts, stops = labels.events_from_labels(t_imu, motion)
    assert starts == pytest.approx([2.0], abs=0.06) and stops == pytest.approx([4.0], abs=0.06)


def test_speed_just_below_threshold_is_stillness() -> None:
    t, p = _track(np.full(500, 0.19))
    assert labels.motion_labels(t[5:-5], t, p).max() == 0
    t, p = _track(np.full(500, 0.21))
    assert labels.motion_labels(t[5:-5], t, p).min() == 1


def test_gap_in_mocap_is_bridged() -> None:
    t, p = _track(np.full(1000, 0.4))
    keep = np.ones(len(t), bool)
    keep[400:460] = False  # a 0.48 s occlusion
    v = labels.head_velocity(t[keep], p[keep])
    assert np.isfinite(v).all()
    assert np.abs(v[:, 0] - 0.4).max() < 0.02


def test_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="speed_threshold_m_s"):
        labels.LabelSettings(speed_threshold_m_s=-1.0)
    with pytest.raises(ConfigError, match="smoothing_window_s"):
        labels.LabelSettings(smoothing_window_s=0.0)


def test_segments_exclude_edges() -> None:
    t = np.arange(10) * 1.0
    motion = np.array([0, 0, 1, 1, 1, 0, 1, 1, 0, 0], np.int8)
    still, moving = labels.segments(t, motion)
    assert still.tolist() == [1.0] and moving.tolist() == [3.0, 2.0]
