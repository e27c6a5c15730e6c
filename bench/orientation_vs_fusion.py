"""Orientation against the synthetic truth: ours vs x-io Fusion (issue 3, acceptance 1).

Runs, on the same raw inputs at the same sample times (each IMU sample's own
``dt``), against the true ``q_world_imu`` of a subject (default: the test
subject of the default set):

* *ours + mag*: :class:`OrientationFilter` (online gyro-bias estimate) with
  the raw magnetometer through a :class:`MagnetometerMonitor` (calibration,
  anomaly rejection, recalibration);
* *ours, no mag*;
* *Fusion + mag* / *Fusion, no mag*: ``imufusion.Ahrs`` (NWU, gain 0.5,
  gyroscope range 2000 °/s, acceleration and magnetic rejection 10°,
  rejection timeout 5 s: Fusion's own recommended settings), fed through
  ``imufusion.Bias`` (its stationary gyro-offset estimator, defaults 3 °/s,
  3 s) as Fusion's examples do, with the same *calibrated* field; also
  *Fusion+mag noBias* without it (the better of the two is the comparison).

*Magnetometer calibration* (both filters): :func:`fit_hard_iron` on every
raw field sample of the first ``--mag-fit-s`` seconds (default 60), identity
soft iron, radius fixed at the site's field strength ``--site-field-ut``
(default 52 µT, DESIGN §3's lab value; ``--site-field-ut 0`` fits the
radius too). The full 9-parameter ellipsoid fit is refused on worn-headset
data (head motion covers only a cap of directions; the ratio is printed).
*Accelerometer calibration* (both filters): its bias (20–60 mg, a tilt
error no attitude filter can see, printed as the floor it sets) is fitted
by :func:`fit_accel_bias` (sphere of radius g through the quiet 0.1 s
blocks) on the same first ``--mag-fit-s`` seconds, installed in a
:class:`BiasTable` (one calibrated bin, held at other temperatures) and
applied to every sample as the firmware does (gyro bins empty: our filter
estimates the gyro bias online, Fusion with ``imufusion.Bias``).
``--raw-accel`` skips it.

*Metrics* (after 10 s of start-up): tilt error = angle between the
estimated and true up in the IMU frame, RMS; yaw error = twist about world
z of ``q_est ⊗ q_true⁻¹``, unwrapped, minus its mean over the first second
(each filter's own initial yaw alignment); *yaw drift* = least-squares slope
of that error over the run, °/h; *excursion* = its largest magnitude.
Goals: tilt RMS ≤ 1°, yaw drift ≤ 5 °/h with magnetometer, ours no worse
than Fusion on either.

    .venv/bin/python bench/orientation_vs_fusion.py [--data DIR] [--subject NAME]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np
import truth_common as tc

from pluto.runtime import accelcal, magcal
from pluto.runtime.calibration import BiasTable
from pluto.runtime.orientation import OrientationFilter
from pluto.runtime.preprocessing import STANDARD_GRAVITY_M_S2

F64 = tc.F64


def mag_calibration(sub: tc.Subject, fit_s: float, site_field_ut: float | None
                    ) -> tuple[magcal.MagCalibration, magcal.MagCalSettings, str]:
    """The bench's magnetometer calibration (module docstring) and a note on the full fit."""
    settings = magcal.MagCalSettings(reference_field_ut=site_field_ut)
    t = (sub.t_us - sub.t_us[0]) * 1e-6
    sel = (t < fit_s) & np.isfinite(sub.mag_ut[:, 0])
    try:
        magcal.fit_ellipsoid(sub.mag_ut[sel])
        note = "full ellipsoid fit accepted (not used)"
    except magcal.MagCalibrationError as err:
        note = f"full ellipsoid fit refused: {err}"
    return magcal.fit_hard_iron(sub.mag_ut[sel], np.eye(3), None, settings), settings, note


