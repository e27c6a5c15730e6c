"""Temperature-indexed gyro and accelerometer bias calibration (no random-walk bias model).

Owns the bias table applied to every IMU sample, the online calibrator that
fills it, and the table's flash format.

*Accumulation and the ICI rule* (Foi et al. 2007): each still sample goes, as
running sums, to the 0.5 °C bin of its temperature (bins allocated up front,
default -10..70 °C). At counts ``n_k = ici_first_n · 2**k`` a bin's estimate
is the mean of its nested samples with interval ``mean ± Γ·σ̂/√n_k`` per
axis, intersected with the previous ones. While the intersection is non-empty
the bin grows; it is *calibrated* once every axis' intersection is narrower
than the tolerance, and later scales refine it. An empty intersection
(non-stationary data) picks the previous scale: a calibrated bin freezes, an
uncalibrated one restarts (``restarts``), as does one too wide at the last scale.

*Lookup*: ``b(T)`` is linear between calibrated bins. Outside them ``"hold"``
keeps the nearest one; ``"line"`` (default) continues from the edge bin with
the slope of the least-squares line through all calibrated bins if at least
``line_min_bins`` span ``line_min_span_c``, else holds. No calibrated bin:
``b = 0``. Temperatures outside the table are clamped (``clamped_count``); a
non-finite one reuses the last finite one (``invalid_temperature_count``).

*Apply*: ``calibrated = M · diag(s) · (raw − b(T))`` (identity by default) in
plain Python floats per sample; :meth:`BiasTable.apply_batch` does the same
float operations in numpy and matches bit for bit.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from pluto.runtime.errors import ConfigError, PlutoError
from pluto.runtime.preprocessing import STANDARD_GRAVITY_M_S2

F64 = NDArray[np.float64]

TABLE_MAGIC = b"PLTC"
TABLE_VERSION = 1
_HEADER = struct.Struct("<4sHHdd")  # magic, version, n_bins, temperature_min_c, bin_width_c
_CRC = struct.Struct("<I")


class CalibrationTableError(PlutoError):  # type: ignore[misc]  # (pluto.* is Any to mypy)
    """A serialised bias table is corrupt, truncated, of another version or grid."""


@dataclass(frozen=True)
class CalibrationSettings:
    """Bin grid, ICI rule and lookup policy, validated at construction.

    Tolerances are intersection widths per axis: 0.02 °/s (gyro, ±0.01 °/s: 5× inside
    a 0.05 °/s goal; 2–8 s of stillness per bin at 500 Hz), 0.005 m/s² (accel, ≈0.5 mg);
    ``ici_gamma`` is Γ. A line needs 3 bins over 1 °C (slope error ≈ 0.01 °/s/K at
    ±0.005 °/s per bin, below typical tempcos of 0.01–0.05 °/s/K)."""

    temperature_min_c: float = -10.0
    temperature_max_c: float = 70.0
    bin_width_c: float = 0.5
    ici_gamma: float = 2.0
    ici_first_n: int = 500
    ici_scales: int = 7
    gyro_tolerance_rad_s: float = math.radians(0.02)
    accel_tolerance_m_s2: float = 0.005
    extrapolation: Literal["hold", "line"] = "line"
    line_min_bins: int = 3
    line_min_span_c: float = 1.0
    initial_temperature_c: float = 25.0
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2

    def __post_init__(self) -> None:
        span = (self.temperature_max_c - self.temperature_min_c) / self.bin_width_c
        checks = {
            "temperature range and bin_width_c (a whole number of 1..65534 bins)":
                self.bin_width_c > 0.0 and 1.0 <= span < 65535.0
                and abs(span - round(span)) < 1e-9,
            "ici_gamma > 0, ici_first_n >= 2, 1 <= ici_scales <= 16":
                self.ici_gamma > 0.0 and self.ici_first_n >= 2 and 1 <= self.ici_scales <= 16,
            "gyro_tolerance_rad_s > 0, accel_tolerance_m_s2 > 0":
                self.gyro_tolerance_rad_s > 0.0 and self.accel_tolerance_m_s2 > 0.0,
            "extrapolation in ('hold', 'line'), line_min_bins >= 2, line_min_span_c >= 0":
                self.extrapolation in ("hold", "line") and self.line_min_bins >= 2
                and self.line_min_span_c >= 0.0,
        }
        for expected, ok in checks.items():
            if not ok:
                raise ConfigError(f"calibration settings {self}: expected {expected}")

    @property
    def n_bins(self) -> int:
        """Number of temperature bins (both ends included)."""
        return round((self.temperature_max_c - self.temperature_min_c) / self.bin_width_c) + 1

    def bin_centres_c(self) -> F64:
        """Bin centre temperatures ``[n_bins]`` °C."""
        return self.temperature_min_c + self.bin_width_c * np.arange(self.n_bins, dtype=np.float64)


DEFAULT_CALIBRATION_SETTINGS = CalibrationSettings()


def bias_curve(calibrated: NDArray[np.bool_], bias: F64, settings: CalibrationSettings) -> F64:
    """``b`` at every bin centre ``[n_bins, 3]`` from calibrated bins ``bias [n_bins, 3]``.

    Linear between calibrated bins; outside them the settings' policy (module
    docstring). All zeros when no bin is calibrated.
    """
    centres = settings.bin_centres_c()
    idx = np.flatnonzero(calibrated)
    out = np.zeros((settings.n_bins, 3))
    if len(idx) == 0:
        return out
    tc, bc = centres[idx], bias[idx]
    for k in range(3):
        out[:, k] = np.interp(centres, tc, bc[:, k])  # holds the end values outside
    s = settings  # line_min_bins >= 2, so the span below is > 0
    if s.extrapolation == "line" and len(idx) >= s.line_min_bins and (
            tc[-1] - tc[0] >= s.line_min_span_c):
        slope = np.polyfit(tc, bc, 1)[0]  # [3]
        lo, hi = centres < tc[0], centres > tc[-1]
        out[lo] = bc[0] + (centres[lo, None] - tc[0]) * slope
        out[hi] = bc[-1] + (centres[hi, None] - tc[-1]) * slope
    return out


class SensorTable:
    """One 3-axis sensor's per-bin calibration and its correction ``A = M·diag(s)``.

    ``calibrated [n_bins]``, ``count [n_bins]`` (samples behind each estimate),
    ``bias [n_bins, 3]`` and ``width [n_bins, 3]`` (ICI intersection widths)
    are inspectable; call :meth:`rebuild` after changing them.
    """

    def __init__(self, settings: CalibrationSettings, misalignment: F64 | None = None,
                 scale: F64 | None = None) -> None:
        self.settings, n = settings, settings.n_bins
        self.misalignment = np.eye(3) if misalignment is None else np.array(misalignment, float)
        self.scale = np.ones(3) if scale is None else np.array(scale, float)
        if self.misalignment.shape != (3, 3) or self.scale.shape != (3,) or not np.all(
                np.isfinite(self.misalignment)) or not np.all(np.isfinite(self.scale)):
            raise ConfigError("misalignment: expected finite [3, 3]; scale: expected finite [3]")
        self.calibrated, self.count = np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
        self.bias, self.width = np.zeros((n, 3)), np.full((n, 3), np.inf)
        self.rebuild()

    def rebuild(self) -> None:
        """Recompute the lookup curve and correction matrix (not per sample)."""
        self.curve = curve = bias_curve(self.calibrated, self.bias, self.settings)
        self.delta = np.vstack([np.diff(curve, axis=0), np.zeros((1, 3))])
        self.a = self.misalignment * self.scale[None, :]
        self._base, self._delta = curve.ravel().tolist(), self.delta.ravel().tolist()
        self._a = self.a.ravel().tolist()

    def apply_at(self, i: int, u: float, raw: Sequence[float], out: list[float]) -> None:
        """``out = A (raw − b)`` with ``b = curve[i] + u·(curve[i+1] − curve[i])``."""
        base, delta, a = self._base, self._delta, self._a
        j = 3 * i
        d0 = raw[0] - (base[j] + u * delta[j])
        d1 = raw[1] - (base[j + 1] + u * delta[j + 1])
        d2 = raw[2] - (base[j + 2] + u * delta[j + 2])
        out[0] = a[0] * d0 + a[1] * d1 + a[2] * d2
        out[1] = a[3] * d0 + a[4] * d1 + a[5] * d2
        out[2] = a[6] * d0 + a[7] * d1 + a[8] * d2

    def apply_batch_at(self, i: NDArray[np.intp], u: F64, raw: F64) -> F64:
        """Vectorised :meth:`apply_at`, the same float operations: ``[N, 3]``."""
        d, a = raw - (self.curve[i] + u[:, None] * self.delta[i]), self.a
        return np.stack([a[r, 0] * d[:, 0] + a[r, 1] * d[:, 1] + a[r, 2] * d[:, 2]
                         for r in range(3)], axis=1)


class BiasTable:
    """The persisted gyro + accel calibration: lookup, apply, flash format.

    ``apply`` returns the internal lists ``gyro_rad_s`` and ``accel_m_s2``,
    overwritten by the next call. Non-finite raw values pass through as such.
    """

    def __init__(self, settings: CalibrationSettings = DEFAULT_CALIBRATION_SETTINGS,
                 gyro: SensorTable | None = None, accel: SensorTable | None = None) -> None:
        self.settings = settings
        self.gyro = gyro if gyro is not None else SensorTable(settings)
        self.accel = accel if accel is not None else SensorTable(settings)
        self.gyro_rad_s, self.accel_m_s2 = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        self.clamped_count = self.invalid_temperature_count = 0
        self._last_temperature_c = settings.initial_temperature_c
        self._tmin, self._w = settings.temperature_min_c, settings.bin_width_c
        self._last_pos = float(settings.n_bins - 1)

    def _position(self, temperature_c: float) -> tuple[int, float]:
        if math.isfinite(temperature_c):
            self._last_temperature_c = temperature_c
        else:
            self.invalid_temperature_count += 1
        pos = (self._last_temperature_c - self._tmin) / self._w
        if not 0.0 <= pos <= self._last_pos:
            pos = 0.0 if pos < 0.0 else self._last_pos
            self.clamped_count += 1
        i = int(pos)
        i -= i > self._last_pos - 1.0  # the top edge interpolates in the last segment
        return i, pos - i

    def apply(self, temperature_c: float, gyro_rad_s: Sequence[float],
              accel_m_s2: Sequence[float]) -> tuple[list[float], list[float]]:
        """Calibrate one sample (raw gyro rad/s ``[3]``, raw accel m/s² ``[3]``)."""
        i, u = self._position(temperature_c)
        self.gyro.apply_at(i, u, gyro_rad_s, self.gyro_rad_s)
        self.accel.apply_at(i, u, accel_m_s2, self.accel_m_s2)
        return self.gyro_rad_s, self.accel_m_s2

    def apply_batch(self, temperature_c: F64, gyro_rad_s: F64, accel_m_s2: F64) -> tuple[F64, F64]:
        """``apply`` over ``[N]`` temperatures and ``[N, 3]`` samples; identical results.

        Updates the same counters and last-temperature state as ``N`` calls would.
        """
        t = np.asarray(temperature_c, dtype=np.float64)
        finite = np.isfinite(t)
        self.invalid_temperature_count += int(np.count_nonzero(~finite))
        last = np.maximum.accumulate(np.where(finite, np.arange(len(t)), -1))
        t = np.where(last >= 0, t[np.maximum(last, 0)], self._last_temperature_c)
        if len(t):
            self._last_temperature_c = float(t[-1])
        pos = (t - self._tmin) / self._w
        self.clamped_count += int(np.count_nonzero((pos < 0.0) | (pos > self._last_pos)))
        pos = np.clip(pos, 0.0, self._last_pos)
        i = pos.astype(np.intp)
        i -= i > self._last_pos - 1.0
        u = pos - i
        return (self.gyro.apply_batch_at(i, u, np.asarray(gyro_rad_s, dtype=np.float64)),
                self.accel.apply_batch_at(i, u, np.asarray(accel_m_s2, dtype=np.float64)))

    def to_bytes(self) -> bytes:
        """Flash image: header, gyro then accel sections, CRC32 (all little-endian).

        Header ``<4sHHdd``: magic ``PLTC``, version, n_bins, temperature_min_c,
        bin_width_c. Section (packed): M ``<f8[9]`` (row-major), s ``<f8[3]``,
        calibrated ``u1[n]``, count ``<u4[n]``, bias ``<f8[n,3]``, width ``<f8[n,3]``.
        """
        s = self.settings
        sections = np.zeros(2, _section_dtype(s.n_bins))
        for rec, t in zip(sections, (self.gyro, self.accel), strict=True):
            rec["m"], rec["s"], rec["calibrated"] = t.misalignment, t.scale, t.calibrated
            rec["count"], rec["bias"] = np.minimum(t.count, 0xFFFFFFFF), t.bias
            rec["width"] = t.width
        body = _HEADER.pack(TABLE_MAGIC, TABLE_VERSION, s.n_bins, s.temperature_min_c,
                            s.bin_width_c) + sections.tobytes()
        return body + _CRC.pack(zlib.crc32(body))

    @classmethod
    def from_bytes(cls, data: bytes,
                   settings: CalibrationSettings = DEFAULT_CALIBRATION_SETTINGS) -> BiasTable:
        """Parse :meth:`to_bytes` output.

        Raises :class:`CalibrationTableError` on a short image, bad CRC, bad
        magic or version, a grid other than ``settings``', or a wrong length.
        """
        if len(data) < _HEADER.size + _CRC.size:
            raise CalibrationTableError(f"bias table is {len(data)} bytes: too short")
        if zlib.crc32(data[: -_CRC.size]) != _CRC.unpack_from(data, len(data) - _CRC.size)[0]:
            raise CalibrationTableError("bias table CRC32 mismatch: the image is corrupt")
        magic, version, *grid = _HEADER.unpack_from(data, 0)
        if (magic, version) != (TABLE_MAGIC, TABLE_VERSION):
            raise CalibrationTableError(f"bias table magic/version {magic!r}/{version}: "
                                        f"expected {TABLE_MAGIC!r}/{TABLE_VERSION}")
        n = settings.n_bins
        if grid != [n, settings.temperature_min_c, settings.bin_width_c]:
            raise CalibrationTableError(f"bias table grid (n_bins, temperature_min_c, bin_width_c)"
                                        f" {grid}: expected {n}, {settings.temperature_min_c}, "
                                        f"{settings.bin_width_c}")
        dtype = _section_dtype(n)
        if len(data) != _HEADER.size + 2 * dtype.itemsize + _CRC.size:
            raise CalibrationTableError(f"bias table is {len(data)} bytes: expected "
                                        f"{_HEADER.size + 2 * dtype.itemsize + _CRC.size}")
        tables = []
        for rec in np.frombuffer(data, dtype, 2, _HEADER.size):
            t = SensorTable(settings, rec["m"].astype(np.float64), rec["s"].astype(np.float64))
            t.calibrated, t.count = rec["calibrated"].astype(bool), rec["count"].astype(np.int64)
            t.bias, t.width = rec["bias"].astype(np.float64), rec["width"].astype(np.float64)
            t.rebuild()
            tables.append(t)
        return cls(settings, *tables)


def _section_dtype(n_bins: int) -> np.dtype[np.void]:
    """Packed little-endian layout of one sensor's section of the flash image."""
    return np.dtype([("m", "<f8", (3, 3)), ("s", "<f8", 3), ("calibrated", "u1", n_bins),
                     ("count", "<u4", n_bins), ("bias", "<f8", (n_bins, 3)),
                     ("width", "<f8", (n_bins, 3))])


