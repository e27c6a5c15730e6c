"""The model files ``pluto eval`` scores, found under an artifacts folder and verified.

Searched recursively for ``cnn.onnx``, ``lstm.onnx``, ``tcn.onnx``, their
``*_int8.onnx``, ``logit_lstm_step.onnx`` and payload ``manifest.json``
bundles; every file found is checked against the SHA-256 its export listing
(:data:`LISTINGS`) gives, and a changed or unlisted one is refused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pluto.runtime.errors import ModelArtifactError, PlutoError


@dataclass(frozen=True)
class Artifacts:
    """Model files found under an artifacts folder (``None``: not there)."""

    onnx: dict[str, Path]  # "CNN", "LSTM", "TCN" (+ " int8")
    logit_lstm_step: Path | None
    payload: Path | None


LISTINGS = ("manifest.json", "onnx_fp32.json", "int8_parity.json")


def _listed_digests(folder: Path) -> dict[str, tuple[str, Path]]:
    """``file name -> (sha256, listing)`` of every ``{"file", "sha256"}`` entry in the
    JSON listings ``pluto export`` writes into ``folder``."""
    found: dict[str, tuple[str, Path]] = {}

    def walk(node: Any, src: Path) -> None:
        if isinstance(node, dict):
            f, h = node.get("file"), node.get("sha256")
            if isinstance(f, str) and isinstance(h, str):
                found.setdefault(f, (h, src))
            for v in node.values():
                walk(v, src)
        elif isinstance(node, list):
            for v in node:
                walk(v, src)

    for name in LISTINGS:
        src = folder / name
        if src.is_file():
            try:
                walk(json.loads(src.read_text(encoding="utf-8")), src)
            except ValueError as exc:
                raise ModelArtifactError(f"{src}: not readable JSON ({exc})") from None
    return found


def verify_listed(path: Path) -> Path:
    """``path`` if a listing beside it (:data:`LISTINGS`) gives its SHA-256 and it matches.

    Raises :class:`ModelArtifactError` when no listing names the file or the
    file differs from it: nothing is loaded unverified.
    """
    path = Path(path)
    entry = _listed_digests(path.parent).get(path.name)
    if entry is None:
        raise ModelArtifactError(
            f"{path}: no SHA-256 for it in {', '.join(LISTINGS)} beside it; expected a "
            "folder written by `pluto export`")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != entry[0]:
        raise ModelArtifactError(f"{path}: SHA-256 {digest[:16]}…; {entry[1]} says "
                                 f"{entry[0][:16]}… (file changed)")
    return path


def find_artifacts(root: Path | None) -> Artifacts:
    """Look for the files ``pluto export`` writes (first match wins, sorted paths), each
    verified against its export listing (:func:`verify_listed`)."""
    if root is None:
        return Artifacts({}, None, None)
    root = Path(root)
    if not root.is_dir():
        raise PlutoError(f"{root}: artifacts folder not found; run `pluto export` first")
    found: dict[str, Path] = {}
    for name in ("cnn", "lstm", "tcn"):
        for suffix, label in (("", ""), ("_int8", " int8")):
            hits = sorted(root.rglob(f"{name}{suffix}.onnx"))
            if hits:
                found[name.upper() + label] = verify_listed(hits[0])
    steps = [verify_listed(p) for p in sorted(root.rglob("logit_lstm_step.onnx"))[:1]]
    manifests = [
        m
        for m in sorted(root.rglob("manifest.json"))
        if "payload" in json.loads(m.read_text()).get("artifacts", {})
    ]
    return Artifacts(found, steps[0] if steps else None, manifests[0].parent if manifests else None)
