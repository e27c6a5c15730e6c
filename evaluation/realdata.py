"""Real-data sanity check: the synthetic-trained detectors on real head-IMU recordings.

The ClassyGlass recordings (``../shared/data/classyglass_head_imu``: sitting,
standing with frequent head turns, walking; 100 Hz, no motion capture) are
imported in memory (:mod:`pluto.recordings.importers`), resampled to the
model's IMU rate, and run through the *device* path — no ground-truth
orientation exists, so the orientation comes from the firmware's own
:class:`~pluto.runtime.orientation.OrientationFilter` (gyro + accelerometer,
no magnetometer, no temperature table) — then :mod:`pluto.runtime.preprocessing`
and each detector. The figure per recording is the fraction of time
labelled *motion*; sitting and standing should be mostly stillness (turning
the head moves the IMU, so not all of it), walking mostly motion.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pluto.evaluation import detectors
from pluto.recordings import importers
from pluto.runtime import preprocessing, timebase
from pluto.runtime.orientation import OrientationFilter

F64 = NDArray[np.float64]


def device_accel(t_s: F64, accel_m_s2: F64, gyro_rad_s: F64, rate_hz: float) -> F64:
    """World-frame, gravity-removed, high-passed acceleration from the device's own filter."""
    filt = OrientationFilter()
    dt_us = np.rint(np.diff(t_s, prepend=t_s[0] - 1.0 / rate_hz) * 1e6).astype(np.int64)
    q = np.array(
        [
            filt.step(int(d), g, a)
            for d, g, a in zip(
                dt_us.tolist(), gyro_rad_s.tolist(), accel_m_s2.tolist(), strict=True
            )
        ]
    )
    settings = preprocessing.PreprocessSettings(rate_hz=rate_hz)
    return preprocessing.preprocess_batch(q, accel_m_s2, settings)


def sanity_rows(
    src: Path, window_models: dict[str, Path], logit_lstm_step: Path | None, rate_hz: float = 500.0
) -> list[dict[str, Any]]:
    """One row per recording: activity, duration and % of time labelled motion per detector."""
    rows = []
    stride = max(1, round(0.01 * rate_hz))
    device = timebase.device_stride(rate_hz)
    for name, activity, files in importers.find_classyglass(src):
        sub = importers.classyglass_subject(files, name, activity, rate_hz).subject
        t = sub.accel_m_s2.t_s
        acc = device_accel(t, sub.accel_m_s2.values, sub.gyro_rad_s.values, rate_hz)
        row: dict[str, Any] = {
            "recording": name,
            "activity": activity,
            "duration s": f"{t[-1] - t[0]:.0f}",
        }
        labels = {"Otsu": detectors.run_otsu(t, acc)}
        acc32 = acc.astype(np.float32)
        for model, path in window_models.items():
            fn, window = detectors.onnx_window_fn(path)
            labels[model] = detectors.run_window_model(fn, window, acc32, stride)
            if model == "TCN" and logit_lstm_step is not None:
                labels["Pluto"] = detectors.run_pluto(fn, window, logit_lstm_step, acc32, device)
        for k, y in labels.items():
            row[f"{k} motion %"] = f"{100.0 * float(np.mean(y)):.1f}"
        rows.append(row)
    return rows
