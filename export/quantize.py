"""int8 static post-training quantisation of an fp32 detector ONNX model.

:func:`quantize_int8` runs onnxruntime's ``quantize_static`` in QDQ format —
per-channel symmetric int8 weights in [−127, 127], asymmetric 8-bit activations
calibrated on training windows
(:func:`~pluto.export.int8_calibration.calibration_reader`; 99.9-percentile by
default, :class:`~pluto.export.quantize_settings.QuantizeSettings`), int32
biases with scale s_in·s_w[c] and zero point 0, ReLU folded into the
activation range — then legalises the scales
(:func:`~pluto.export.scale_alignment.align_scales`) and checks that
onnxruntime runs the result as integer kernels (:func:`integer_graph_ops`).
:func:`quantize_baseline_int8` quantises the CNN and LSTM baselines for the
host-side comparison.

**Activations are uint8 in the ONNX model** (onnxruntime's native x86 path;
with int8 its s8→u8 rewrite leaves float Conv/Add islands); the payload stores
them as int8 (TFLM's convention), zero point − 128: an exact bijection.
"""

from __future__ import annotations

import tempfile
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pluto.export.int8_calibration import calibration_reader
from pluto.export.quantize_settings import DEFAULT_QUANTIZE, QuantizeSettings
from pluto.export.scale_alignment import align_scales, widen_input_range
from pluto.recordings.atomic import write_bytes
from pluto.runtime.errors import ConfigError, ModelArtifactError

INTEGER_OPS = frozenset({"QLinearConv", "QLinearAdd", "QGemm", "QLinearMatMul", "Gather", "Flatten",
                         "Transpose", "Unsqueeze", "Reshape", "Squeeze", "QuantizeLinear",
                         "DequantizeLinear"})


@dataclass(frozen=True)
class QuantizeResult:
    """What :func:`quantize_int8` did: output, calibration windows, scale changes, ORT ops."""

    path: Path
    calibration_windows: int
    adjustments: list[dict[str, Any]] = field(default_factory=list)
    ort_ops: dict[str, int] = field(default_factory=dict)

    def max_relative_change(self, kind: str) -> float:
        """Largest relative scale increase of ``kind`` (``"weight"`` or ``"activation"``)."""
        return max((a["relative_change"] for a in self.adjustments if a["kind"] == kind),
                   default=0.0)


def integer_graph_ops(int8_path: Path) -> dict[str, int]:
    """Op counts of the graph onnxruntime actually runs (after its QDQ fusions).

    Raises :class:`ModelArtifactError` if a float compute op survives (then ORT
    would not compute what the payload computes).
    """
    import onnx
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
        opts.optimized_model_filepath = str(Path(tmp) / "optimized.onnx")
        ort.InferenceSession(str(int8_path), opts, providers=["CPUExecutionProvider"])
        ops = Counter(n.op_type for n in onnx.load(opts.optimized_model_filepath).graph.node)
    stray = sorted(set(ops) - INTEGER_OPS)
    if stray or ops["QuantizeLinear"] > 1 or ops["DequantizeLinear"] > 1:
        raise ModelArtifactError(f"{int8_path}: onnxruntime keeps float ops {stray or dict(ops)}; "
                                 "expected only integer kernels between one Quantize/Dequantize")
    return dict(ops)


