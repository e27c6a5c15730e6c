"""int8 static post-training quantisation of an fp32 detector ONNX model.

:func:`quantize_int8` runs onnxruntime's ``quantize_static`` in QDQ format —
per-channel symmetric int8 weights in [−127, 127], asymmetric 8-bit activations
calibrated on training windows (:func:`calibration_reader`; 99.9-percentile by default),
int32 biases with scale s_in·s_w[c] and zero point 0, ReLU folded into the
activation range — then legalises the scales (:func:`align_scales`) and checks
that onnxruntime runs the result as integer kernels (:func:`integer_graph_ops`).

* **Activations are uint8 in the ONNX model** (onnxruntime's native x86 path;
  with int8 its s8→u8 rewrite leaves float Conv/Add islands); the payload stores
  them as int8 (TFLM's convention), zero point − 128: an exact bijection.
* **Requantisation.** onnxruntime computes round_half_even(float32(acc) ·
  float32(M)), M = s_in·s_w[c]/s_out in float32. :func:`align_scales` moves
  every conv/dense M onto a 2^-16 grid (raising s_w[c] — typically by under
  6 %, at most 25 % where float32 cannot reach the nearer grid points — and
  re-quantising that channel from fp32) and every residual-add ratio onto a
  2^-K grid (K keeps MLAS QLinearAdd's float32 terms exact). Then every float32
  operation onnxruntime performs is exact (accumulators < 2^24 are checked when
  the payload is built) and equals the payload's integer-only single rounding,
  ties to even (:mod:`pluto.runtime.int8`). Scales only grow: nothing new clips.
"""

from __future__ import annotations

import math
import tempfile
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pluto.recordings.atomic import write_bytes
from pluto.runtime.errors import ConfigError, ModelArtifactError

F32 = NDArray[np.float32]
CALIBRATION_METHODS = ("minmax", "entropy", "percentile")
INTEGER_OPS = frozenset({"QLinearConv", "QLinearAdd", "QGemm", "QLinearMatMul", "Gather", "Flatten",
                         "Transpose", "Unsqueeze", "Reshape", "Squeeze", "QuantizeLinear",
                         "DequantizeLinear"})
WEIGHT_QMAX = 127


@dataclass(frozen=True)
class QuantizeSettings:
    """PTQ settings, validated at construction (raises :class:`ConfigError`).

    ``calibrate_method`` "percentile" keeps the ``percentile`` range of |x| (99.9 %:
    on a trained default TCN 99.0 % test-label agreement with fp32, "minmax"
    98.0 % — it spends the 8 bits on rare peaks — but the logits of rare extreme
    windows get compressed: max |Δlogit| ≈ 12 against < 1); ``max_calibration_windows``
    (0 = all) subsamples evenly; ``stride_batches`` of ``batch_windows`` per
    collection round bound the calibrator's memory; ``requant_grid_bits`` K of the
    conv/dense 2^-K grid (16: float32 exact for |out| < 256); ``add_grid_bits``
    0 = per Add; ``align`` False keeps ORT's raw scales (then ORT and the payload
    differ near ties)."""

    calibrate_method: str = "percentile"
    percentile: float = 99.9
    max_calibration_windows: int = 8192
    batch_windows: int = 64
    stride_batches: int = 16
    requant_grid_bits: int = 16
    add_grid_bits: int = 0
    align: bool = True

    def __post_init__(self) -> None:
        if self.calibrate_method not in CALIBRATION_METHODS:
            raise ConfigError(f"QuantizeSettings.calibrate_method={self.calibrate_method!r}: "
                              f"expected one of {CALIBRATION_METHODS}")
        if self.max_calibration_windows < 0 or min(self.batch_windows, self.stride_batches) < 1:
            raise ConfigError("QuantizeSettings: max_calibration_windows >= 0, batch_windows "
                              "and stride_batches >= 1 expected")
        if not 50 < self.percentile <= 100:
            raise ConfigError(f"QuantizeSettings.percentile={self.percentile}: expected (50, 100]")
        if not 1 <= self.requant_grid_bits <= 16 or not 0 <= self.add_grid_bits <= 16:
            raise ConfigError("QuantizeSettings: grid bits expected in 1..16 (add: 0 = auto)")


