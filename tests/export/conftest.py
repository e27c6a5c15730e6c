"""Fixtures of the export tests: a quantised tiny TCN with its payload; one real (tiny) TCN
training run, exported, and its device C builds."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pluto.export.payload import PayloadBuild, build_payload
from pluto.export.quantize import QuantizeResult, quantize_int8
from pluto.export.quantize_settings import QuantizeSettings
from pluto.runtime import payload_format as pf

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


@dataclass(frozen=True)
class DeviceExport:
    """An exported tiny TCN (trained on the small set) and its test subject's int8 windows."""

    folder: Path
    payload: pf.Payload
    blob: bytes
    windows_q: np.ndarray  # every window of the test subject, int8 [N, T, C]


@pytest.fixture(scope="session")
def device_export(small_set: Path, tmp_path_factory: pytest.TempPathFactory) -> DeviceExport:
    """``pluto train --model tcn`` (8 channels, 2 epochs) on the small set, ``pluto export``."""
    pytest.importorskip("torch")
    from pluto.export.device_measure import quantize_windows, test_windows
    from pluto.export.pipeline import export_run
    from pluto.export.train import TrainSettings, train
    from pluto.export.windows import WindowSettings

    root = tmp_path_factory.mktemp("device")
    # the same tiny run as test_train.py's (FAST, SPARSE, TINY_TCN there)
    train("tcn", small_set, root / "run", settings=TrainSettings(epochs=2, lstm_epochs=3,
          batch_size=128), windows=WindowSettings(stride_s=0.02, eval_stride_s=0.05),
          model_overrides={"channels": 8}, progress=False)
    out = export_run(root / "run", root / "art", calibration_windows=256, progress=False).out_dir
    bundle = pf.load_bundle(out)
    window = bundle.payload.tensors[bundle.payload.input_tensor].shape[0]
    x = quantize_windows(bundle.payload, test_windows(small_set, window, stride=1))
    return DeviceExport(out, bundle.payload, bundle.path("payload").read_bytes(), x)


@pytest.fixture(scope="session")
def host_library(device_export: DeviceExport, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The exported C runtime built for this machine with zig cc (skips without ziglang)."""
    pytest.importorskip("ziglang")
    from pluto.export.device_c import build_host_library

    return build_host_library(tmp_path_factory.mktemp("host") / "libpluto_detector.so",
                              device_export.folder)
