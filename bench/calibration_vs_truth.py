"""Temperature-indexed gyro calibration against the synthetic truth (issue 3, acceptance 2).

Per subject (the test subject and the largest training subject of the
default set, all samples), the firmware's calibration chain runs over the
raw stream: :class:`StillnessGate` (device stillness, rotation included; see
``runtime/stationary.py``) → :meth:`TemperatureCalibrator.accumulate` of the
samples of every still block. Printed: the gate's verdicts, the bins the
ICI rule declared calibrated, and in each of them
``|estimated − true gyro bias|`` (max over axes, °/s) against the truth's
``bias_table`` at the bin's temperature. Goal: ≤ 0.05 °/s in every
calibrated bin.

*Yaw drift without magnetometer*, calibrated vs not: :class:`OrientationFilter`
without field over the same recording, (a) on the raw gyro, (b) on the gyro
through the table this session left behind (what the next power cycle
applies). Same definition as ``orientation_vs_fusion.py`` (slope of the
yaw error after its initial value, °/h). Goal: (b) ≥ 3× lower than (a).

*At rest* (a supplement, clearly not the acceptance data): the worn-headset
recordings contain no device stillness at all (the head never rests:
printed), so the same chain is also run on the generator's own sensor model
(``recordings.synth.sensors.sample_imu``, the subject's own profile, its
warm-up curve) for a headset lying still for the subject's duration, and
that table is applied to the worn recording for (b').

    .venv/bin/python bench/calibration_vs_truth.py [--data DIR]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np
import truth_common as tc

from pluto.recordings.synth import behaviour, sensors
from pluto.recordings.synth.kinematics import ImuMotion
from pluto.recordings.synth.profile import SubjectProfile
from pluto.runtime import rotation
from pluto.runtime.calibration import BiasTable, TemperatureCalibrator
from pluto.runtime.orientation import OrientationFilter
from pluto.runtime.preprocessing import STANDARD_GRAVITY_M_S2
from pluto.runtime.stationary import StillnessGate

F64 = tc.F64


def calibrate(t_us: Any, temperature_c: F64, gyro: F64, accel: F64
              ) -> tuple[TemperatureCalibrator, StillnessGate]:
    """Gate + calibrator over a raw stream."""
    cal, gate = TemperatureCalibrator(), StillnessGate()
    dt = np.diff(np.asarray(t_us), prepend=int(t_us[0]) - 2000).tolist()
    g, a, temp = gyro.tolist(), accel.tolist(), temperature_c.tolist()
    for i, d in enumerate(dt):
        if gate.step(d, temp[i], g[i], a[i]):
            for tb, gb, ab in zip(gate.block_temperature_c, gate.block_gyro_rad_s,
                                  gate.block_accel_m_s2, strict=True):
                cal.accumulate(tb, gb, ab)
    return cal, gate


def bin_errors(cal: TemperatureCalibrator, summary: dict[str, Any]) -> list[tuple[float, float]]:
    """``(temperature_c, max-axis |error| °/s)`` of every calibrated gyro bin."""
    bt = summary["bias_table"]
    temps, true = np.array(bt["temperature_c"]), np.array(bt["gyro_bias_rad_s"])
    centres = cal.settings.bin_centres_c()
    out = []
    for b in np.flatnonzero(cal.table.gyro.calibrated):
        t = float(centres[b])
        ref = np.array([np.interp(t, temps, true[:, k]) for k in range(3)])
        out.append((t, float(np.degrees(np.abs(cal.table.gyro.bias[b] - ref).max()))))
    return out


def yaw_drift_no_mag(sub: tc.Subject, table: BiasTable | None) -> float:
    """Yaw drift °/h of our filter without magnetometer (module docstring)."""
    gyro, accel = sub.gyro_rad_s, sub.accel_m_s2
    if table is not None:
        gyro, accel = table.apply_batch(sub.temperature_c, gyro, accel)
    q = OrientationFilter().run(sub.dt_us, gyro, accel)
    return tc.score_orientation(sub.t_us, q, sub.truth["q_world_imu"]).yaw_drift_deg_h


def rest_stream(sub: tc.Subject, seed: int) -> tuple[Any, F64, F64, F64, F64]:
    """The generator's sensor model for this subject's headset lying still (module docstring)."""
    p = dict(sub.summary["profile"])
    for k, v in p.items():
        if isinstance(v, list):
            p[k] = tuple(tuple(r) if isinstance(r, list) else r for r in v)
    prof = SubjectProfile(**p)
    n = round(prof.duration_s * behaviour.GRID_HZ) + 1
    t = np.arange(n) / behaviour.GRID_HZ
    q = np.tile(sub.truth["q_world_imu"][0], (n, 1))
    force = rotation.rotate_inverse(q, STANDARD_GRAVITY_M_S2 * tc.UP)
    motion = ImuMotion(t, q, np.zeros((n, 3)), np.zeros((n, 3)), force, np.zeros((n, 3)))
    rng = np.random.default_rng([seed, 99])
    field = sensors.field_model(rng, prof.duration_s)
    imu = sensors.sample_imu(rng, prof, motion, field, 500.0)
    t_us = np.rint(imu.times.t_s * 1e6).astype(np.int64)
    return t_us, imu.temperature_c, imu.gyro_rad_s, imu.accel_m_s2, imu.truth_gyro_bias_rad_s


def head_rest_fraction(sub: tc.Subject) -> float:
    """Fraction of 0.5 s blocks in which the true head rate stays below 0.2 °/s."""
    q = sub.truth["q_world_imu"]
    dq = rotation.multiply(rotation.conjugate(q[:-1]), q[1:])
    rate = np.degrees(np.linalg.norm(rotation.to_rotvec(dq), axis=1) / np.diff(sub.t_us * 1e-6))
    n = len(rate) // 250
    return float(np.mean(rate[: n * 250].reshape(n, 250).max(axis=1) < 0.2))


def report(label: str, cal: TemperatureCalibrator, gate: StillnessGate,
           summary: dict[str, Any]) -> bool:
    errs = bin_errors(cal, summary)
    worst = max((e for _, e in errs), default=float("nan"))
    print(f"  {label}: still blocks {gate.still_blocks}/{gate.blocks}; gyro bins calibrated "
          f"{len(errs)}; ICI restarts {cal.gyro_bins.restarts}")
    if errs:
        print("    bin °C : |error| °/s  " + ", ".join(f"{t:.1f}: {e:.3f}" for t, e in errs))
        print(f"    worst {worst:.3f} °/s ({'MET' if worst <= 0.05 else 'MISSED'} ≤ 0.05)")
    return bool(errs) and worst <= 0.05


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: make one)")
    ap.add_argument("--no-rest", action="store_true", help="skip the at-rest supplement")
    args = ap.parse_args()
    root = tc.dataset_root(args.data)
    names = [tc.test_subject(root), tc.largest_train_subject(root)]
    print(f"data: {root}")
    for i, name in enumerate(names):
        sub = tc.load_subject(root, name)
        t0, t1 = sub.temperature_c[0], sub.temperature_c[-1]
        print(f"\n{name} ({'test' if i == 0 else 'largest train'}; {sub.duration_s:.0f} s, "
              f"{t0:.1f} → {t1:.1f} °C); true head at rest (< 0.2 °/s for 0.5 s) in "
              f"{head_rest_fraction(sub):.2%} of the time")
        cal, gate = calibrate(sub.t_us, sub.temperature_c, sub.gyro_rad_s, sub.accel_m_s2)
        worn_ok = report("worn recording", cal, gate, sub.summary)
        raw = yaw_drift_no_mag(sub, None)
        worn = yaw_drift_no_mag(sub, cal.table)
        print(f"  yaw drift without magnetometer: raw gyro {raw:.0f} °/h; with this "
              f"session's table {worn:.0f} °/h (ratio {abs(raw) / max(abs(worn), 1e-9):.2f}, "
              f"{'MET' if abs(worn) * 3 <= abs(raw) else 'MISSED'} ≥ 3×)")
        print(f"  acceptance on the worn recording: {'MET' if worn_ok else 'MISSED'}")
        if args.no_rest:
            continue
        t_us, temp, gyro, accel, _ = rest_stream(sub, i)
        rcal, rgate = calibrate(t_us, temp, gyro, accel)
        report("supplement, headset at rest", rcal, rgate, sub.summary)
        rest = yaw_drift_no_mag(sub, rcal.table)
        print(f"  yaw drift without magnetometer with the at-rest table: {rest:.0f} °/h "
              f"(ratio {abs(raw) / max(abs(rest), 1e-9):.2f}, "
              f"{'MET' if abs(rest) * 3 <= abs(raw) else 'MISSED'} ≥ 3×)")
    if not math.isfinite(raw):
        raise SystemExit("non-finite result")


if __name__ == "__main__":
    main()