DEFAULT_QUANTIZE = QuantizeSettings()


def _batches(windows: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]],
             batch: int, limit: int) -> list[F32]:
    """Equal-size batches (onnxruntime's histogram calibrators need that); a remainder
    smaller than ``batch`` is dropped. Arrays are subsampled evenly to ``limit``."""
    if not isinstance(windows, np.ndarray):
        parts = [np.asarray(c, np.float32) for c in windows]
        windows = np.concatenate(parts) if parts else np.zeros((0, 1, 1), np.float32)
        windows = windows[:limit] if limit else windows
    if windows.ndim != 3:
        raise ConfigError(f"calibration windows shape {windows.shape}; expected [N, T, C]")
    idx = np.arange(len(windows))
    if limit and len(idx) > limit:
        idx = np.linspace(0, len(windows) - 1, limit).round().astype(np.int64)
    size = min(batch, len(idx))
    return [np.ascontiguousarray(windows[idx[s:s + size]], np.float32)
            for s in range(0, len(idx) - size + 1, size)] if size else []


def calibration_reader(windows: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]],
                       input_name: str, settings: QuantizeSettings = DEFAULT_QUANTIZE) -> Any:
    """A :class:`WindowCalibrationReader` (an onnxruntime ``CalibrationDataReader``).

    ``windows``: an array ``[N, T, C]`` float32 or an iterable of such batches.
    """
    from onnxruntime.quantization import CalibrationDataReader

    class WindowCalibrationReader(CalibrationDataReader):  # type: ignore[misc]
        """Feeds ``{input_name: [B, T, C]}`` batches (``set_range`` selects a stride of them)."""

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


class QdqGraph:
    """Index of a QDQ graph: initialisers, producers, Q nodes per float tensor."""

    def __init__(self, model: Any) -> None:
        from onnx import numpy_helper

        self.nh = numpy_helper
        g = model.graph
        self.inits = {i.name: i for i in g.initializer}
        self.producer = {o: n for n in g.node for o in n.output}
        self.quants: dict[str, list[Any]] = {}
        for n in (n for n in g.node if n.op_type == "QuantizeLinear"):
            self.quants.setdefault(n.input[0], []).append(n)
        self.constants = {n.output[0]: n for n in g.node if n.op_type == "Constant"}

    def array(self, name: str) -> NDArray[Any]:
        return self.nh.to_array(self.inits[name])  # type: ignore[no-any-return]

    def value(self, name: str) -> NDArray[Any] | None:
        """An initialiser's or a ``Constant`` node's value (None if neither)."""
        if name in self.inits:
            return self.array(name)
        node = self.constants.get(name)
        attr = next((a for a in node.attribute if a.name == "value"), None) if node else None
        return None if attr is None else self.nh.to_array(attr.t)  # type: ignore[no-any-return]

    def set(self, name: str, value: NDArray[Any]) -> None:
        self.inits[name].CopyFrom(self.nh.from_array(value, name))

    def dq(self, tensor: str) -> Any:
        node = self.producer.get(tensor)
        if node is None or node.op_type != "DequantizeLinear":
            raise ModelArtifactError(f"tensor {tensor!r} is not dequantised; expected a QDQ graph")
        return node

    def source(self, tensor: str) -> str:
        """The float activation whose Q→DQ pair produced ``tensor``."""
        q = self.producer.get(self.dq(tensor).input[0])
        if q is None or q.op_type != "QuantizeLinear":
            raise ModelArtifactError(f"tensor {tensor!r}: its DequantizeLinear reads no Q node")
        return str(q.input[0])

    def scale_name(self, act: str) -> str:
        names = {q.input[1] for q in self.quants.get(act, [])}
        if len(names) != 1:
            raise ModelArtifactError(f"activation {act!r} has {len(names)} scale initialisers; "
                                     "expected exactly 1")
        return names.pop()

    def scale(self, act: str) -> np.float32:
        return np.float32(self.array(self.scale_name(act)))