def _quantize_static_qdq(src: Path, dst: Path, reader: Any, settings: QuantizeSettings) -> None:
    """onnxruntime ``quantize_static`` in QDQ format with this module's recipe (see the
    module docstring): per-channel symmetric int8 weights, uint8 activations from
    ``settings``' calibration, strided collection so the calibrator's memory stays
    bounded. Raises :class:`ConfigError` for an empty ``reader``."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    n = len(reader)
    if n == 0:
        raise ConfigError("no calibration windows; expected [N, window_samples, channels] "
                          "training windows")
    method = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
              "percentile": CalibrationMethod.Percentile}[settings.calibrate_method]
    stride = max(d for d in range(1, min(settings.stride_batches, n) + 1) if n % d == 0)
    options = {"ActivationSymmetric": False, "WeightSymmetric": True, "DedicatedQDQPair": True,
               "CalibStridedMinMax": stride, "CalibPercentile": settings.percentile}
    quantize_static(str(src), str(dst), reader, quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=method, extra_options=options)


def quantize_int8(fp32_model: Path | bytes, out_path: Path,
                  windows: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]],
                  settings: QuantizeSettings = DEFAULT_QUANTIZE) -> QuantizeResult:
    """Quantise ``fp32_model`` (path or bytes) to ``out_path`` calibrated on ``windows``.

    ``windows``: ``[N, window_samples, channels]`` float32 training windows (or batches of them).
    With ``settings.align`` the input range is widened by ``settings.input_headroom``
    (:func:`~pluto.export.scale_alignment.widen_input_range`, recorded in the
    result's ``adjustments`` as kind ``"input"``) before the scales are aligned.
    Raises :class:`ModelArtifactError` if the model cannot be quantised to an
    all-integer graph, :class:`ConfigError` for bad windows.
    """
    import onnx

    from pluto.export.onnx_export import fold_causal_slices

    fp32 = onnx.load_from_string(fp32_model) if isinstance(fp32_model, bytes) else onnx.load(
        str(fp32_model))  # fold (again) in case the caller's exporter did not
    fold_causal_slices(fp32)
    reader = calibration_reader(windows, fp32.graph.input[0].name, settings)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "qdq.onnx"
        onnx.save(fp32, str(src))
        _quantize_static_qdq(src, dst, reader, settings)
        qdq = onnx.load(str(dst))
    changes: list[dict[str, Any]] = []
    if settings.align and settings.input_headroom is not None:
        widened = widen_input_range(qdq, settings.input_headroom)
        changes += [widened] if widened is not None else []
    changes += align_scales(qdq, fp32, settings) if settings.align else []
    onnx.checker.check_model(qdq)
    write_bytes(Path(out_path), qdq.SerializeToString())
    ops = integer_graph_ops(Path(out_path))
    return QuantizeResult(Path(out_path), reader.windows_served, changes, ops)


BASELINE_KINDS = ("cnn", "lstm")


def quantize_baseline_int8(fp32_model: Path, out_path: Path, kind: str,
                           windows: NDArray[np.floating[Any]],
                           settings: QuantizeSettings = DEFAULT_QUANTIZE) -> QuantizeResult:
    """int8 ONNX of a CNN or LSTM baseline, for the host-side comparison only (no payload).

    * ``cnn``: the same static QDQ call as :func:`quantize_int8`
      (:func:`_quantize_static_qdq`: per-channel symmetric int8 weights, uint8
      activations calibrated on ``windows`` with ``settings``) but without the
      scale alignment, which only matters where a payload must match
      onnxruntime bit for bit.
    * ``lstm``: onnxruntime's *dynamic* quantisation (int8 weights of the LSTM
      and the head; activations quantised per call from their observed range):
      onnxruntime has no static int8 LSTM kernel, and ``DynamicQuantizeLSTM`` is
      what it runs for an int8 LSTM. ``windows`` are not used.
    """
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    if kind not in BASELINE_KINDS:
        raise ConfigError(f"quantize_baseline_int8 kind={kind!r}: expected one of {BASELINE_KINDS}")
    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / "int8.onnx"
        served = 0
        if kind == "cnn":
            fp32 = onnx.load(str(fp32_model))
            reader = calibration_reader(windows, fp32.graph.input[0].name, settings)
            _quantize_static_qdq(Path(fp32_model), dst, reader, settings)
            served = reader.windows_served
        else:
            quantize_dynamic(str(fp32_model), str(dst), weight_type=QuantType.QInt8,
                             op_types_to_quantize=["LSTM", "MatMul", "Gemm"])
        model = onnx.load(str(dst))
    onnx.checker.check_model(model)
    write_bytes(Path(out_path), model.SerializeToString())
    ops = Counter(n.op_type for n in model.graph.node)
    return QuantizeResult(Path(out_path), served, [], dict(ops))
