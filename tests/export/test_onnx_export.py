"""ONNX fp32 export: names and shapes, clean graphs, onnxruntime parity with torch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from pluto.export import onnx_export, runs
from pluto.export.train import TrainSettings, train
from pluto.export.windows import WindowSettings
from pluto.runtime.errors import ModelArtifactError

FAST = TrainSettings(epochs=1, lstm_epochs=2, batch_size=128)
SPARSE = WindowSettings(stride_s=0.02, eval_stride_s=0.05)
SMALL = {"cnn": {"channels": (8, 8)}, "lstm": {"hidden": 8, "num_layers": 1}}


@pytest.fixture(scope="module")
def pluto_run(small_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("onnx") / "pluto"
    train("pluto", small_set, out, settings=FAST, windows=SPARSE,
          model_overrides={"channels": 8}, progress=False)
    return out


@pytest.fixture(scope="module")
def exported(pluto_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("onnx") / "fp32"
    onnx_export.export_fp32(pluto_run, out)
    return out


def test_manifest_records_parity_within_tolerance(exported: Path) -> None:
    manifest = json.loads((exported / onnx_export.MANIFEST).read_text())
    assert set(manifest["models"]) == {"tcn", "logit_lstm"}
    for record in manifest["models"].values():
        assert record["max_abs_diff"] <= 1e-4 and record["opset"] >= 13
        assert record["sha256"] == runs.sha256(exported / record["file"])


def test_tcn_graph_is_plain_conv_add_relu_with_dynamic_batch(exported: Path,
                                                             pluto_run: Path) -> None:
    model = onnx.load(exported / "tcn.onnx")
    ops = {n.op_type for n in model.graph.node}
    assert "Conv" in ops and not ops & {"Pad", "Slice", "Shape", "LSTM"}
    for node in model.graph.node:
        if node.op_type == "Conv":
            pads = next(a.ints for a in node.attribute if a.name == "pads")
            assert pads[1] == 0  # causal: zero padding on the left only
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["pluto.window_samples"] == "100" and meta["pluto.classes"] == "stillness,motion"
    sess = ort.InferenceSession(str(exported / "tcn.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["accel_window"]
    assert [o.name for o in sess.get_outputs()] == ["logits"]
    x = np.random.default_rng(5).standard_normal((3, 100, 3)).astype(np.float32)
    got = sess.run(["logits"], {"accel_window": x})[0]
    with torch.no_grad():
        ref = runs.load_stage(pluto_run, "tcn")(torch.from_numpy(x)).numpy()
    assert got.shape == (3, 1, 2) and np.abs(got - ref).max() <= 1e-4


def test_logit_lstm_one_step_onnx_equals_torch_over_a_sequence(exported: Path,
                                                               pluto_run: Path) -> None:
    lstm = runs.load_stage(pluto_run, "logit_lstm")
    sess = ort.InferenceSession(str(exported / "logit_lstm_step.onnx"),
                                providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["logits_in", "h_in", "c_in"]
    assert [o.name for o in sess.get_outputs()] == ["logits_out", "h_out", "c_out"]
    ops = {n.op_type for n in onnx.load(exported / "logit_lstm_step.onnx").graph.node}
    assert "LSTM" not in ops and "MatMul" in ops
    seq = (np.random.default_rng(7).standard_normal((40, 2)) * 4).astype(np.float32)
    shape = (lstm.settings.num_layers, 1, lstm.settings.hidden)
    h, c = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    outs = []
    for t in range(len(seq)):
        out, h, c = sess.run(None, {"logits_in": seq[t:t + 1], "h_in": h, "c_in": c})
        assert out.shape == (1, 2) and h.shape == shape
        outs.append(out[0])
    with torch.no_grad():
        ref, (h_ref, _) = lstm(torch.from_numpy(seq)[None])
    assert np.abs(np.array(outs) - ref[0].numpy()).max() <= 1e-4
    assert np.abs(h - h_ref.numpy()).max() <= 1e-4


@pytest.mark.parametrize("name", ["cnn", "lstm"])
def test_baselines_export(small_set: Path, tmp_path: Path, name: str) -> None:
    run = tmp_path / name
    train(name, small_set, run, settings=FAST, windows=SPARSE, model_overrides=SMALL[name],
          progress=False)
    manifest = onnx_export.export_fp32(run)
    assert manifest["models"][name]["max_abs_diff"] <= 1e-4
    assert (run / f"{name}.onnx").is_file()


@pytest.mark.parametrize("name", ["cnn", "lstm"])
def test_baselines_get_an_int8_model_with_parity(small_set: Path, tmp_path: Path,
                                                 name: str) -> None:
    from pluto.export.pipeline import export_run

    run = tmp_path / name
    train(name, small_set, run, settings=FAST, windows=SPARSE, model_overrides=SMALL[name],
          progress=False)
    s = export_run(run, tmp_path / "art", calibration_windows=256, progress=False)
    int8 = s.out_dir / f"{name}_int8.onnx"
    ops = {n.op_type for n in onnx.load(str(int8)).graph.node}
    expected = "QuantizeLinear" if name == "cnn" else "DynamicQuantizeLSTM"
    assert expected in ops, ops
    parity = json.loads((s.out_dir / "int8_parity.json").read_text())[name]
    assert parity["windows"] > 100 and parity["label_agreement"] >= 0.9
    assert 0.0 < parity["max_abs_logit_error"] < 1.0  # quantised, and close
    x = np.zeros((3, 100, 3), np.float32)
    sess = ort.InferenceSession(str(int8), providers=["CPUExecutionProvider"])
    assert sess.run(None, {sess.get_inputs()[0].name: x})[0].shape[0] == 3


def test_parity_failure_and_bad_run_raise(pluto_run: Path, tmp_path: Path) -> None:
    with pytest.raises(ModelArtifactError, match="differs from torch"):
        onnx_export.export_fp32(pluto_run, tmp_path / "strict", tolerance=-1.0)
    assert not (tmp_path / "strict" / onnx_export.MANIFEST).exists()
    with pytest.raises(ModelArtifactError, match="missing"):
        onnx_export.export_fp32(tmp_path / "nothing", tmp_path / "out")


def test_cli_export_of_a_pluto_run_prints_its_int8_summary(
        pluto_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pluto.cli import main

    out = tmp_path / "art"
    assert main(["export", str(pluto_run), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "int8 TCN: test accuracy fp32" in text and "outputs differ" in text
    for name in ("tcn.onnx", "tcn_int8.onnx", "logit_lstm_step.onnx", "detector_int8.bin",
                 "detector_int8.h", "manifest.json", "model_report.md"):
        assert (out / name).is_file() and f"{out / name}" in text
    report = json.loads((out / "model_report.json").read_text())
    assert 0.0 <= report["accuracy"]["max_weight_scale_increase"] <= 0.25 + 1e-6
    acc = report["accuracy"]  # int8 saturation on the test windows (issue 9 §5)
    assert isinstance(acc["int8_input_clipped_fraction"], float)
    assert isinstance(acc["int8_max_layer_clipped_fraction"], float)
    lo, hi = acc["int8_input_range"]
    assert lo < 0.0 < hi
    assert acc["int8_max_layer_clipped"] in {la["name"] for la in report["layers"]}
    assert not (out / "int8_parity.json").exists()  # no CNN/LSTM in a pluto run


def test_eval_refuses_changed_or_unlisted_onnx_files(pluto_run: Path, tmp_path: Path) -> None:
    from pluto.evaluation.artifacts import find_artifacts

    out = tmp_path / "art"
    onnx_export.export_fp32(pluto_run, out)
    assert find_artifacts(out).onnx["TCN"] == out / "tcn.onnx"  # listed in onnx_fp32.json
    step = out / "logit_lstm_step.onnx"
    step.write_bytes(step.read_bytes() + b"\0")  # still loads; but it is not what was exported
    changed = r"logit_lstm_step\.onnx: SHA-256 .*\(file changed\)"
    with pytest.raises(ModelArtifactError, match=changed):
        find_artifacts(out)
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "cnn.onnx").write_bytes((out / "tcn.onnx").read_bytes())
    with pytest.raises(ModelArtifactError, match=r"cnn\.onnx: no SHA-256 for it"):
        find_artifacts(stray)
