"""ONNX fp32 export of a run's stages, checked against torch with onnxruntime.

:func:`export_fp32` writes, for every stage of a run folder:

- window models (``tcn.onnx``, ``cnn.onnx``, ``lstm.onnx``): input
  ``accel_window`` ``[batch, T, 3]`` float32 (dynamic batch), output ``logits``
  ``[batch, 1, 2]``;
- Pluto's stage 2 as a *one-step* model ``logit_lstm_step.onnx``: inputs
  ``logits_in`` ``[1, 2]``, ``h_in`` and ``c_in`` ``[num_layers, 1, hidden]``;
  outputs ``logits_out`` ``[1, 2]``, ``h_out``, ``c_out`` (same shapes). The
  caller carries the state: zeros at start, then ``h_in ← h_out``,
  ``c_in ← c_out`` every tick. The gates are explicit MatMul/Add/Sigmoid/Tanh/Mul
  (no ONNX ``LSTM`` op), PyTorch gate order i, f, g, o;
- ``onnx_fp32.json``: per model the file, SHA-256, opset, inputs/outputs with
  shapes, op types, and the parity figures.

Every causal ``Conv`` + ``Slice`` pair that torch emits for
:class:`~pluto.export.models.CausalConv1d` is folded into one ``Conv`` with
``pads = [(k-1)·d, 0]`` (:func:`fold_causal_slices`), so a TCN graph is
Transpose → (Conv, Relu, Add)* → Gather → Gemm → Unsqueeze. Opset 17,
exported with torch's TorchScript exporter (``dynamo=False``: no onnxscript
dependency). Each model is checked with ``onnx.checker`` and run in an
onnxruntime ``InferenceSession`` against torch on seeded random inputs (window
models at batch 1 and 8; the step model over a 64-tick sequence with the state
fed back, against both ``LogitLSTM.step`` and ``nn.LSTM`` over the whole
sequence); a max abs difference above ``tolerance`` (1e-4) raises
:class:`ModelArtifactError`. ONNX metadata ``pluto.*`` records the stage, window
length, IMU rate and class order. Files are written atomically.
"""

from __future__ import annotations

import hashlib
import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pluto.export import runs
from pluto.recordings.atomic import write_bytes
from pluto.runtime.errors import ModelArtifactError

if TYPE_CHECKING:  # torch is the 'train' extra: imported inside the functions that need it
    import torch
    from torch import nn

    from pluto.export import models

OPSET = 17
TOLERANCE = 1e-4
MANIFEST = "onnx_fp32.json"
CLASSES = "stillness,motion"


def _export_bytes(module: nn.Module, args: tuple[torch.Tensor, ...], input_names: list[str],
                  output_names: list[str], dynamic_axes: dict[str, dict[int, str]] | None
                  ) -> bytes:
    import torch

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "model.onnx"
        torch.onnx.export(module, args, path, input_names=input_names,
                          output_names=output_names, dynamic_axes=dynamic_axes,
                          opset_version=OPSET, dynamo=False, do_constant_folding=True)
        return path.read_bytes()


def _constants(graph: Any) -> dict[str, np.ndarray]:
    from onnx import numpy_helper

    values = {init.name: numpy_helper.to_array(init) for init in graph.initializer}
    for node in graph.node:
        if node.op_type == "Constant" and node.attribute and node.attribute[0].name == "value":
            values[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
    return values


def _remove_dead_nodes(graph: Any) -> None:
    outputs = {o.name for o in graph.output}
    while True:
        used = outputs | {i for n in graph.node for i in n.input}
        dead = [n for n in graph.node if not any(o in used for o in n.output)]
        if not dead:
            return
        for node in dead:
            graph.node.remove(node)


def fold_causal_slices(model: Any) -> int:
    """Fold ``Conv(pads=[p, p])`` → ``Slice(axis 2, 0:-p)`` into ``Conv(pads=[p, 0])``.

    Edits the ``onnx.ModelProto`` in place; returns the number of folds.
    """
    graph = model.graph
    consts = _constants(graph)
    consumers: dict[str, list[Any]] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    folds = 0
    for conv in [n for n in graph.node if n.op_type == "Conv"]:
        users = consumers.get(conv.output[0], [])
        if len(users) != 1 or users[0].op_type != "Slice":
            continue
        sl = users[0]
        pads = next((a for a in conv.attribute if a.name == "pads"), None)
        if pads is None or len(pads.ints) != 2 or pads.ints[0] != pads.ints[1] or not pads.ints[0]:
            continue
        p = int(pads.ints[0])
        try:
            starts, ends, axes = (consts[sl.input[k]].tolist() for k in (1, 2, 3))
            steps = consts[sl.input[4]].tolist() if len(sl.input) > 4 else [1]
        except (KeyError, IndexError):
            continue
        if starts != [0] or ends != [-p] or axes not in ([2], [-1]) or steps != [1]:
            continue
        pads.ints[:] = [p, 0]
        conv.output[0] = sl.output[0]
        graph.node.remove(sl)
        folds += 1
    _remove_dead_nodes(graph)
    return folds


def _finish(data: bytes, meta: dict[str, str], fold: bool) -> tuple[bytes, int]:
    import onnx

    model = onnx.load_from_string(data)
    folds = fold_causal_slices(model) if fold else 0
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = f"pluto.{key}", value
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString(), folds


def _session(data: bytes) -> Any:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])


def _io_spec(sess: Any) -> dict[str, Any]:
    return {"inputs": [{"name": i.name, "shape": list(i.shape)} for i in sess.get_inputs()],
            "outputs": [{"name": o.name, "shape": list(o.shape)} for o in sess.get_outputs()]}


