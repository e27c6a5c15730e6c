"""The training-run folder: checkpoints, ``config.json``, metrics, and loading them back.

A run folder (written atomically by :func:`pluto.export.train.train`) holds::

    config.json     everything needed to reproduce the run and rebuild its models
    metrics.csv     one row per epoch and stage (stage, epoch, losses, accuracies, lr, s)
    metrics.json    the same rows plus the final figures (test accuracy, …)
    <stage>.pt      a ``state_dict`` per stage: ``tcn.pt``/``cnn.pt``/``lstm.pt``,
                    and ``logit_lstm.pt`` for Pluto's stage 2

``config.json`` ``"stages"`` maps a stage name to ``{"arch", "settings",
"checkpoint", "sha256", "parameters"}``; ``"windows"`` holds the window
settings (seconds) with the sample counts derived from ``"rate_hz"``.
Checkpoints are read with ``torch.load(weights_only=True)``; a missing,
truncated or mismatching file raises :class:`ModelArtifactError`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import platform
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pluto.recordings.atomic import write_bytes
from pluto.runtime.errors import ModelArtifactError

if TYPE_CHECKING:  # torch is the 'train' extra: imported inside the functions that need it
    from torch import nn

RUN_FORMAT = "pluto-run/1"
CONFIG = "config.json"
METRICS_CSV = "metrics.csv"
METRICS_JSON = "metrics.json"
METRIC_FIELDS = ("stage", "epoch", "train_loss", "train_accuracy", "val_loss", "val_accuracy",
                 "lr", "seconds")


def versions() -> dict[str, str]:
    """Versions of everything that shapes a run's numbers."""
    import pluto

    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "numpy": np.__version__, "pluto": getattr(pluto, "__version__", "unknown")}
    for name in ("torch", "onnx", "onnxruntime"):
        try:
            out[name] = __import__(name).__version__
        except ImportError:
            pass
    return out


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_checkpoint(path: Path, model: nn.Module) -> str:
    """Write ``model.state_dict()`` to ``path``; returns its SHA-256."""
    import torch

    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    write_bytes(path, buf.getvalue())
    return hashlib.sha256(buf.getvalue()).hexdigest()


def write_json(path: Path, data: Any) -> None:
    write_bytes(path, (json.dumps(data, indent=2, sort_keys=False) + "\n").encode())


def write_metrics(folder: Path, rows: list[dict[str, Any]], final: dict[str, Any]) -> None:
    """``metrics.csv`` (per-epoch rows) and ``metrics.json`` (rows + final figures)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_bytes(folder / METRICS_CSV, buf.getvalue().encode())
    write_json(folder / METRICS_JSON, {"epochs": rows, "final": final})


def load_config(run_dir: Path) -> dict[str, Any]:
    """``run_dir/config.json``; :class:`ModelArtifactError` if missing, corrupt or foreign."""
    path = Path(run_dir) / CONFIG
    if not path.is_file():
        raise ModelArtifactError(f"{path}: missing; expected a run folder from `pluto train`")
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelArtifactError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(config, dict) or config.get("format") != RUN_FORMAT:
        found = config.get("format") if isinstance(config, dict) else type(config).__name__
        raise ModelArtifactError(f"{path}: format {found!r}; expected {RUN_FORMAT!r}")
    if not isinstance(config.get("stages"), dict) or not config["stages"]:
        raise ModelArtifactError(f"{path}: no 'stages'; expected at least one trained model")
    windows = config.get("windows")
    if not isinstance(windows, dict):
        raise ModelArtifactError(f"{path}: no 'windows'; expected the window settings "
                                 "`pluto train` records (window_samples, rate_hz, ...)")
    for key, kind in (("window_samples", int), ("rate_hz", float), ("device_stride_s", float)):
        value = windows.get(key)
        if isinstance(value, bool) or not isinstance(value, kind | int) or not value > 0:
            raise ModelArtifactError(f"{path}: windows.{key}={value!r}; expected a positive "
                                     f"{kind.__name__}")
    return config


def load_stage(run_dir: Path, stage: str, config: dict[str, Any] | None = None) -> nn.Module:
    """Rebuild stage ``stage`` of a run and load its weights (eval mode).

    Raises :class:`ModelArtifactError` if the stage, its checkpoint or its
    settings are missing, corrupt, or do not match each other.
    """
    import torch

    from pluto.export import models

    run_dir = Path(run_dir)
    config = load_config(run_dir) if config is None else config
    entry = config["stages"].get(stage)
    if entry is None:
        raise ModelArtifactError(
            f"{run_dir / CONFIG}: no stage {stage!r}; expected one of {sorted(config['stages'])}")
    fields = ("arch", "settings", "checkpoint", "sha256")
    if not isinstance(entry, dict) or not all(k in entry for k in fields):
        raise ModelArtifactError(f"{run_dir / CONFIG}: stage {stage!r} is not an object with "
                                 f"{', '.join(fields)}; expected a run folder from `pluto train`")
    if not isinstance(entry["checkpoint"], str) or Path(entry["checkpoint"]).name != \
            entry["checkpoint"]:
        raise ModelArtifactError(f"{run_dir / CONFIG}: stage {stage!r} checkpoint "
                                 f"{entry['checkpoint']!r}; expected a file name in the run folder")
    path = run_dir / entry["checkpoint"]
    if not path.is_file():
        raise ModelArtifactError(f"{path}: checkpoint missing")
    if not isinstance(entry["sha256"], str) or len(entry["sha256"]) != 64:
        raise ModelArtifactError(f"{run_dir / CONFIG}: stage {stage!r} sha256 "
                                 f"{entry['sha256']!r}; expected the 64-hex-digit SHA-256 of "
                                 f"{entry['checkpoint']} (an unverified checkpoint is not loaded)")
    if sha256(path) != entry["sha256"]:
        raise ModelArtifactError(f"{path}: SHA-256 differs from config.json; file changed")
    try:
        settings = models.settings_from_dict(entry["arch"], entry["settings"])
        model = models.build_from_settings(settings, config["windows"]["window_samples"])
    except Exception as exc:
        raise ModelArtifactError(f"{run_dir / CONFIG}: stage {stage!r} settings: {exc}") from None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ModelArtifactError(f"{path}: not a readable torch checkpoint ({first})") from None
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = str(exc).splitlines()[0]
        raise ModelArtifactError(f"{path}: weights do not fit the {entry['arch']} settings "
                                 f"in config.json ({first})") from None
    return model.eval()