class _IciBins:
    """Running sums and ICI state of one 3-axis sensor over all bins (allocated once)."""

    def __init__(self, n_bins: int, settings: CalibrationSettings, tolerance: float) -> None:
        self.gamma, self.first_n = settings.ici_gamma, settings.ici_first_n
        self.scales, self.tolerance = settings.ici_scales, tolerance
        self.n, self.scale = [0] * n_bins, [0] * n_bins
        self.state = [0] * n_bins  # 0 collecting, 1 calibrated (refining), 2 frozen
        self.shift, self.s1, self.s2 = ([0.0] * (3 * n_bins) for _ in range(3))
        self.lo, self.hi = [-math.inf] * (3 * n_bins), [math.inf] * (3 * n_bins)
        self.restarts = 0

    def _restart(self, b: int) -> None:
        self.n[b] = self.scale[b] = self.state[b] = 0
        self.s1[3 * b:3 * b + 3] = self.s2[3 * b:3 * b + 3] = [0.0] * 3
        self.lo[3 * b:3 * b + 3], self.hi[3 * b:3 * b + 3] = [-math.inf] * 3, [math.inf] * 3
        self.restarts += 1

    def add(self, b: int, v: Sequence[float], table: SensorTable) -> bool:
        """Add sample ``v [3]`` to bin ``b``; True when it wrote a new estimate to ``table``."""
        if self.state[b] == 2:
            return False
        j = 3 * b
        if self.n[b] == 0:
            self.shift[j:j + 3] = v[0], v[1], v[2]
        for k in range(3):
            d = v[k] - self.shift[j + k]
            self.s1[j + k] += d
            self.s2[j + k] += d * d
        n = self.n[b] = self.n[b] + 1
        if n != self.first_n << self.scale[b]:
            return False
        new = []
        for k in range(3):
            mean = self.s1[j + k] / n
            var = max(self.s2[j + k] - self.s1[j + k] * mean, 0.0) / (n - 1)
            half = self.gamma * math.sqrt(var / n)
            lo, hi = max(self.lo[j + k], mean - half), min(self.hi[j + k], mean + half)
            if lo > hi:  # empty intersection: ICI selects the previous scale
                if self.state[b] == 1:
                    self.state[b] = 2  # calibrated: freeze at the previous estimate
                else:
                    self._restart(b)
                return False
            new.append((mean, lo, hi))
        self.lo[j:j + 3], self.hi[j:j + 3] = [lo for _, lo, _ in new], [hi for _, _, hi in new]
        self.scale[b] += 1
        last = self.scale[b] == self.scales
        if max(hi - lo for _, lo, hi in new) < self.tolerance:
            self.state[b] = 2 if last else 1
            table.calibrated[b], table.count[b] = True, n
            table.bias[b] = [mean + self.shift[j + k] for k, (mean, _, _) in enumerate(new)]
            table.width[b] = [hi - lo for _, lo, hi in new]
            table.rebuild()
            return True
        if last:
            self._restart(b)
        return False


