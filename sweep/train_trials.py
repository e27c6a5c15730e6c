"""``train`` trials: train → export → eval one window model, with the library functions.

Settings: ``train.<field>`` (:class:`~pluto.export.train.TrainSettings`;
``train.seed`` is the trial's seed), ``windows.<field>``
(:class:`~pluto.export.windows.WindowSettings`), ``<model>.<field>`` for the
spec's ``model`` (``tcn``, ``cnn`` or ``lstm``; the ``default`` preset fills
the rest) and ``stf.<field>`` (:class:`~pluto.evaluation.navigation.StfSettings`,
``stf.seed`` is the trial's seed). Each trial runs
:func:`pluto.export.train.train`, :func:`pluto.export.pipeline.export_run` and
:func:`pluto.evaluation.run.evaluate` into its artefacts folder (``run/``,
``artifacts/``, ``report/``) and reports the trained model's test-subject
scores from the report: fp32 (onnxruntime) accuracy and F1, int8 accuracy (the
integer kernels for the TCN, onnxruntime's int8 model for the baselines), mean
start/stop detection delays. A ``train.max_minutes`` budget that binds makes a
trial depend on the machine's speed; keep it above what ``train.epochs`` needs
when the results must be reproducible.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

from pluto.runtime.errors import ConfigError, RecordingFormatError
from pluto.sweep.kinds import Metrics, Option, TrialKind, Value, split_values

MODELS = ("tcn", "cnn", "lstm")


class TrainKind(TrialKind):
    """Training hyperparameters × model sizes, scored on the held-out subject."""

    name: ClassVar[str] = "train"
    flavour: ClassVar[str | None] = None  # eval reads raw/ and md/
    reserved: ClassVar[frozenset[str]] = frozenset({"train.seed", "stf.seed"})
    metrics: ClassVar[dict[str, str]] = {"accuracy": "max", "f1": "max", "int8_accuracy": "max",
                                         "start_delay_s": "min", "stop_delay_s": "min"}
    options: ClassVar[dict[str, Option]] = {"model": Option(str, "tcn", MODELS)}

    def namespaces(self) -> dict[str, tuple[type, Any]]:
        from pluto.evaluation.navigation import DEFAULT_STF_SETTINGS, StfSettings
        from pluto.export.model_settings import PRESETS
        from pluto.export.train import DEFAULT_TRAIN, TrainSettings
        from pluto.export.windows import DEFAULT_WINDOWS, WindowSettings

        out: dict[str, tuple[type, Any]] = {
            "train": (TrainSettings, DEFAULT_TRAIN), "windows": (WindowSettings, DEFAULT_WINDOWS),
            "stf": (StfSettings, DEFAULT_STF_SETTINGS)}
        for m in MODELS:
            out[m] = (type(PRESETS[m]["default"]), PRESETS[m]["default"])
        return out

    def build(self, values: dict[str, Value], seed: int,
              options: dict[str, Any]) -> dict[str, Any]:
        ns = self.namespaces()
        other = sorted(n for n in values if n.split(".", 1)[0] in MODELS
                       and n.split(".", 1)[0] != options["model"])
        if other:
            raise ConfigError(f"{other[0]}: a setting of another model; the spec's model is "
                              f"{options['model']!r} (expected {options['model']}.<field>)")
        out = {p: dataclasses.replace(ns[p][1], **split_values(values, p))
               for p in ("train", "windows", "stf", options["model"])}
        out["train"] = dataclasses.replace(out["train"], seed=seed)
        out["stf"] = dataclasses.replace(out["stf"], seed=seed)
        return out

    def check_data(self, data_root: Path, options: dict[str, Any]) -> None:
        from pluto.recordings import dataset

        for flavour in ("md", "raw"):
            if not any(r.split == "test" for r in dataset.discover(data_root, flavour)):
                raise RecordingFormatError(f"{data_root}: no {flavour}/test/<subject>/; expected "
                                           "a dataset root with raw/ and md/ train and test "
                                           "splits (pluto data synth)")

    def run(self, data_root: Path, data_id: str, options: dict[str, Any],
            values: dict[str, Value], seed: int, artefacts: Path) -> Metrics:
        from pluto.evaluation.run import evaluate
        from pluto.export.pipeline import export_run
        from pluto.export.train import train

        model = options["model"]
        s = self.build(values, seed, options)
        train(model, data_root, artefacts / "run", settings=s["train"], windows=s["windows"],
              model_overrides=split_values(values, model), progress=False)
        export_run(artefacts / "run", artefacts / "artifacts", data_root=data_root,
                   progress=False)
        results = evaluate(data_root, artefacts / "artifacts", artefacts / "report", s["stf"])
        by_name = {d.name: d for d in results.detectors}
        fp32 = by_name.get(f"{model.upper()} (ORT)")
        int8_name = "TCN int8 (kernels)" if model == "tcn" else f"{model.upper()} int8 (ORT)"
        int8 = by_name.get(int8_name)
        if fp32 is None:
            raise RecordingFormatError(f"{artefacts}/report: no {model.upper()} row; expected "
                                       "the exported model in the evaluation")
        return {
            "accuracy": fp32.classification.accuracy,
            "f1": fp32.classification.f1,
            "int8_accuracy": None if int8 is None else int8.classification.accuracy,
            "start_delay_s": fp32.temporal.starts.delay_mean_s,
            "stop_delay_s": fp32.temporal.stops.delay_mean_s,
        }