def export_window_model(model: nn.Module, window: int, meta: dict[str, str],
                        rng: np.random.Generator) -> tuple[bytes, dict[str, Any]]:
    """ONNX bytes of a window model and its parity record (max abs diff at batch 1 and 8)."""
    import torch

    model = model.eval()
    data = _export_bytes(model, (torch.zeros(1, window, 3),), ["accel_window"], ["logits"],
                         {"accel_window": {0: "batch"}, "logits": {0: "batch"}})
    data, folds = _finish(data, meta, fold=True)
    sess = _session(data)
    diffs = []
    for batch in (1, 8):
        x = (rng.standard_normal((batch, window, 3)) * 2.0).astype(np.float32)
        with torch.no_grad():
            ref = model(torch.from_numpy(x)).numpy()
        got = sess.run(["logits"], {"accel_window": x})[0]
        if got.shape != ref.shape:
            raise ModelArtifactError(f"ONNX logits shape {got.shape}; expected {ref.shape}")
        diffs.append(float(np.abs(got - ref).max()))
    return data, {"max_abs_diff": max(diffs), "checked_batches": [1, 8],
                  "causal_slices_folded": folds, **_io_spec(sess)}


def export_logit_lstm_step(lstm: models.LogitLSTM, meta: dict[str, str],
                           rng: np.random.Generator, steps: int = 64
                           ) -> tuple[bytes, dict[str, Any]]:
    """ONNX bytes of the one-step LogitLSTM and its parity record over ``steps`` ticks."""
    import torch

    from pluto.export import models

    lstm = lstm.eval()
    h0, c0 = lstm.zero_state(1)
    data = _export_bytes(models.LogitLSTMStep(lstm), (torch.zeros(1, 2), h0, c0),
                         ["logits_in", "h_in", "c_in"], ["logits_out", "h_out", "c_out"], None)
    data, _ = _finish(data, meta, fold=False)
    sess = _session(data)
    seq = (rng.standard_normal((steps, 2)) * 3.0).astype(np.float32)
    h, c = h0.numpy(), c0.numpy()
    th, tc = h0, c0
    got, stepped = [], []
    with torch.no_grad():
        for t in range(steps):
            out, h, c = sess.run(None, {"logits_in": seq[t:t + 1], "h_in": h, "c_in": c})
            ref, th, tc = lstm.step(torch.from_numpy(seq[t:t + 1]), th, tc)
            got.append(out)
            stepped.append(ref.numpy())
        whole, (wh, wc) = lstm(torch.from_numpy(seq)[None])
    got_a = np.concatenate(got)
    diff_step = float(np.abs(got_a - np.concatenate(stepped)).max())
    diff_seq = float(max(np.abs(got_a - whole[0].numpy()).max(), np.abs(h - wh.numpy()).max(),
                         np.abs(c - wc.numpy()).max()))
    return data, {"max_abs_diff": max(diff_step, diff_seq), "vs_torch_step": diff_step,
                  "vs_torch_lstm_sequence": diff_seq, "checked_steps": steps,
                  "state_shape": list(h0.shape), **_io_spec(sess)}


def export_fp32(run_dir: Path, out_dir: Path | None = None, *, seed: int = 0,
                tolerance: float = TOLERANCE) -> dict[str, Any]:
    """Export every stage of ``run_dir`` to ``out_dir`` (default: ``run_dir``).

    Returns the manifest written to ``out_dir/onnx_fp32.json``. Raises
    :class:`ModelArtifactError` for a missing/corrupt run or a parity failure.
    """
    import onnx

    from pluto.export import models

    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir
    config = runs.load_config(run_dir)
    window = int(config["windows"]["window_samples"])
    rng = np.random.default_rng(seed)
    files: dict[str, Any] = {}
    blobs: dict[str, bytes] = {}
    for stage in config["stages"]:
        model = runs.load_stage(run_dir, stage, config)
        meta = {"stage": stage, "window_samples": str(window), "classes": CLASSES,
                "rate_hz": str(config["windows"]["rate_hz"]),
                "device_stride_s": str(config["windows"]["device_stride_s"]),
                "checkpoint_sha256": str(config["stages"][stage].get("sha256", ""))}
        if isinstance(model, models.LogitLSTM):
            name = f"{stage}_step.onnx"
            data, record = export_logit_lstm_step(model, meta, rng)
        else:
            name = f"{stage}.onnx"
            data, record = export_window_model(model, window, meta, rng)
        if not record["max_abs_diff"] <= tolerance:
            raise ModelArtifactError(
                f"{name}: onnxruntime differs from torch by {record['max_abs_diff']:.3g} "
                f"(> {tolerance:g}); the export is wrong")
        ops = sorted({n.op_type for n in onnx.load_from_string(data).graph.node})
        blobs[name] = data
        files[stage] = {"file": name, "sha256": hashlib.sha256(data).hexdigest(),
                        "opset": OPSET, "op_types": ops,
                        "parameters": models.count_parameters(model), **record}
    for name, data in blobs.items():  # only once every stage has passed its parity check
        write_bytes(out / name, data)
    manifest = {"run_dir": str(run_dir.resolve()), "model": config["model"],
                "tolerance": tolerance, "window_samples": window,
                "rate_hz": config["windows"]["rate_hz"], "models": files,
                "versions": runs.versions()}
    runs.write_json(out / MANIFEST, manifest)
    return manifest
