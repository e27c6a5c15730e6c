"""Magnetic-anomaly flag against the synthetic truth (issue 3, acceptance 3).

The firmware pipeline of ``bench/orientation_vs_fusion.py`` (accelerometer
bias and magnetometer calibration from the first 60 s, then
:class:`OrientationFilter` with a :class:`MagnetometerMonitor` fed with the
filter's up estimate) runs over each subject; the monitor's ``anomaly`` flag
(held between the 100 Hz field samples) is compared, sample by sample, with
the generator's truth: anomalous where ``disturbance_ut`` (the norm of the
room's field disturbance at the IMU, walls' steel and transient sources)
exceeds 5 µT. Goals: ≥ 90 % of the anomalous time flagged, < 5 % of the
non-anomalous time flagged. Printed for the test subject (the acceptance)
and every other subject, with the flagged fraction by disturbance size.

    .venv/bin/python bench/anomaly_detection.py [--data DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from pathlib import Path

import numpy as np
import orientation_vs_fusion as ov
import truth_common as tc

from pluto.runtime import magcal
from pluto.runtime.orientation import OrientationFilter

THRESHOLD_UT = 5.0


def flags(sub: tc.Subject, fit_s: float, site_field_ut: float | None) -> np.ndarray:
    """The monitor's anomaly flag at every IMU sample ``[N]`` bool."""
    table, _ = ov.accel_table(sub, fit_s)
    _, accel = table.apply_batch(sub.temperature_c, sub.gyro_rad_s, sub.accel_m_s2)
    sub = dataclasses.replace(sub, accel_m_s2=accel)
    cal, settings, _ = ov.mag_calibration(sub, fit_s, site_field_ut)
    mon = magcal.MagnetometerMonitor(settings, cal)
    f = OrientationFilter(mag_monitor=mon)
    out = np.zeros(len(sub.t_us), dtype=bool)
    gyro, acc, mag = sub.gyro_rad_s.tolist(), sub.accel_m_s2.tolist(), sub.mag_ut.tolist()
    has = np.isfinite(sub.mag_ut[:, 0]).tolist()
    for i, dt in enumerate(sub.dt_us.tolist()):
        f.step(dt, gyro[i], acc[i], mag[i] if has[i] else None)
        out[i] = mon.anomaly
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: make one)")
    ap.add_argument("--fit-s", type=float, default=60.0)
    ap.add_argument("--site-field-ut", type=float, default=52.0, help="0: fit the radius")
    args = ap.parse_args()
    root = tc.dataset_root(args.data)
    test = tc.test_subject(root)
    names = [test] + [n for n in tc.subject_folders(root) if n != test]
    site = args.site_field_ut if args.site_field_ut > 0 else None
    print(f"data: {root}; anomalous = disturbance_ut > {THRESHOLD_UT} µT")
    print(f"{'subject':12s} {'anomalous':>10s} {'flagged of anomalous':>21s} "
          f"{'flagged of clean':>17s}   flagged by disturbance (µT bin: fraction)")
    result = {}
    for name in names:
        sub = tc.load_subject(root, name)
        flag = flags(sub, args.fit_s, site)
        d = sub.truth["disturbance_ut"]
        bad = d > THRESHOLD_UT
        hit = float(flag[bad].mean()) if bad.any() else float("nan")
        false = float(flag[~bad].mean())
        edges = [0, 2, 3, 4, 5, 7, 10, 20, 100]
        by = []
        for lo, hi in itertools.pairwise(edges):
            m = (d > lo) & (d <= hi)
            if m.any():
                by.append(f"{lo}-{hi}: {flag[m].mean():.2f}")
        result[name] = (hit, false)
        label = f"{name}{' (test)' if name == test else ''}"
        print(f"{label:12s} {bad.mean():10.1%} {hit:21.1%} {false:17.1%}   {', '.join(by)}")
    hit, false = result[test]
    print()
    print(f"{'MET   ' if hit >= 0.9 else 'MISSED'} ≥ 90 % of anomalous time flagged "
          f"(test subject: {hit:.1%})")
    print(f"{'MET   ' if false < 0.05 else 'MISSED'} < 5 % of clean time flagged "
          f"(test subject: {false:.1%})")


if __name__ == "__main__":
    main()
