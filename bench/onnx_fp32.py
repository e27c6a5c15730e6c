"""fp32 ONNX of a training run: test accuracy vs torch, and onnxruntime latency per tick.

Exports the run (``pluto.export.onnx_export.export_fp32``), then on the run's
held-out test subject runs the window model in onnxruntime on every 10 ms
window and compares its accuracy and logits with torch's; for a Pluto run it
also steps ``logit_lstm_step.onnx`` at 10 Hz with the state fed back. Latency:
median and 99th percentile wall time of one batch-1 call (one device tick)
on one thread, over 2000 calls.

    .venv/bin/python bench/onnx_fp32.py RUN_DIR [--data DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from pluto.export import onnx_export, runs
from pluto.export.windows import WindowSettings, make_splits, samples


def _session(path: Path) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def _latency_ms(call: Callable[[], object], n: int = 2000) -> tuple[float, float]:
    times = []
    for _ in range(n):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times)), 1e3 * float(np.quantile(times, 0.99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run", type=Path)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: the run's)")
    args = ap.parse_args()
    config = runs.load_config(args.run)
    out = Path(tempfile.mkdtemp())
    manifest = onnx_export.export_fp32(args.run, out)
    ws = WindowSettings(**{k: v for k, v in config["windows"].items()
                           if k in WindowSettings.__dataclass_fields__})
    splits = make_splits(args.data or Path(config["data_root"]), ws)
    assert splits.test is not None
    arch = "tcn" if config["model"] == "pluto" else config["model"]
    model = runs.load_stage(args.run, arch, config)
    sess = _session(out / manifest["models"][arch]["file"])
    correct_onnx = correct_torch = 0
    max_diff = 0.0
    for lo in range(0, len(splits.test), 512):
        idx = np.arange(lo, min(lo + 512, len(splits.test)))
        x = splits.test.x(idx)
        got = sess.run(["logits"], {"accel_window": x})[0][:, 0]
        with torch.no_grad():
            ref = model(torch.from_numpy(x))[:, 0].numpy()
        max_diff = max(max_diff, float(np.abs(got - ref).max()))
        y = splits.test.y(idx)
        correct_onnx += int((got.argmax(1) == y).sum())
        correct_torch += int((ref.argmax(1) == y).sum())
    n = len(splits.test)
    print(f"{arch}: test acc onnx {correct_onnx / n:.4f} torch {correct_torch / n:.4f} "
          f"over {n} windows; max |logit diff| {max_diff:.2e}")
    x1 = splits.test.x(np.arange(1))
    med, p99 = _latency_ms(lambda: sess.run(["logits"], {"accel_window": x1}))
    print(f"{arch}.onnx batch-1 latency: median {med:.3f} ms, p99 {p99:.3f} ms (1 thread)")
    if "logit_lstm" in manifest["models"]:
        step = _session(out / manifest["models"]["logit_lstm"]["file"])
        shape = manifest["models"]["logit_lstm"]["state_shape"]
        h = np.zeros(shape, np.float32)
        c = np.zeros(shape, np.float32)
        device = samples(ws.device_stride_s, splits.rate_hz)
        correct = total = 0
        for rec in splits.test.recordings:
            h[:] = 0.0
            c[:] = 0.0
            ends = np.arange(splits.window - 1, len(rec), device)
            windows = np.stack([rec.accel_m_s2[e - splits.window + 1:e + 1] for e in ends])
            logits = sess.run(["logits"], {"accel_window": windows})[0][:, 0]
            held = np.full(len(rec), -1)
            for k, e in enumerate(ends):
                out_l, h, c = step.run(None, {"logits_in": logits[k:k + 1], "h_in": h, "c_in": c})
                held[e:e + device] = int(out_l.argmax())
            sel = held >= 0
            correct += int((held[sel] == rec.motion[sel]).sum())
            total += int(sel.sum())
        print(f"pluto (onnx TCN + onnx LogitLSTM step, 10 Hz, held): "
              f"test acc {correct / total:.4f}")
        med, p99 = _latency_ms(lambda: step.run(None, {"logits_in": logits[:1], "h_in": h,
                                                        "c_in": c}))
        print(f"logit_lstm_step.onnx latency: median {med:.3f} ms, p99 {p99:.3f} ms (1 thread)")


if __name__ == "__main__":
    main()