def _solve(target: np.float32, guess: float, f: Any) -> np.float32 | None:
    """A float32 s near ``guess`` with f(s) == target, searching ±64 ulps."""
    s0 = np.float32(guess)
    up, down = s0, s0
    for _ in range(65):
        for cand in (up, down):
            if cand > 0 and f(cand) == target:
                return cand
        up = np.nextafter(up, np.float32(np.inf))
        down = np.nextafter(down, np.float32(0))
    return None


def _grid(x: float, bits: int, up: bool) -> float:
    q = x * 2.0**bits
    return max(1.0, math.ceil(q) if up else math.floor(q)) / 2.0**bits


MAX_GRID_MOVE = 0.25  # a ratio may move at most this far (relative) to find a reachable point


def _on_grid(value: float, bits: int, up: bool, guess: Any, f: Any) -> np.float32:
    """A float32 s with f(s) == r, r the first point of the 2^-bits grid from ``value``
    (rounding ``up`` or down) that has one; ``guess(r)`` starts the search.

    Not every grid point is reachable: when the float32 product inside ``f``
    falls in a binade coarser than its result's, ``f`` skips values, and for a
    small ratio (few grid steps per unit) a run of 20 consecutive grid points
    can be skipped (seen on a trained TCN: a ratio of 0.0028 moved 10.8 %).
    The search walks the grid up to :data:`MAX_GRID_MOVE` away from ``value``,
    or 16 grid points when those are farther (ratios below ~1e-3).
    :class:`QuantizeResult` records every change; the model report gives the
    largest.
    """
    r = _grid(value, bits, up)
    step = 2.0**-bits if up else -(2.0**-bits)  # up only ever coarsens: no new clipping
    for _ in range(max(16, math.ceil(MAX_GRID_MOVE * abs(value) / 2.0**-bits))):
        got = _solve(np.float32(r), guess(r), f)
        if got is not None:
            return got
        r += step
        if r <= 0:
            break
    raise ModelArtifactError(
        f"cannot place scale ratio {value:g} on the 2^-{bits} grid within "
        f"{MAX_GRID_MOVE:.0%} (or 16 grid points) of it")


def add_grid_bits(ratio_a: float, ratio_b: float) -> int:
    """K such that MLAS QLinearAdd's float32 terms (≤ 255 + 510·(r_a + r_b)) stay exact."""
    bound = 255 + 510 * (ratio_a + ratio_b) * 1.01
    k = min(16, 24 - math.ceil(math.log2(bound + 1)))
    if k < 1:
        raise ModelArtifactError(f"add ratios {ratio_a:g}, {ratio_b:g} too large to align")
    return k


