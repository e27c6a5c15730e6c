"""Run each detector over a subject's md-flavour acceleration → per-sample labels.

Every detector is causal and its label is *held* between evaluations (zero-
order hold, as on the device): window models (CNN, LSTM, TCN; ONNX fp32 and
int8 through onnxruntime, and the int8 payload through the integer reference
kernels of :mod:`pluto.runtime.int8`) are evaluated on the window ending at
every ``stride``-th sample; Pluto (TCN → stateful logit LSTM) runs at the
device cadence (10 Hz), as it was trained; adaptive Otsu steps every sample.
Before the first full window the label is stillness.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from pluto.runtime.errors import ModelArtifactError

if TYPE_CHECKING:
    from pluto.runtime.otsu import OtsuSettings

F32 = NDArray[np.float32]
I8 = NDArray[np.int8]
BATCH = 2048

LogitFn = Callable[[F32], F32]  # windows [B, T, 3] → logits [B, 1, 2]


def hold(n: int, ends: NDArray[np.int64], labels: NDArray[np.integer]) -> I8:
    """Per-sample labels from labels at ``ends`` (sorted), held until the next end."""
    out = np.zeros(n, np.int8)
    if len(ends) == 0:
        return out
    idx = np.searchsorted(ends, np.arange(n), side="right") - 1
    ok = idx >= 0
    out[ok] = np.asarray(labels, np.int8)[idx[ok]]
    return out


def window_ends(n: int, window: int, stride: int) -> NDArray[np.int64]:
    """End indices of the windows the device would evaluate (the first full one, then every
    ``stride`` samples)."""
    return np.arange(window - 1, n, max(1, stride), dtype=np.int64)


def batched_logits(fn: LogitFn, accel_m_s2: F32, window: int, ends: NDArray[np.int64]) -> F32:
    """Logits ``[E, 2]`` of ``fn`` on the windows ending at ``ends``, in batches."""
    view = sliding_window_view(np.ascontiguousarray(accel_m_s2, np.float32), window, axis=0)
    out = np.zeros((len(ends), 2), np.float32)
    for a in range(0, len(ends), BATCH):
        e = ends[a : a + BATCH]
        batch = np.ascontiguousarray(view[e - window + 1].transpose(0, 2, 1))
        out[a : a + len(e)] = np.asarray(fn(batch), np.float32).reshape(len(e), -1)[:, :2]
    return out


def ort_session(path: Path) -> Any:
    """A single-model onnxruntime session on the CPU (raises ModelArtifactError)."""
    import onnxruntime as ort

    try:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 2
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ModelArtifactError(f"{path}: cannot load ONNX model ({exc})") from exc


def onnx_window_fn(path: Path) -> tuple[LogitFn, int]:
    """``(logit function, window samples)`` of a window model ``[batch, T, 3] → [batch, 1, 2]``."""
    sess = ort_session(path)
    inp = sess.get_inputs()[0]
    window = inp.shape[1]
    if not isinstance(window, int):
        raise ModelArtifactError(f"{path}: input {inp.name} {inp.shape}; expected a fixed T")
    name = inp.name

    def fn(x: F32) -> F32:
        return np.asarray(sess.run(None, {name: x})[0], np.float32)

    return fn, window


def int8_kernel_fn(bundle_dir: Path) -> tuple[LogitFn, int]:
    """``(logit function, window samples)`` of the int8 payload on the reference kernels."""
    from pluto.runtime.int8 import Int8Interpreter
    from pluto.runtime.payload_format import load_bundle

    bundle = load_bundle(bundle_dir)
    interp = Int8Interpreter(bundle.payload, batch=256)
    window = int(interp.input_info.shape[0])
    return lambda x: np.asarray(interp.run(x)[0], np.float32), window


def labels_from_logits(logits: F32) -> NDArray[np.int8]:
    """Class index (0 stillness, 1 motion) of logits ``[E, 2]``."""
    return np.argmax(logits, axis=1).astype(np.int8)


def run_window_model(fn: LogitFn, window: int, accel_m_s2: F32, stride: int) -> I8:
    """Per-sample held labels of a window model evaluated every ``stride`` samples."""
    ends = window_ends(len(accel_m_s2), window, stride)
    return hold(
        len(accel_m_s2), ends, labels_from_logits(batched_logits(fn, accel_m_s2, window, ends))
    )


def run_pluto(
    tcn: LogitFn, window: int, lstm_step: Path, accel_m_s2: F32, device_stride: int
) -> I8:
    """Pluto at the device cadence: TCN logits every ``device_stride`` samples → logit LSTM."""
    sess = ort_session(lstm_step)
    names = [i.name for i in sess.get_inputs()]
    shapes = {i.name: i.shape for i in sess.get_inputs()}
    if names[:1] != ["logits_in"] or "h_in" not in shapes or "c_in" not in shapes:
        raise ModelArtifactError(f"{lstm_step}: inputs {names}; expected logits_in, h_in, c_in")
    h = np.zeros(shapes["h_in"], np.float32)
    c = np.zeros(shapes["c_in"], np.float32)
    ends = window_ends(len(accel_m_s2), window, device_stride)
    logits = batched_logits(tcn, accel_m_s2, window, ends)
    out = np.zeros(len(ends), np.int8)
    for k in range(len(ends)):
        y, h, c = sess.run(None, {"logits_in": logits[k : k + 1], "h_in": h, "c_in": c})
        out[k] = int(np.argmax(y))
    return hold(len(accel_m_s2), ends, out)


def run_otsu(t_s: NDArray[np.float64], accel_m_s2: NDArray[np.float64],
             settings: OtsuSettings | None = None) -> I8:
    """The adaptive Otsu baseline (runtime defaults unless ``settings``), stepped per sample."""
    from pluto.runtime.otsu import DEFAULT_OTSU_SETTINGS, OtsuDetector

    det = OtsuDetector(settings or DEFAULT_OTSU_SETTINGS)
    t_us = np.rint(np.asarray(t_s) * 1e6).astype(np.int64).tolist()
    return np.array(
        [det.step(t, a) for t, a in zip(t_us, np.asarray(accel_m_s2).tolist(), strict=True)],
        np.int8,
    )
