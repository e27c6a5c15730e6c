"""``runtime/timebase.py``: the one t_s ↔ t_us conversion."""

from __future__ import annotations

import numpy as np
import pytest

from pluto.runtime.timebase import seconds_to_us, us_to_seconds


def test_scalars_round_to_the_nearest_microsecond() -> None:
    assert seconds_to_us(0.2) == 200_000 and isinstance(seconds_to_us(0.2), int)
    assert seconds_to_us(0.0020004) == 2000 and seconds_to_us(0.0020006) == 2001
    assert seconds_to_us(-1.5e-6) == -2  # halves to even
    assert us_to_seconds(2_000) == 0.002 and isinstance(us_to_seconds(2_000), float)


def test_arrays_round_trip() -> None:
    t_s = np.array([0.001034, 0.002874, 0.004825, 42.641666])
    t_us = seconds_to_us(t_s)
    assert t_us.dtype == np.int64 and t_us.tolist() == [1034, 2874, 4825, 42_641_666]
    assert np.array_equal(us_to_seconds(t_us), t_s)


def test_non_finite_times_are_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        seconds_to_us(np.array([0.0, np.nan]))