def accel_table(sub: tc.Subject, fit_s: float) -> tuple[BiasTable, F64]:
    """A bias table holding the accelerometer bias fitted on the first ``fit_s`` seconds."""
    table = BiasTable()
    t = (sub.t_us - sub.t_us[0]) * 1e-6
    first = t < fit_s
    bias = accelcal.fit_accel_bias(accelcal.quiet_blocks(sub.accel_m_s2[first]))
    s = table.settings
    b = round((float(np.median(sub.temperature_c[first])) - s.temperature_min_c) / s.bin_width_c)
    table.accel.bias[b], table.accel.calibrated[b], table.accel.count[b] = bias, True, 1
    table.accel.rebuild()
    return table, bias


def run_ours(sub: tc.Subject, cal: magcal.MagCalibration | None,
             settings: magcal.MagCalSettings) -> tuple[F64, OrientationFilter]:
    """Our filter over the subject; ``cal`` None runs without the magnetometer."""
    mon = magcal.MagnetometerMonitor(settings, cal) if cal is not None else None
    f = OrientationFilter(mag_monitor=mon)
    out = np.empty((len(sub.t_us), 4))
    gyro, accel, mag = sub.gyro_rad_s.tolist(), sub.accel_m_s2.tolist(), sub.mag_ut.tolist()
    has_mag = np.isfinite(sub.mag_ut[:, 0]).tolist()
    for i, dt in enumerate(sub.dt_us.tolist()):
        out[i] = f.step(dt, gyro[i], accel[i], mag[i] if (has_mag[i] and mon) else None)
    return out, f


def run_fusion(sub: tc.Subject, cal: magcal.MagCalibration | None, use_bias: bool = True
               ) -> F64:
    """``imufusion.Ahrs`` (+ ``imufusion.Bias``) over the subject, quaternions ``[N, 4]``."""
    import imufusion

    rate = 1e6 / float(np.median(sub.dt_us))
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(
        sample_rate=rate, convention=imufusion.CONVENTION_NWU, gain=0.5,
        gyroscope_range=2000.0, acceleration_rejection=10.0, magnetic_rejection=10.0,
        rejection_timeout=5.0))
    bias = imufusion.Bias()
    bias.set_settings(imufusion.BiasSettings(sample_rate=rate))
    gyro_deg = np.degrees(sub.gyro_rad_s)
    accel_g = sub.accel_m_s2 / STANDARD_GRAVITY_M_S2
    mag = cal.apply(sub.mag_ut) if cal is not None else sub.mag_ut
    has_mag = np.isfinite(mag[:, 0]) & (cal is not None)
    out = np.empty((len(sub.t_us), 4))
    for i, dt in enumerate(sub.dt_us.tolist()):
        g = bias.update(gyro_deg[i]) if use_bias else gyro_deg[i]
        ahrs.set_sample_period(dt * 1e-6)
        if has_mag[i]:
            ahrs.update(g, accel_g[i], mag[i])
        else:
            ahrs.update_no_magnetometer(g, accel_g[i])
        out[i] = ahrs.get_quaternion()
    return out


