"""Fixtures of the device C tests: one real (tiny) TCN training run, exported, and its builds."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pluto.runtime import payload_format as pf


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
    from pluto.export.train import train
    from tests.export.test_train import FAST, SPARSE, TINY_TCN

    root = tmp_path_factory.mktemp("device")
    train("tcn", small_set, root / "run", settings=FAST, windows=SPARSE,
          model_overrides=TINY_TCN, progress=False)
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
