"""Time on the device: the one place seconds become integer µs, rates are measured, and the
IMU rate is divided into the detector cadence.

* :func:`seconds_to_us` / :func:`us_to_seconds` — the only s ↔ µs conversions
  (configuration and file boundaries; never inside a per-sample step);
* :func:`rate_hz` — the IMU rate of a timestamp column (median spacing);
* :func:`device_stride` — samples between detector ticks; refuses a rate the
  cadence does not divide (TLIO refuses the same for its update rate), since
  rounding it would silently change the cadence.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pluto.runtime.errors import ConfigError

DEVICE_HZ = 10
"""The detector's cadence on the headset (paper §IV: 10 Hz)."""

US_PER_S = 1_000_000


def seconds_to_us(t_s: ArrayLike) -> NDArray[np.int64]:
    """Seconds → integer µs, rounded to nearest (an array, or a 0-d array for a scalar)."""
    return np.rint(np.asarray(t_s, np.float64) * US_PER_S).astype(np.int64)


def us_to_seconds(t_us: ArrayLike) -> NDArray[np.float64]:
    """Integer µs → seconds (float64)."""
    return np.asarray(t_us, np.float64) / US_PER_S


def rate_hz(t_s: ArrayLike, what: str = "timestamps") -> float:
    """Sample rate (Hz) of a timestamp column from its median spacing.

    Raises :class:`ConfigError` (naming ``what``) with fewer than 2 samples or a
    non-positive median spacing.
    """
    t = np.asarray(t_s, np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise ConfigError(f"{what}: {t.size} sample(s); at least 2 are needed to measure a rate")
    step = float(np.median(np.diff(t)))
    if not math.isfinite(step) or step <= 0:
        raise ConfigError(f"{what}: median sample spacing {step!r} s; expected > 0")
    return 1.0 / step


def device_stride(imu_rate_hz: Any, device_hz: Any = DEVICE_HZ, tolerance: float = 0.005) -> int:
    """Samples between detector ticks: ``imu_rate_hz / device_hz`` when that is a whole number.

    A measured rate may be off by ``tolerance`` (relative: clock drift, jitter);
    beyond it, or when the ratio is not within ``tolerance`` of a whole number
    ≥ 1, raises :class:`ConfigError` saying which rates would work.
    """
    try:
        rate, dev = float(imu_rate_hz), float(device_hz)
    except (TypeError, ValueError):
        raise ConfigError(f"IMU rate {imu_rate_hz!r} Hz / device cadence {device_hz!r} Hz: "
                          "expected numbers") from None
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(dev) and dev > 0):
        raise ConfigError(f"IMU rate {imu_rate_hz!r} Hz, device cadence {device_hz!r} Hz: "
                          "expected both > 0")
    ratio = rate / dev
    whole = round(ratio)
    if whole < 1 or abs(ratio - whole) > tolerance * ratio:
        raise ConfigError(
            f"IMU rate {rate:g} Hz does not divide into the {dev:g} Hz detector cadence "
            f"({ratio:.3f} samples per tick); expected a multiple of {dev:g} Hz, e.g. "
            f"{max(1, whole) * dev:g} Hz (resample with `pluto data import --rate`)")
    return int(whole)
