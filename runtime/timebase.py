"""The one conversion between seconds (``t_s``, recordings) and integer microseconds (``t_us``).

STYLE rule 4: time in the firmware is integers, converted from seconds once,
at the boundary (reading a recording, building a configuration), never inside
a step. Every such conversion goes through :func:`seconds_to_us` (round to the
nearest microsecond, halves to even, like numpy's ``rint``) and back through
:func:`us_to_seconds`; scalars give scalars, arrays give arrays.
"""

from __future__ import annotations

from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

US_PER_S = 1_000_000


@overload
def seconds_to_us(t_s: float) -> int: ...
@overload
def seconds_to_us(t_s: NDArray[np.floating] | list[float]) -> NDArray[np.int64]: ...
def seconds_to_us(t_s: float | ArrayLike) -> int | NDArray[np.int64]:
    """Seconds → integer µs (nearest; ``[N]`` in, ``[N]`` int64 out).

    Raises ValueError on NaN or inf (a timestamp that cannot be an integer).
    """
    a = np.asarray(t_s, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError("seconds_to_us: expected finite times in seconds, got NaN or inf")
    us = np.rint(a * US_PER_S).astype(np.int64)
    return int(us) if us.ndim == 0 else us


@overload
def us_to_seconds(t_us: int) -> float: ...
@overload
def us_to_seconds(t_us: NDArray[np.integer] | list[int]) -> NDArray[np.float64]: ...
def us_to_seconds(t_us: int | ArrayLike) -> float | NDArray[np.float64]:
    """Integer µs → seconds (float64; ``[N]`` in, ``[N]`` out)."""
    s = np.asarray(t_us, dtype=np.float64) / US_PER_S
    return float(s) if s.ndim == 0 else s
