"""Fixtures of the export tests: a quantised tiny TCN with its payload."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pluto.export.payload import PayloadBuild, build_payload
from pluto.export.quantize import QuantizeResult, quantize_int8
from pluto.export.quantize_settings import QuantizeSettings

WINDOW = 32


@dataclass
class Tiny:
    """A quantised tiny TCN: fp32 and int8 ONNX paths, the quantisation result, the payload."""

    fp32: Path
    result: QuantizeResult
    build: PayloadBuild
    windows: np.ndarray
    model: object


def build_tiny(folder: Path, channels: int = 8, window: int = WINDOW, seed: int = 0,
              dilations: tuple[int, ...] = (1, 2, 4, 8), kernel_size: int = 3) -> Tiny:
    """Build, export (torch helper's exporter), quantise and convert a TCN (small by default)."""
    import torch

    from pluto.export.models import TCN
    from pluto.export.onnx_export import export_window_model

    torch.manual_seed(seed)
    model = TCN(channels=channels, kernel_size=kernel_size, dilations=dilations,
                window_samples=window).eval()
    rng = np.random.default_rng(seed)
    data, _ = export_window_model(model, window, {"stage": "tcn"}, rng)
    fp32 = folder / "tcn.onnx"
    folder.mkdir(parents=True, exist_ok=True)
    fp32.write_bytes(data)
    t = np.arange(window)[None, :, None]
    calib = (rng.normal(0, 1.5, (256, window, 3)) * (1 + np.sin(t / 5.0))).astype(np.float32)
    result = quantize_int8(fp32, folder / "tcn_int8.onnx", calib,
                           QuantizeSettings(batch_windows=32))
    test = (rng.normal(0, 1.5, (300, window, 3)) * (1 + np.sin(t / 5.0))).astype(np.float32)
    return Tiny(fp32, result, build_payload(result.path), test, model)


@pytest.fixture(scope="session")
def make_tiny() -> Callable[..., Tiny]:
    """:func:`build_tiny`: ``(folder, channels=8, window=32, seed=0, dilations, kernel_size)``."""
    return build_tiny