def align_scales(qdq: Any, fp32: Any, settings: QuantizeSettings = DEFAULT_QUANTIZE
                 ) -> list[dict[str, Any]]:
    """Legalise the scales of a QDQ ``onnx.ModelProto`` in place (see the module docstring).

    ``fp32`` is the model it was quantised from (its weights are re-quantised).
    Returns one record per changed scale. Raises :class:`ModelArtifactError` for
    graphs outside the supported pattern.
    """
    g = QdqGraph(qdq)
    fp32_w = {i.name: g.nh.to_array(i) for i in fp32.graph.initializer}
    changes: list[dict[str, Any]] = []
    scales: dict[str, np.float32] = {}

    def get(act: str) -> np.float32:
        return scales.get(act, g.scale(act))

    def put(act: str, value: np.float32, kind: str = "activation") -> None:
        old = get(act)
        if value != old:
            scales[act] = value
            changes.append({"kind": kind, "name": act, "old": float(old), "new": float(value),
                            "relative_change": float(value / old - 1.0)})

    fixed: set[str] = set()  # activations whose scale an earlier Add has pinned
    for node in (n for n in qdq.graph.node if n.op_type == "Add"):
        a, b, c = g.source(node.input[0]), g.source(node.input[1]), node.output[0]
        sa, sb, sc = get(a), get(b), get(c)
        bits = settings.add_grid_bits or add_grid_bits(float(sa / sc), float(sb / sc))
        if a in fixed and b in fixed:
            continue  # cannot align both; the payload builder reports it as inexact
        free = [a, b]
        if a in fixed or b in fixed:  # the pinned input's ratio fixes the output scale
            sf = get(a if a in fixed else b)
            free = [b if a in fixed else a]
            put(c, _on_grid(float(sf / sc), bits, False, lambda r, n=sf: float(n) / r,
                            lambda d, n=sf: np.float32(n / d)))
        sc = get(c)
        for v in free:
            put(v, _on_grid(float(get(v) / sc), bits, True, lambda r, d=sc: r * float(d),
                            lambda n, d=sc: np.float32(n / d)))
        fixed |= {a, b, c}
    for act, value in scales.items():
        g.set(g.scale_name(act), np.array(value, np.float32))
    for node in (n for n in qdq.graph.node if n.op_type in ("Conv", "Gemm")):
        changes += _align_weights(g, node, fp32_w, settings.requant_grid_bits)
    return changes


def _align_weights(g: QdqGraph, node: Any, fp32_w: dict[str, NDArray[Any]], bits: int
                   ) -> list[dict[str, Any]]:
    s_x, s_y = g.scale(g.source(node.input[0])), g.scale(node.output[0])
    wdq = g.dq(node.input[1])
    w_name = str(wdq.input[0]).removesuffix("_quantized")
    if w_name not in fp32_w:
        raise ModelArtifactError(f"node {node.name!r}: no fp32 weight {w_name!r} to re-quantise")
    axis = next((a.i for a in wdq.attribute if a.name == "axis"), 1)
    w = np.moveaxis(fp32_w[w_name].astype(np.float32), axis, 0)
    absmax = np.abs(w.reshape(w.shape[0], -1)).max(axis=1)
    new_s = np.empty(len(absmax), np.float32)
    for c, m in enumerate(absmax):
        s_min = max(float(m) / WEIGHT_QMAX, 1e-30)
        new_s[c] = _on_grid(float(s_x) * s_min / float(s_y), bits, True,
                            lambda r: r * float(s_y) / float(s_x),
                            lambda s: np.float32(np.float32(s_x * s) / s_y))
    old_s = g.array(wdq.input[1]).astype(np.float32).reshape(-1)
    wq = np.clip(np.rint(w / new_s.reshape((-1,) + (1,) * (w.ndim - 1))), -WEIGHT_QMAX,
                 WEIGHT_QMAX).astype(np.int8)
    g.set(wdq.input[0], np.moveaxis(wq, 0, axis))
    g.set(wdq.input[1], new_s.reshape(g.array(wdq.input[1]).shape))
    if len(node.input) > 2 and node.input[2]:
        bdq = g.dq(node.input[2])
        b_name = str(bdq.input[0]).removesuffix("_quantized")
        b_scale = (s_x * new_s).astype(np.float32)
        bq = np.rint(fp32_w[b_name].astype(np.float64) / b_scale.astype(np.float64))
        if np.abs(bq).max() >= 2**31:
            raise ModelArtifactError(f"node {node.name!r}: bias does not fit int32")
        g.set(bdq.input[0], bq.astype(np.int32))
        g.set(bdq.input[1], b_scale.reshape(g.array(bdq.input[1]).shape))
    return [{"kind": "weight", "name": f"{w_name}[{c}]", "old": float(o), "new": float(n),
             "relative_change": float(n / o - 1.0)} for c, (o, n) in enumerate(zip(old_s, new_s,
                                                                                strict=True))]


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
        raise ConfigError("no calibration windows; expected [N, T, C] training windows")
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

    ``windows``: ``[N, T, C]`` float32 training windows (or batches of them).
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
    changes = align_scales(qdq, fp32, settings) if settings.align else []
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
