"""Magnetometer hard/soft-iron calibration and magnetic-anomaly detection.

Owns the per-sample monitor (:class:`MagnetometerMonitor`) that calibrates
each reading, flags anomalies (the orientation filter suspends yaw correction
on them) and recalibrates when an anomaly persists. The fits it uses
(:func:`fit_ellipsoid`, :func:`fit_hard_iron`), the calibration record
(:class:`MagCalibration`) and the settings live in :mod:`pluto.runtime.magfit`
and are re-exported here.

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
``recalibration_model="full"`` (with ``reference_field_ut`` a first
calibration falls back to a hard-iron fit with identity soft iron when the
ellipsoid fit is refused). A success replaces the calibration (new ``B``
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

import numpy as np
from numpy.typing import NDArray

from pluto.runtime.magfit import (
    DEFAULT_MAGCAL_SETTINGS,
    MagCalibration,
    MagCalibrationError,
    MagCalSettings,
    dip_angles_rad,
    fit_ellipsoid,
    fit_hard_iron,
)

F64 = NDArray[np.float64]
__all__ = [
    "DEFAULT_MAGCAL_SETTINGS", "MagCalSettings", "MagCalibration", "MagCalibrationError",
    "MagnetometerMonitor", "dip_angles_rad", "fit_ellipsoid", "fit_hard_iron",
]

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
            elif self.calibration is None and self.settings.reference_field_ut is not None:
                try:  # a first calibration: full if the coverage allows, else hard iron
                    cal = fit_ellipsoid(self._buffer[:n], up, self.settings)
                except MagCalibrationError:
                    cal = fit_hard_iron(self._buffer[:n], np.eye(3), up, self.settings)
            else:
                cal = fit_ellipsoid(self._buffer[:n], up, self.settings)
        except MagCalibrationError as err:
            self.failed_fits += 1
            self.last_fit_error = str(err)
            return False
        self.recalibrations += 1
        self.set_calibration(cal)
        return True