def accel_bias_tilt_floor_deg(sub: tc.Subject) -> float:
    """RMS tilt the true accelerometer bias alone causes (its part across gravity)."""
    from pluto.runtime import rotation

    up = rotation.rotate_inverse(sub.truth["q_world_imu"], tc.UP)
    b = sub.truth["accel_bias_m_s2"]
    across = b - np.sum(b * up, axis=1, keepdims=True) * up
    return float(np.degrees(np.sqrt(np.mean(np.sum(across**2, axis=1)))) / STANDARD_GRAVITY_M_S2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: make one)")
    ap.add_argument("--subject", default=None, help="subject name (default: the test subject)")
    ap.add_argument("--mag-fit-s", type=float, default=60.0)
    ap.add_argument("--site-field-ut", type=float, default=52.0, help="0: fit the radius")
    ap.add_argument("--raw-accel", action="store_true", help="no accelerometer calibration")
    args = ap.parse_args()
    root = tc.dataset_root(args.data)
    name = args.subject or tc.test_subject(root)
    sub = tc.load_subject(root, name)
    floor = accel_bias_tilt_floor_deg(sub)
    accel_note = "raw (--raw-accel)"
    if not args.raw_accel:
        table, bias = accel_table(sub, args.mag_fit_s)
        true_b = sub.truth["accel_bias_m_s2"][np.argmin(np.abs(sub.t_us - sub.t_us[0]
                                                               - 30_000_000))]
        accel_note = (f"bias {np.round(bias / STANDARD_GRAVITY_M_S2 * 1e3, 1).tolist()} mg "
                      f"(true at 30 s {np.round(true_b / STANDARD_GRAVITY_M_S2 * 1e3, 1).tolist()}"
                      f" mg), from the quiet blocks of the first {args.mag_fit_s:g} s")
        _, accel = table.apply_batch(sub.temperature_c, sub.gyro_rad_s, sub.accel_m_s2)
        sub = dataclasses.replace(sub, accel_m_s2=accel)
    site = args.site_field_ut if args.site_field_ut > 0 else None
    cal, settings, note = mag_calibration(sub, args.mag_fit_s, site)
    print(f"data: {root}  subject: {name} ({sub.duration_s:.0f} s, {len(sub.t_us)} samples)")
    print(f"magnetometer: {note}")
    print(f"  used: hard iron {np.round(cal.hard_iron_ut, 2).tolist()} µT (true "
          f"{np.round(sub.summary['profile']['hard_iron_ut'], 2).tolist()}), field "
          f"{cal.field_ut:.1f} µT, from the first {args.mag_fit_s:g} s")
    print(f"accelerometer: {accel_note}")
    print(f"  tilt floor of the raw accelerometer's true bias (any filter): {floor:.2f}° RMS")
    q_true = sub.truth["q_world_imu"]
    runs = {}
    ours_mag, f_mag = run_ours(sub, cal, settings)
    runs["ours + mag"] = ours_mag
    runs["ours, no mag"] = run_ours(sub, None, settings)[0]
    runs["Fusion + mag"] = run_fusion(sub, cal)
    runs["Fusion, no mag"] = run_fusion(sub, None)
    runs["Fusion+mag noBias"] = run_fusion(sub, cal, use_bias=False)
    print(f"\n{'run':16s} {'tilt RMS °':>10s} {'tilt p99 °':>10s} {'yaw drift °/h':>14s} "
          f"{'yaw excursion °':>16s}")
    scores = {}
    for label, q in runs.items():
        s = tc.score_orientation(sub.t_us, q, q_true)
        scores[label] = s
        print(f"{label:16s} {s.tilt_rms_deg:10.3f} {s.tilt_p99_deg:10.3f} "
              f"{s.yaw_drift_deg_h:14.1f} {s.yaw_excursion_deg:16.2f}")
    mon = f_mag.mag_monitor
    assert mon is not None
    print(f"\nours + mag: monitor recalibrations {mon.recalibrations}, failed fits "
          f"{mon.failed_fits}; final gyro bias estimate "
          f"{np.degrees(f_mag.gyro_bias_rad_s).round(3).tolist()} °/s vs true "
          f"{np.degrees(sub.truth['gyro_bias_rad_s'][-1]).round(3).tolist()} °/s")
    om = scores["ours + mag"]
    fm = min(scores["Fusion + mag"], scores["Fusion+mag noBias"], key=lambda s: s.tilt_rms_deg)
    on, fn = scores["ours, no mag"], scores["Fusion, no mag"]
    goals = [
        ("tilt RMS ≤ 1° (ours + mag)", om.tilt_rms_deg <= 1.0),
        ("tilt RMS ≤ 1° (ours, no mag)", on.tilt_rms_deg <= 1.0),
        ("yaw drift ≤ 5 °/h with mag (ours)", abs(om.yaw_drift_deg_h) <= 5.0),
        ("ours tilt ≤ Fusion's (mag / no mag)",
         om.tilt_rms_deg <= fm.tilt_rms_deg and on.tilt_rms_deg <= fn.tilt_rms_deg),
        ("ours |yaw drift| ≤ Fusion's (mag / no mag)",
         abs(om.yaw_drift_deg_h) <= abs(fm.yaw_drift_deg_h)
         and abs(on.yaw_drift_deg_h) <= abs(fn.yaw_drift_deg_h)),
    ]
    print()
    for text, ok in goals:
        print(f"{'MET   ' if ok else 'MISSED'} {text}")
    if not math.isfinite(om.tilt_rms_deg):
        raise SystemExit("non-finite result")


if __name__ == "__main__":
    main()