class TemperatureCalibrator:
    """Online calibrator: feed still samples, read the :class:`BiasTable` it fills.

    Counters: ``out_of_range_count`` (temperature outside the table),
    ``nonfinite_count`` (sample skipped); ``gyro_bins``/``accel_bins`` hold the
    ICI state per bin (``state``: 0 collecting, 1 calibrated, 2 frozen) and
    ``restarts``.
    """

    def __init__(self, settings: CalibrationSettings = DEFAULT_CALIBRATION_SETTINGS,
                 table: BiasTable | None = None) -> None:
        self.settings, n = settings, settings.n_bins
        self.table = table if table is not None else BiasTable(settings)
        self.gyro_bins = _IciBins(n, settings, settings.gyro_tolerance_rad_s)
        self.accel_bins = _IciBins(n, settings, settings.accel_tolerance_m_s2)
        self.out_of_range_count = self.nonfinite_count = 0

    def accumulate(
        self, temperature_c: float, gyro_rad_s: Sequence[float], accel_m_s2: Sequence[float],
        gravity_imu_m_s2: Sequence[float] | None = None,
    ) -> bool:
        """Add one *still* raw sample; True when the table changed (a bin (re)calibrated).

        ``gyro_rad_s [3]``, ``accel_m_s2 [3]`` raw. The accel bias is ``accel −
        gravity_imu_m_s2 [3]``, the expected still reading ``g · R_imu_world ẑ``;
        without it ``g · â`` is used, so only the bias along gravity is observed.
        """
        s = self.settings
        if not math.isfinite(temperature_c + sum(gyro_rad_s) + sum(accel_m_s2)):
            self.nonfinite_count += 1
            return False
        b = round((temperature_c - s.temperature_min_c) / s.bin_width_c)
        if not 0 <= b < s.n_bins:
            self.out_of_range_count += 1
            return False
        if gravity_imu_m_s2 is None:
            norm = math.sqrt(sum(a * a for a in accel_m_s2))
            k = 1.0 - s.gravity_m_s2 / norm if norm > 0.0 else 0.0
            r = [a * k for a in accel_m_s2]
        else:
            r = [a - g for a, g in zip(accel_m_s2, gravity_imu_m_s2, strict=True)]
        changed = self.gyro_bins.add(b, gyro_rad_s, self.table.gyro)
        return self.accel_bins.add(b, r, self.table.accel) or changed
