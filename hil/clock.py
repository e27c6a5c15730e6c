"""Injected clocks for paced sending (STYLE rule 11: nothing sleeps directly).

:class:`MonotonicClock` waits for an absolute time: ``time.sleep`` until
``spin_ns`` before it, then spins on ``perf_counter_ns`` (a plain sleep on a
busy 2-core Linux box overshoots by 50–1000 µs); the spin yields the GIL on
every turn. :class:`ManualClock` is the
test clock: time moves only when the code waits or a test advances it.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int:
        """Monotonic time, ns."""

    def sleep_until_ns(self, t_ns: int) -> None:
        """Return at (not before) ``t_ns``; at once when that has passed."""


class MonotonicClock:
    """The wall clock: sleep, then spin for the last ``spin_ns``."""

    def __init__(self, spin_ns: int = 400_000) -> None:
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        return time.perf_counter_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        left = t_ns - time.perf_counter_ns()
        if left > self.spin_ns:
            time.sleep((left - self.spin_ns) / 1e9)
        while time.perf_counter_ns() < t_ns:
            time.sleep(0)  # yields the GIL: a receiving thread must not stall the sender


class ManualClock:
    """A clock for tests: ``sleep_until_ns`` jumps there; ``advance`` models work."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t_ns = start_ns

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        self.t_ns = max(self.t_ns, t_ns)

    def advance(self, dt_ns: int) -> None:
        self.t_ns += dt_ns
