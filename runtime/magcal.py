"""Magnetometer hard/soft-iron calibration and magnetic-anomaly detection.

Owns the ellipsoid fit (:func:`fit_ellipsoid`, and :func:`fit_hard_iron` for
recalibration), the calibration record
(:class:`MagCalibration`) and the per-sample monitor
(:class:`MagnetometerMonitor`) that calibrates each reading, flags anomalies
(the orientation filter suspends yaw correction on them) and recalibrates when
an anomaly persists.

*Model* (Ozyagcilar 2012, AN4246): ``raw = W · B_imu + V`` with hard iron
``V`` and a symmetric soft-iron matrix ``W``; the calibrated field is
``m = W⁻¹ (raw − V)``. The fit is the general quadric least squares
``xᵀAx + 2bᵀx + d = 0`` (smallest right singular vector of the design matrix
on centred, scaled data): ``V = −A⁻¹b``, ``W⁻¹ = sqrtm(A/k)`` scaled to unit
determinant, and the field strength ``B = det(A/k)^(−1/6)`` (``k = VᵀAV − d``).
A rotation inside ``W`` is unobservable; like AN4246 we take ``W`` symmetric.

*Anomaly* (per sample): ``| ‖m‖ − B | > field_tolerance_ut`` or, when the up
direction is given, ``|dip − dip_ref| > dip_tolerance_rad``, where
``dip = asin(−m·û/‖m‖)`` is the inclination below the horizontal (Moscow
≈72°). The flag sets at the first bad sample and clears after
``anomaly_clear_us`` of good ones. Once it has lasted ``recalibrate_after_us``
the monitor recalibrates: it collects a raw sample every
``collect_interval_us`` into a ring of ``buffer_samples``, and when full tries
a fit every ``retry_interval_us`` (refusals counted in ``failed_fits``): by
default :func:`fit_hard_iron` (keep the soft iron, refit hard iron and ``B``:
head motion covers only a cap of directions, on which the 9-parameter fit is
ill-conditioned), :func:`fit_ellipsoid` when there is no calibration yet or
``recalibration_model="full"``. A success replaces the calibration (new ``B``
and dip reference) and bumps ``epoch`` (the orientation filter re-captures its
yaw reference on it). If the anomaly clears during collection, the
recalibration is cancelled. Without any calibration the monitor collects from
the start. The fit runs inside :meth:`MagnetometerMonitor.step` (a few ms, at
most once per ``retry_interval_us``) unless ``auto_fit`` is off; then the
calibration task polls ``fit_pending`` and calls ``fit_now``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from pluto.runtime.errors import ConfigError, PlutoError

F64 = NDArray[np.float64]


class MagCalibrationError(PlutoError):  # type: ignore[misc]  # (mypy sees pluto.* as Any)
    """The magnetometer samples cannot give a trustworthy ellipsoid fit."""


@dataclass(frozen=True)
class MagCalSettings:
    """Fit acceptance, anomaly tolerances and recalibration timing (integer µs).

    ``min_thickness`` is √(smallest / largest eigenvalue) of the samples'
    covariance: 1 for a full sphere, 0 for a plane. ``max_residual_ut`` bounds
    the RMS of ``‖m‖ − B`` over the fit samples. A 20 µT disturbance changes
    ``‖m‖`` by up to 20 µT or the dip by up to ~22° (52 µT field), so the
    tolerances (6 µT, 5°) catch it while clean noise (~0.5 µT, a degree of
    tilt error) stays inside.
    """

    min_samples: int = 60
    min_thickness: float = 0.15
    max_null_ratio: float = 0.1
    max_residual_ut: float = 3.0
    min_field_ut: float = 10.0
    max_field_ut: float = 200.0
    field_tolerance_ut: float = 6.0
    dip_tolerance_rad: float = math.radians(5.0)
    anomaly_clear_us: int = 200_000
    recalibrate_after_us: int = 10_000_000
    collect_interval_us: int = 20_000
    buffer_samples: int = 400
    retry_interval_us: int = 1_000_000
    dip_learn_samples: int = 100
    recalibration_model: Literal["hard_iron", "full"] = "hard_iron"
    auto_fit: bool = True

    def __post_init__(self) -> None:
        times = (self.anomaly_clear_us, self.recalibrate_after_us, self.collect_interval_us,
                 self.retry_interval_us)
        checks = {
            "10 <= min_samples <= buffer_samples (9 unknowns in the fit)":
                10 <= self.min_samples <= self.buffer_samples,
            "0 < min_thickness <= 1, 0 < max_null_ratio < 1, max_residual_ut > 0":
                0.0 < self.min_thickness <= 1.0 and 0.0 < self.max_null_ratio < 1.0
                and self.max_residual_ut > 0.0,
            "0 < min_field_ut < max_field_ut": 0.0 < self.min_field_ut < self.max_field_ut,
            "field_tolerance_ut > 0, dip_tolerance_rad > 0":
                self.field_tolerance_ut > 0.0 and self.dip_tolerance_rad > 0.0,
            "the *_us durations and dip_learn_samples > 0":
                min(times) > 0 and self.dip_learn_samples > 0,
            "recalibration_model in ('hard_iron', 'full')":
                self.recalibration_model in ("hard_iron", "full"),
        }
        for expected, ok in checks.items():
            if not ok:
                raise ConfigError(f"magnetometer settings {self}: expected {expected}")


DEFAULT_MAGCAL_SETTINGS = MagCalSettings()


@dataclass(frozen=True)
class MagCalibration:
    """A fitted calibration: ``m = soft_iron · (raw − hard_iron_ut)``, ``‖m‖ ≈ field_ut``.

    ``soft_iron`` is the symmetric correction ``W⁻¹`` (row-major, det 1);
    ``dip_rad`` the reference inclination or None when unknown (learnt online);
    ``residual_ut`` the fit's RMS magnitude residual.
    """

    hard_iron_ut: tuple[float, float, float]
    soft_iron: tuple[float, float, float, float, float, float, float, float, float]
    field_ut: float
    dip_rad: float | None = None
    residual_ut: float = 0.0

    def apply(self, mag_ut: F64) -> F64:
        """Calibrate raw readings ``[N, 3]`` (or ``[3]``) µT."""
        w = np.asarray(self.soft_iron).reshape(3, 3)
        out = (np.asarray(mag_ut, dtype=np.float64) - np.asarray(self.hard_iron_ut)) @ w.T
        return np.asarray(out, dtype=np.float64)


def dip_angles_rad(mag_ut: F64, up_imu: F64) -> F64:
    """Inclination below the horizontal ``[N]`` rad of fields ``[N, 3]`` given up ``[N, 3]``."""
    m = np.asarray(mag_ut, dtype=np.float64)
    u = np.asarray(up_imu, dtype=np.float64)
    s = -np.sum(m * u, axis=-1) / (np.linalg.norm(m, axis=-1) * np.linalg.norm(u, axis=-1))
    return np.asarray(np.arcsin(np.clip(s, -1.0, 1.0)), dtype=np.float64)


def _checked_samples(x_in: F64, settings: MagCalSettings) -> tuple[F64, F64, float]:
    """Samples ``[N, 3]``, their mean ``[3]`` and RMS spread; raises on too few/planar."""
    x = np.asarray(x_in, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < settings.min_samples:
        raise MagCalibrationError(
            f"magnetometer fit got samples of shape {x.shape}: expected [N >= "
            f"{settings.min_samples}, 3]; collect more while rotating the headset"
        )
    if not np.all(np.isfinite(x)):
        raise MagCalibrationError("magnetometer fit: samples contain NaN or inf")
    mu = x.mean(axis=0)
    eig = np.linalg.eigvalsh(np.cov((x - mu).T))
    thickness = math.sqrt(max(eig[0], 0.0) / eig[-1]) if eig[-1] > 0.0 else 0.0
    if thickness < settings.min_thickness:
        raise MagCalibrationError(
            f"magnetometer fit: samples are planar (thickness {thickness:.3f} < "
            f"{settings.min_thickness}); rotate the headset about more than one axis"
        )
    return x, mu, math.sqrt(float(eig.sum()) / 3.0)


def _finish(x: F64, up_imu: F64 | None, hard: F64, soft: F64, field: float,
            settings: MagCalSettings) -> MagCalibration:
    """Check field range and residual, derive the dip reference, build the record."""
    if not settings.min_field_ut <= field <= settings.max_field_ut:
        raise MagCalibrationError(
            f"magnetometer fit: field {field:.1f} µT outside {settings.min_field_ut}.."
            f"{settings.max_field_ut} µT"
        )
    cal = (x - hard) @ soft.T
    residual = float(np.sqrt(np.mean((np.linalg.norm(cal, axis=1) - field) ** 2)))
    if residual > settings.max_residual_ut:
        raise MagCalibrationError(
            f"magnetometer fit: residual {residual:.2f} µT > {settings.max_residual_ut} µT "
            "(field not constant during collection?)"
        )
    dip: float | None = None
    if up_imu is not None:
        dips = dip_angles_rad(cal, np.asarray(up_imu, dtype=np.float64))
        dips = dips[np.isfinite(dips)]
        dip = float(np.median(dips)) if len(dips) else None
    h3 = (float(hard[0]), float(hard[1]), float(hard[2]))
    s9 = tuple(float(v) for v in soft.ravel())
    return MagCalibration(h3, s9, float(field), dip, residual)  # type: ignore[arg-type]


def fit_ellipsoid(
    mag_ut: F64, up_imu: F64 | None = None, settings: MagCalSettings = DEFAULT_MAGCAL_SETTINGS
) -> MagCalibration:
    """Full hard + soft-iron calibration (9 parameters) from raw samples ``[N, 3]`` µT.

    ``up_imu [N, 3]`` (unit up in the IMU frame per sample, rows may be NaN)
    gives the dip reference as the median dip. Needs wide coverage (a
    calibration dance); on a cap of directions, e.g. a level head looking
    around under a steep field, the quadric is ill-conditioned: the fit is
    refused when the two smallest singular values of the design are closer
    than ``max_null_ratio``. Raises :class:`MagCalibrationError` on too few
    samples, non-finite values, planar or ill-conditioned coverage, a
    non-ellipsoid quadric, a field outside ``min_field_ut..max_field_ut`` or a
    residual above ``max_residual_ut``.
    """
    x, mu, sigma = _checked_samples(mag_ut, settings)
    p = (x - mu) / sigma
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    design = np.stack([px * px, py * py, pz * pz, 2 * py * pz, 2 * px * pz, 2 * px * py,
                       2 * px, 2 * py, 2 * pz, np.ones_like(px)], axis=1)
    _, sv, vt = np.linalg.svd(design, full_matrices=False)
    if sv[-1] > settings.max_null_ratio * sv[-2]:
        raise MagCalibrationError(
            f"ellipsoid fit: ill-conditioned (singular value ratio {sv[-1] / sv[-2]:.3f} > "
            f"{settings.max_null_ratio}); rotate the headset through more directions"
        )
    a, b, c, f, g, h, pp, qq, rr, d = vt[-1]
    quad = np.array([[a, h, g], [h, b, f], [g, f, c]])
    lin = np.array([pp, qq, rr])
    try:
        centre = -np.linalg.solve(quad, lin)
    except np.linalg.LinAlgError as err:
        raise MagCalibrationError("ellipsoid fit: singular quadric (degenerate samples)") from err
    k = float(centre @ quad @ centre - d)
    shape = quad / k if k != 0.0 else quad * np.nan
    lam, vec = np.linalg.eigh(shape)
    if not np.all(np.isfinite(lam)) or lam[0] <= 0.0:
        raise MagCalibrationError("ellipsoid fit: the fitted quadric is not an ellipsoid")
    det = float(np.prod(lam))
    soft = (vec * np.sqrt(lam / det ** (1.0 / 3.0))) @ vec.T
    field = det ** (-1.0 / 6.0) * sigma
    return _finish(x, up_imu, mu + sigma * centre, soft, field, settings)


def fit_hard_iron(
    mag_ut: F64, soft_iron: F64, up_imu: F64 | None = None,
    settings: MagCalSettings = DEFAULT_MAGCAL_SETTINGS,
) -> MagCalibration:
    """Refit hard iron and field strength (4 parameters) keeping ``soft_iron [3, 3]``.

    The recalibration default: the soft iron is the headset's own material
    and does not move with the environment, and a sphere fit of
    ``y = soft_iron · raw`` (centre ``soft_iron · V``) stays well-conditioned
    on a cap of directions. Same refusals as :func:`fit_ellipsoid`, except the
    conditioning test (a near-singular sphere system instead).
    """
    x, _, _ = _checked_samples(mag_ut, settings)
    soft = np.asarray(soft_iron, dtype=np.float64).reshape(3, 3)
    y = x @ soft.T
    mu = y.mean(axis=0)
    sigma = math.sqrt(float(np.mean(np.sum((y - mu) ** 2, axis=1))))
    p = (y - mu) / sigma
    design = np.column_stack([2.0 * p, np.ones(len(p))])
    sol, _, _, sv = np.linalg.lstsq(design, np.sum(p * p, axis=1), rcond=None)
    if sv[-1] < 1e-3 * sv[0]:
        raise MagCalibrationError("hard-iron fit: degenerate samples (near-singular system)")
    centre = mu + sigma * sol[:3]
    field = sigma * math.sqrt(max(float(sol[3] + sol[:3] @ sol[:3]), 0.0))
    return _finish(x, up_imu, np.linalg.solve(soft, centre), soft, field, settings)


class MagnetometerMonitor:
    """Per-sample calibration, anomaly flag and recalibration (module docstring).

    Inspectable: ``mag_ut`` (last calibrated field, list [3], overwritten),
    ``anomaly``, ``recalibrating``, ``field_error_ut``, ``dip_error_rad``,
    ``anomaly_us`` (how long the current anomaly has lasted), ``epoch``,
    counters ``recalibrations``, ``failed_fits``, ``nonfinite_count``, and
    ``last_fit_error``.
    """

    def __init__(
        self, settings: MagCalSettings = DEFAULT_MAGCAL_SETTINGS,
        calibration: MagCalibration | None = None,
    ) -> None:
        self.settings = settings
        self._buffer = np.zeros((settings.buffer_samples, 3))
        self._buffer_up = np.zeros((settings.buffer_samples, 3))
        self.mag_ut = [0.0, 0.0, 0.0]
        self.epoch = 0
        self.recalibrations = 0
        self.failed_fits = 0
        self.nonfinite_count = 0
        self.last_fit_error = ""
        self.set_calibration(calibration)

    def set_calibration(self, calibration: MagCalibration | None) -> None:
        """Install a calibration (None: collect one), clear the anomaly, bump ``epoch``."""
        self.calibration = calibration
        if calibration is not None:
            self._hard = calibration.hard_iron_ut
            self._soft = calibration.soft_iron
            self._field = calibration.field_ut
            self._dip = calibration.dip_rad
        self._dip_sum, self._dip_n = 0.0, 0
        self.anomaly = calibration is None
        self.recalibrating = calibration is None
        self.field_error_ut = 0.0
        self.dip_error_rad = 0.0
        self.anomaly_us = 0
        self._good_us = 0
        self._start_collection()
        self.epoch += 1

    def _start_collection(self) -> None:
        self._n_collected = 0
        self._since_collect_us = self.settings.collect_interval_us
        self._since_fit_us = self.settings.retry_interval_us

    def step(self, dt_us: int, mag_ut: Sequence[float], up_imu: Sequence[float] | None) -> bool:
        """One raw reading ``[3]`` µT; ``up_imu [3]`` unit up in the IMU frame or None.

        ``dt_us`` is the time since the previous call (non-positive counts as 0).
        Returns True when ``mag_ut`` is calibrated and not anomalous (usable for yaw).
        """
        s = self.settings
        dt = dt_us if dt_us > 0 else 0
        rx, ry, rz = mag_ut[0], mag_ut[1], mag_ut[2]
        if not (math.isfinite(rx) and math.isfinite(ry) and math.isfinite(rz)):
            self.nonfinite_count += 1
            return False
        if self.calibration is not None:
            h, w, m = self._hard, self._soft, self.mag_ut
            dx, dy, dz = rx - h[0], ry - h[1], rz - h[2]
            mx = m[0] = w[0] * dx + w[1] * dy + w[2] * dz
            my = m[1] = w[3] * dx + w[4] * dy + w[5] * dz
            mz = m[2] = w[6] * dx + w[7] * dy + w[8] * dz
            norm = math.sqrt(mx * mx + my * my + mz * mz)
            self.field_error_ut = norm - self._field
            bad = abs(self.field_error_ut) > s.field_tolerance_ut or norm == 0.0
            if up_imu is not None and not bad:
                sd = -(mx * up_imu[0] + my * up_imu[1] + mz * up_imu[2]) / norm
                dip = math.asin(min(1.0, max(-1.0, sd)))
                if self._dip is None:
                    self._learn_dip(dip)
                else:
                    self.dip_error_rad = dip - self._dip
                    bad = abs(self.dip_error_rad) > s.dip_tolerance_rad
            self._update_flag(bad, dt)
        if self.recalibrating:
            self._collect(dt, (rx, ry, rz), up_imu)
        return self.calibration is not None and not self.anomaly

    def _learn_dip(self, dip_rad: float) -> None:
        self._dip_sum += dip_rad
        self._dip_n += 1
        if self._dip_n >= self.settings.dip_learn_samples:
            self._dip = self._dip_sum / self._dip_n

    def _update_flag(self, bad: bool, dt_us: int) -> None:
        s = self.settings
        if bad:
            self.anomaly = True
            self._good_us = 0
        elif self.anomaly:
            self._good_us += dt_us
            if self._good_us >= s.anomaly_clear_us:
                self.anomaly = False
                self.anomaly_us = 0
                self.recalibrating = False  # the old model fits again: cancel
        if self.anomaly:
            self.anomaly_us += dt_us
            if self.anomaly_us >= s.recalibrate_after_us and not self.recalibrating:
                self.recalibrating = True
                self._start_collection()

    def _collect(self, dt_us: int, raw: tuple[float, float, float],
                 up_imu: Sequence[float] | None) -> None:
        s = self.settings
        self._since_collect_us += dt_us
        self._since_fit_us += dt_us
        if self._since_collect_us >= s.collect_interval_us:
            self._since_collect_us = 0
            i = self._n_collected % s.buffer_samples
            self._buffer[i] = raw
            self._buffer_up[i] = up_imu if up_imu is not None else (math.nan,) * 3
            self._n_collected += 1
        if (s.auto_fit and self._n_collected >= s.buffer_samples
                and self._since_fit_us >= s.retry_interval_us):
            self._since_fit_us = 0
            self.fit_now()

    @property
    def fit_pending(self) -> bool:
        """True when a recalibration has a full buffer (for a caller with ``auto_fit`` off)."""
        return self.recalibrating and self._n_collected >= self.settings.buffer_samples

    def fit_now(self) -> bool:
        """Fit the collected samples; True and a new calibration on success (not per tick)."""
        n = min(self._n_collected, self.settings.buffer_samples)
        up = self._buffer_up[:n] if np.any(np.isfinite(self._buffer_up[:n])) else None
        try:
            if self.calibration is not None and self.settings.recalibration_model == "hard_iron":
                soft = np.asarray(self.calibration.soft_iron).reshape(3, 3)
                cal = fit_hard_iron(self._buffer[:n], soft, up, self.settings)
            else:
                cal = fit_ellipsoid(self._buffer[:n], up, self.settings)
        except MagCalibrationError as err:
            self.failed_fits += 1
            self.last_fit_error = str(err)
            return False
        self.recalibrations += 1
        self.set_calibration(cal)
        return True
