"""A small deterministic stand-in with the firmware's task interface, for plumbing tests
(the closed-loop tests use the real ``pluto.runtime.firmware``)."""

from __future__ import annotations

import math
from typing import Any


class StandInFirmware:
    stride = 50

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.detector_state = 0
        self.position_world_m = (0.0, 0.0, 0.0)
        self.velocity_world_m_s = (0.0, 0.0, 0.0)
        self._n = 0
        self._energy = 0.0
        self._last_t: int | None = None
        self.calibration_pending = False

    def filter_step(self, s: Any) -> bool:
        a = s.accel_m_s2
        self._energy += abs(math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2) - 9.81)
        if self._last_t is not None:
            dt = (s.t_us - self._last_t) / 1e6
            self.position_world_m = tuple(  # type: ignore[assignment]
                p + v * dt for p, v in zip(self.position_world_m, self.velocity_world_m_s,
                                           strict=True))
        self._last_t = s.t_us
        self._n += 1
        return self._n % self.stride == 0

    def detector_step(self) -> int:
        self.detector_state = int(self._energy / self.stride > 0.3)
        self._energy = 0.0
        return self.detector_state

    def calibration_step(self) -> bytes | None:
        return None

    def push_velocity(self, arrival_us: int, v: Any) -> None:
        self.velocity_world_m_s = v if v is not None else (0.0, 0.0, 0.0)
