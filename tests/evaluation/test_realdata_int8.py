"""The real-data section's int8 columns (``evaluation/realdata.py:int8_columns``).

Reference: the fp32 TCN on onnxruntime (agreement) and a trace scaled far
beyond the calibration windows (saturation must then show).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pluto.evaluation import detectors
from pluto.evaluation.realdata import int8_columns

WINDOW = 24


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(fp32 ONNX, int8 bundle folder) of a tiny TCN calibrated on unit-variance windows."""
    import torch

    from pluto.export.models import TCN
    from pluto.export.onnx_export import export_window_model
    from pluto.export.payload import build_payload, write_bundle
    from pluto.export.quantize import quantize_int8
    from pluto.export.quantize_settings import QuantizeSettings

    torch.manual_seed(4)
    folder = tmp_path_factory.mktemp("int8_bundle")
    model = TCN(channels=6, kernel_size=3, dilations=(1, 2, 4), window_samples=WINDOW).eval()
    data, _ = export_window_model(model, WINDOW, {"stage": "tcn"}, np.random.default_rng(4))
    fp32 = folder / "tcn.onnx"
    fp32.write_bytes(data)
    calib = np.random.default_rng(5).normal(0.0, 1.0, (128, WINDOW, 3)).astype(np.float32)
    q = quantize_int8(fp32, folder / "tcn_int8.onnx", calib, QuantizeSettings(batch_windows=32))
    write_bundle(folder, build_payload(q.path))
    return fp32, folder


def test_int8_columns_report_agreement_and_saturation(bundle: tuple[Path, Path]) -> None:
    fp32, folder = bundle
    accel = np.random.default_rng(6).normal(0.0, 1.0, (2000, 3)).astype(np.float32)
    cols = {}
    for scale in (1.0, 20.0):  # like the calibration set, and far beyond it
        fn, window = detectors.onnx_window_fn(fp32)
        x = accel * np.float32(scale)
        labels = detectors.run_window_model(fn, window, x, 5)
        cols[scale] = int8_columns(folder, labels, x, window, 5)
    assert set(cols[1.0]) == {"TCN int8 motion %", "TCN fp32/int8 agreement %",
                              "int8 input clipped %", "int8 worst layer clipped %"}
    assert float(cols[1.0]["TCN fp32/int8 agreement %"]) > 90.0
    assert float(cols[1.0]["int8 input clipped %"]) < 1.0
    assert float(cols[20.0]["int8 input clipped %"]) > 50.0  # ±20σ on a ±4σ range
    wrong = int8_columns(folder, labels, x, WINDOW + 1, 5)
    assert wrong == {"TCN int8 motion %": f"(window {WINDOW} != {WINDOW + 1})"}
