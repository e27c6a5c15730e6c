"""Metrics on hand-made label sequences: each case of the matching rule."""

from __future__ import annotations

import numpy as np
import pytest

from pluto.evaluation import metrics
from pluto.runtime.errors import PlutoError

T = np.arange(0, 20.0, 0.5)  # 40 samples, 0.5 s apart


def lab(*spans: tuple[float, float]) -> np.ndarray:
    """Labels that are 1 (motion) on [a, b) for each span."""
    y = np.zeros(len(T), np.int8)
    for a, b in spans:
        y[(T >= a) & (T < b)] = 1
    return y


def test_classification_counts() -> None:
    y = np.array([0, 0, 1, 1, 1, 0])
    p = np.array([0, 1, 1, 0, 1, 0])
    c = metrics.classification(y, p)
    assert c.accuracy == pytest.approx(4 / 6)
    assert c.precision == pytest.approx(2 / 3) and c.recall == pytest.approx(2 / 3)
    assert c.f1 == pytest.approx(2 / 3)
    with pytest.raises(PlutoError, match="expected two equal"):
        metrics.classification(y, p[:-1])


def test_detection_exactly_at_the_event() -> None:
    gt = lab((5, 10))
    r = metrics.temporal(T, gt, gt.copy())
    assert r.starts.true_positives == 1 and r.starts.delays_s.tolist() == [0.0]
    assert r.stops.delays_s.tolist() == [0.0]
    assert r.starts.false_positives == 0 and r.starts.missed == 0


def test_late_detection() -> None:
    r = metrics.temporal(T, lab((5, 10)), lab((6.5, 12)))
    assert r.starts.delays_s.tolist() == [1.5] and r.stops.delays_s.tolist() == [2.0]
    assert r.starts.delay_mean_s == 1.5


def test_early_detection_is_a_false_positive_and_the_event_missed() -> None:
    # the detector fires before the GT start and never again before the next start
    r = metrics.temporal(T, lab((5, 10)), lab((4, 10)))
    assert r.starts.true_positives == 0 and r.starts.missed == 1
    assert r.starts.false_positives == 1 and r.starts.fp_times_s.tolist() == [4.0]
    assert r.stops.delays_s.tolist() == [0.0]


def test_no_detection() -> None:
    r = metrics.temporal(T, lab((5, 10)), np.zeros(len(T), np.int8))
    assert r.starts.missed == 1 and r.starts.delay_mean_s is None
    assert r.starts.fp_interval_mean_s is None
    assert r.starts.fp_interval_lower_bound_s == pytest.approx(T[-1] - T[0])


def test_burst_of_false_positives() -> None:
    # GT: one motion span; detector: the right one plus three blips afterwards
    gt = lab((2, 4))
    det = lab((2, 4), (10, 10.5), (11, 11.5), (12.5, 13))
    r = metrics.temporal(T, gt, det)
    assert r.starts.true_positives == 1 and r.starts.false_positives == 3
    assert r.starts.fp_times_s.tolist() == [10.0, 11.0, 12.5]
    assert r.starts.fp_interval_mean_s == pytest.approx(1.25)
    assert r.starts.fp_interval_std_s == pytest.approx(0.25)
    assert r.stops.false_positives == 3


def test_events_at_the_recording_edges() -> None:
    # motion from the very first sample is not an event; a start on the last sample is
    gt = lab((0, 3), (19.5, 20))
    r = metrics.temporal(T, gt, lab((0, 3)))
    assert r.starts.gt_events == 1  # only the start at 19.5
    assert r.starts.missed == 1  # its window holds no detection before the end
    assert r.stops.gt_events == 1 and r.stops.delays_s.tolist() == [0.0]
    r2 = metrics.temporal(T, gt, gt.copy())
    assert r2.starts.delays_s.tolist() == [0.0]


def test_detection_matched_to_most_recent_event_window() -> None:
    # two GT starts; the first is detected late, inside the second's window:
    # it belongs to the second (the first is missed)
    gt = lab((2, 3), (8, 12))
    det = lab((9, 12))
    r = metrics.temporal(T, gt, det)
    assert r.starts.missed == 1 and r.starts.delays_s.tolist() == [1.0]
