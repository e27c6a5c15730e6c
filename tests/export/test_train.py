"""Training end to end on a tiny synthetic set: artefacts, reproducibility, clear errors."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import pytest
import torch

from pluto.export import runs
from pluto.export.train import TrainSettings, train
from pluto.export.windows import WindowSettings
from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings
from pluto.runtime.errors import ConfigError, ModelArtifactError, PlutoError, RecordingFormatError

TINY_TCN = {"channels": 8}
FAST = TrainSettings(epochs=2, lstm_epochs=3, batch_size=128)
# fewer windows than the defaults (0.01 s strides) keep each run to a few seconds
SPARSE = WindowSettings(stride_s=0.02, eval_stride_s=0.05)


@pytest.fixture(scope="module")
def tcn_run(small_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "tcn"
    train("tcn", small_set, out, settings=FAST, windows=SPARSE, model_overrides=TINY_TCN,
          progress=False)
    return out


def test_tcn_run_writes_metrics_checkpoint_and_config(tcn_run: Path, small_set: Path) -> None:
    assert sorted(p.name for p in tcn_run.iterdir()) == [
        "config.json", "metrics.csv", "metrics.json", "tcn.pt"]
    config = runs.load_config(tcn_run)
    assert config["model"] == "tcn" and config["seed"] == 0
    assert config["data_root"] == str(small_set.resolve())
    assert config["windows"]["window_samples"] == 100 and config["windows"]["rate_hz"] == 500.0
    assert config["windows"]["window_s"] == 0.2
    assert config["stages"]["tcn"]["settings"]["channels"] == 8
    assert config["train"]["epochs"] == 2 and "torch" in config["versions"]
    rows = list(csv.DictReader((tcn_run / "metrics.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2"] and rows[0]["stage"] == "tcn"
    final = json.loads((tcn_run / "metrics.json").read_text())["final"]
    assert 0.0 <= final["tcn_test_accuracy"] <= 1.0
    model = runs.load_stage(tcn_run, "tcn")
    assert model(torch.zeros(2, 100, 3)).shape == (2, 1, 2)


def test_same_seed_gives_identical_weights(small_set: Path, tmp_path: Path,
                                           tcn_run: Path) -> None:
    again = tmp_path / "again"
    train("tcn", small_set, again, settings=FAST, windows=SPARSE, model_overrides=TINY_TCN,
          progress=False)
    a, b = runs.load_stage(tcn_run, "tcn"), runs.load_stage(again, "tcn")
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    other = tmp_path / "other"
    train("tcn", small_set, other, settings=FAST, seed=1, windows=SPARSE,
          model_overrides=TINY_TCN, progress=False)
    c = runs.load_stage(other, "tcn")
    assert not torch.equal(a.state_dict()["head.weight"], c.state_dict()["head.weight"])


def test_pluto_reuses_a_tcn_run(small_set: Path, tmp_path: Path, tcn_run: Path) -> None:
    result = train("pluto", small_set, tmp_path / "pluto", settings=FAST, tcn_run=tcn_run,
                   windows=SPARSE, progress=False)
    assert set(result.config["stages"]) == {"tcn", "logit_lstm"}
    assert result.config["stages"]["tcn"]["reused_from"] == str(tcn_run)
    assert 0.0 <= result.final["pluto_10hz_held_test_accuracy"] <= 1.0
    assert 0.0 <= result.final["tcn_10hz_held_test_accuracy"] <= 1.0
    epochs = json.loads((tmp_path / "pluto" / "metrics.json").read_text())["epochs"]
    stages = [r["stage"] for r in epochs]
    assert stages == ["logit_lstm"] * len(stages) and stages
    old = runs.load_stage(tcn_run, "tcn").state_dict()
    new = runs.load_stage(tmp_path / "pluto", "tcn").state_dict()
    assert all(torch.equal(old[k], new[k]) for k in old)


@pytest.mark.parametrize("name", ["cnn", "lstm"])
def test_baselines_train(small_set: Path, tmp_path: Path, name: str) -> None:
    small = {"cnn": {"channels": (8, 8)}, "lstm": {"hidden": 8, "num_layers": 1}}[name]
    result = train(name, small_set, tmp_path / name, epochs=1, windows=SPARSE,
                   model_overrides=small, progress=False)
    assert (tmp_path / name / f"{name}.pt").is_file()
    assert result.config["summary"][name]["epochs_run"] == 1


def test_subject_split_and_time_budget(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "three", SynthSettings(subjects=3, minutes=0.5),
                         progress=False)
    ticks = itertools.count()
    result = train("tcn", root, tmp_path / "run", settings=FAST, max_minutes=1.0,
                   windows=WindowSettings(val_split="subject"), model_overrides=TINY_TCN,
                   progress=False, clock=lambda: 20.0 * next(ticks))  # 20 s per call
    summary = result.config["summary"]["tcn"]
    assert summary["stopped_by"] == "time_budget" and summary["epochs_run"] == 1
    assert result.config["windows"]["val_subjects"] == ["subject_02"]


def test_bad_inputs_raise_clear_errors(small_set: Path, tmp_path: Path, tcn_run: Path) -> None:
    with pytest.raises(ConfigError, match="expected one of"):
        train("transformer", small_set, tmp_path / "x", progress=False)
    with pytest.raises(RecordingFormatError, match="no such data folder"):
        train("tcn", tmp_path / "missing", tmp_path / "x", progress=False)
    with pytest.raises(PlutoError, match="not empty"):
        train("tcn", small_set, tcn_run, settings=FAST, progress=False)
    with pytest.raises(ConfigError, match="epochs"):
        TrainSettings(epochs=0)
    assert not (tmp_path / "x").exists()


def test_corrupt_or_missing_artefacts_raise_model_artifact_error(tcn_run: Path,
                                                                 tmp_path: Path) -> None:
    with pytest.raises(ModelArtifactError, match=r"config\.json: missing"):
        runs.load_config(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in tcn_run.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "tcn.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelArtifactError, match="SHA-256"):
        runs.load_stage(bad, "tcn")
    config = json.loads((bad / "config.json").read_text())
    config["stages"]["tcn"]["sha256"] = ""
    (bad / "config.json").write_text(json.dumps(config))
    with pytest.raises(ModelArtifactError, match="not a readable torch checkpoint"):
        runs.load_stage(bad, "tcn")
    (bad / "tcn.pt").write_bytes((tcn_run / "tcn.pt").read_bytes())
    config["stages"]["tcn"]["settings"]["channels"] = 16
    (bad / "config.json").write_text(json.dumps(config))
    with pytest.raises(ModelArtifactError, match="do not fit"):
        runs.load_stage(bad, "tcn")
    (bad / "config.json").write_text("{")
    with pytest.raises(ModelArtifactError, match="not valid JSON"):
        runs.load_config(bad)
    with pytest.raises(ModelArtifactError, match="no stage"):
        runs.load_stage(tcn_run, "logit_lstm")
