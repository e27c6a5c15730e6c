"""Calibration windows for int8 post-training quantisation (an onnxruntime data reader).

Owns :func:`calibration_reader`: equal-size batches of ``[N, window_samples, channels]`` training
windows, evenly subsampled, fed to onnxruntime's calibrators.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pluto.export.quantize_settings import DEFAULT_QUANTIZE, QuantizeSettings
from pluto.runtime.errors import ConfigError

F32 = NDArray[np.float32]


def _batches(windows: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]],
             batch: int, limit: int) -> list[F32]:
    """Equal-size batches (onnxruntime's histogram calibrators need that); a remainder
    smaller than ``batch`` is dropped. Arrays are subsampled evenly to ``limit``."""
    if not isinstance(windows, np.ndarray):
        parts = [np.asarray(c, np.float32) for c in windows]
        windows = np.concatenate(parts) if parts else np.zeros((0, 1, 1), np.float32)
        windows = windows[:limit] if limit else windows
    if windows.ndim != 3:
        raise ConfigError(f"calibration windows shape {windows.shape}; "
                          "expected [N, window_samples, channels]")
    idx = np.arange(len(windows))
    if limit and len(idx) > limit:
        idx = np.linspace(0, len(windows) - 1, limit).round().astype(np.int64)
    size = min(batch, len(idx))
    return [np.ascontiguousarray(windows[idx[s:s + size]], np.float32)
            for s in range(0, len(idx) - size + 1, size)] if size else []


def calibration_reader(windows: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]],
                       input_name: str, settings: QuantizeSettings = DEFAULT_QUANTIZE) -> Any:
    """A :class:`WindowCalibrationReader` (an onnxruntime ``CalibrationDataReader``).

    ``windows``: an array ``[N, window_samples, channels]`` float32 or an iterable of such batches.
    """
    from onnxruntime.quantization import CalibrationDataReader

    class WindowCalibrationReader(CalibrationDataReader):  # type: ignore[misc]
        """Feeds ``{input_name: [B, window_samples, channels]}`` batches (``set_range``
        selects a stride of them)."""

        def __init__(self) -> None:
            self.batches = _batches(windows, settings.batch_windows,
                                    settings.max_calibration_windows)
            self.windows_served = 0
            self.set_range(0, len(self.batches))

        def __len__(self) -> int:
            return len(self.batches)

        def set_range(self, start_index: int, end_index: int) -> None:
            self._it = iter(self.batches[start_index:end_index])

        def get_next(self) -> dict[str, F32] | None:
            batch = next(self._it, None)
            if batch is None:
                return None
            self.windows_served += len(batch)
            return {input_name: batch}

    return WindowCalibrationReader()
