"""``pluto eval``: every detector on the test subject, the navigation experiment, the report.

Inputs: any Pluto-format dataset root (synthetic or a user's own, with raw
and md flavours and a ``test`` split) and an artifacts folder written by
``pluto export`` (searched recursively for ``cnn.onnx``, ``lstm.onnx``,
``tcn.onnx``, their ``*_int8.onnx``, ``logit_lstm_step.onnx`` and payload
``manifest.json`` bundles; whatever is missing is skipped and said so; every
file found is checked against the SHA-256 its export listing gives, and a
changed or unlisted one is refused). Outputs ``report.md``, ``report.json``
and PNG figures in ``out``, built in a temporary folder and renamed into
place.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pluto.evaluation import detectors, figures, metrics, navigation
from pluto.evaluation.report import Check, DetectorResult, Results, write
from pluto.recordings import atomic, dataset
from pluto.runtime.errors import ModelArtifactError, PlutoError, RecordingFormatError

DEVICE_HZ = 10.0
EVAL_STRIDE_S = 0.01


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
        if isinstance(a := _json_object(m, ModelArtifactError).get("artifacts"), dict)
        and "payload" in a
    ]
    return Artifacts(found, steps[0] if steps else None, manifests[0].parent if manifests else None)


def _json_object(path: Path, error: type[PlutoError]) -> dict[str, Any]:
    """``path`` read as a JSON object; ``error`` (one line naming the file) if it is not one."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{path}: not readable JSON ({exc}); expected the file as "
                    "pluto wrote it") from None
    if not isinstance(data, dict):
        raise error(f"{path}: JSON {type(data).__name__}; expected an object")
    return data


def data_source(root: Path) -> str:
    """A line saying which data this is (synthetic sets carry ``synth.json``)."""
    meta = Path(root) / "synth.json"
    if meta.is_file():
        m = _json_object(meta, RecordingFormatError)
        s = m["settings"] if isinstance(m.get("settings"), dict) else {}
        return (
            f"synthetic (pluto data synth: generator v{m.get('generator_version')}, "
            f"{s.get('subjects')} subjects, {s.get('minutes')} min, seed {s.get('seed')})"
        )
    return f"real or user-supplied recordings from {root} (no synth.json)"


def _test_subject(root: Path) -> tuple[dataset.RawSubject, dataset.MdSubject, str]:
    md_refs = [r for r in dataset.discover(root, "md") if r.split == "test"]
    raw_refs = [r for r in dataset.discover(root, "raw") if r.split == "test"]
    if not md_refs or not raw_refs:
        raise PlutoError(
            f"{root}: expected raw/test/<subject>/ and md/test/<subject>/ "
            "(run `pluto data md` to make the md flavour)"
        )
    md = dataset.read_md_subject(md_refs[0].path)
    same = [r for r in raw_refs if r.name == md_refs[0].name]
    if not same:
        raise PlutoError(
            f"{root}: md/test/{md_refs[0].name}/ has no raw/test/{md_refs[0].name}/ (raw test "
            f"subjects: {', '.join(r.name for r in raw_refs)}); expected the same subject names "
            "in both flavours")
    raw = dataset.read_raw_subject(same[0].path)
    return raw, md, f"test/{md.name}"


def run_detectors(md: dataset.MdSubject, art: Artifacts) -> dict[str, tuple[NDArray[np.int8], str]]:
    """Per-sample labels of every available detector, with how each was run."""
    t = md.inertial.t_s
    accel = md.inertial.values[:, :3].astype(np.float32)
    rate = 1.0 / float(np.median(np.diff(t)))
    stride = max(1, round(EVAL_STRIDE_S * rate))
    dev = max(1, round(rate / DEVICE_HZ))
    out: dict[str, tuple[NDArray[np.int8], str]] = {
        "Otsu": (detectors.run_otsu(t, md.inertial.values[:, :3]), "every sample")
    }
    every = f"every {stride} samples ({EVAL_STRIDE_S * 1e3:g} ms), held"
    for name, path in art.onnx.items():
        fn, window = detectors.onnx_window_fn(path)
        out[f"{name} (ORT)"] = (detectors.run_window_model(fn, window, accel, stride), every)
    if art.payload is not None:
        fn, window = detectors.int8_kernel_fn(art.payload)
        out["TCN int8 (kernels)"] = (detectors.run_window_model(fn, window, accel, stride), every)
    if art.logit_lstm_step is not None:
        tick = f"{DEVICE_HZ:g} Hz (every {dev} samples), held"
        if "TCN" in art.onnx:
            fn, window = detectors.onnx_window_fn(art.onnx["TCN"])
            out["Pluto fp32 (ORT)"] = (
                detectors.run_pluto(fn, window, art.logit_lstm_step, accel, dev),
                tick,
            )
        if art.payload is not None:
            fn, window = detectors.int8_kernel_fn(art.payload)
            out["Pluto int8 (kernels)"] = (
                detectors.run_pluto(fn, window, art.logit_lstm_step, accel, dev),
                tick,
            )
    return out


def _checks(res: list[DetectorResult], drift: list[navigation.DriftRow]) -> list[Check]:
    """The issue's acceptance comparisons, measured."""
    by = {d.name: d for d in res}
    rows = {r.condition: r for r in drift}
    checks: list[Check] = []
    otsu = by["Otsu"].classification.accuracy
    checks.append(Check("Otsu accuracy within 0.65–0.85", f"{otsu:.3f}", 0.65 <= otsu <= 0.85))
    pluto = next((by[k] for k in ("Pluto int8 (kernels)", "Pluto fp32 (ORT)") if k in by), None)
    if pluto is not None:
        c = pluto.classification
        checks.append(
            Check(f"{pluto.name}: accuracy ≥ 0.874", f"{c.accuracy:.3f}", c.accuracy >= 0.874)
        )
        checks.append(Check(f"{pluto.name}: F1 ≥ 0.887", f"{c.f1:.3f}", c.f1 >= 0.887))
        tcn = by.get("TCN (ORT)")
        for kind in ("starts", "stops"):
            p = getattr(pluto.temporal, kind)
            o = getattr(by["Otsu"].temporal, kind)
            pv = p.fp_interval_mean_s or p.fp_interval_lower_bound_s
            ov = o.fp_interval_mean_s or o.fp_interval_lower_bound_s
            checks.append(
                Check(
                    f"{kind}: Pluto FP interval ≥ 3 × Otsu's",
                    f"{pv:.2f} vs {ov:.2f} s",
                    pv >= 3 * ov,
                )
            )
            if tcn is not None:
                q = getattr(tcn.temporal, kind)
                tv = q.fp_interval_mean_s or q.fp_interval_lower_bound_s
                checks.append(
                    Check(
                        f"{kind}: Pluto FP interval ≥ 2 × TCN's",
                        f"{pv:.2f} vs {tv:.2f} s",
                        pv >= 2 * tv,
                    )
                )
    if "Pluto, STF" in rows and "KF, STF" in rows:
        a, b = rows["Pluto, STF"].mean_pct, rows["KF, STF"].mean_pct
        checks.append(
            Check(
                "drift: Pluto with STF ≤ 0.6 × KF with STF",
                f"{a:.2f} % vs {b:.2f} % (ratio {a / b:.2f})",
                a <= 0.6 * b,
            )
        )
    return checks


def evaluate(
    data_root: Path,
    artifacts: Path | None,
    out: Path,
    stf: navigation.StfSettings = navigation.DEFAULT_STF_SETTINGS,
    real_data: Path | None = None,
) -> Results:
    """Run everything and write the report into ``out``; returns the results.

    ``real_data``: a ClassyGlass folder for the real-data sanity section
    (:mod:`pluto.evaluation.realdata`); skipped when ``None``, an error
    (:class:`PlutoError`) when given but missing. The report is built in a
    temporary sibling folder and renamed to ``out`` when complete; an ``out``
    holding an earlier report is replaced, any other non-empty ``out`` is
    refused.
    """
    if real_data is not None and not Path(real_data).is_dir():
        raise PlutoError(f"{real_data}: real-data folder not found; expected the "
                         "ClassyGlass recordings (classyglass_exp*_*.csv)")
    out = Path(out)
    if out.is_dir() and any(out.iterdir()) and not (out / "report.json").is_file():
        raise PlutoError(f"{out}: folder exists, is not empty and holds no Pluto report; "
                         "expected a new or report folder for --out")
    with atomic.output_dir(out, overwrite=True) as tmp:
        return _evaluate_into(tmp, data_root, artifacts, stf, real_data)


def _evaluate_into(
    out: Path,
    data_root: Path,
    artifacts: Path | None,
    stf: navigation.StfSettings,
    real_data: Path | None,
) -> Results:
    raw, md, subject = _test_subject(Path(data_root))
    art = find_artifacts(artifacts)
    labels = run_detectors(md, art)
    t = md.inertial.t_s
    res = [
        DetectorResult(
            name, metrics.classification(md.motion, y), metrics.temporal(t, md.motion, y), how
        )
        for name, (y, how) in labels.items()
    ]
    pluto_key = next((k for k in ("Pluto int8 (kernels)", "Pluto fp32 (ORT)") if k in labels), None)
    stills: dict[str, NDArray[np.bool_] | None] = {"KF": None}
    if pluto_key is not None:
        stills["Pluto"] = labels[pluto_key][0] == 0
    stills["Oracle"] = md.motion == 0
    truth = navigation.ground_truth(raw, md)
    segs, drift, tracks = navigation.experiment(md, truth, stills, stf)
    notes = (
        []
        if pluto_key
        else [
            "No Pluto artefacts found: the navigation rows use Otsu-free "
            "KF and the ground-truth oracle only."
        ]
    )
    missing = {"CNN", "LSTM", "TCN"} - set(art.onnx)
    if missing:
        notes.append(f"Not evaluated (no artefacts): {', '.join(sorted(missing))}.")
    r = Results(data_source(Path(data_root)), subject, res, drift, _checks(res, drift), notes=notes)
    if real_data is not None:
        from pluto.evaluation.realdata import sanity_rows

        models = {k: v for k, v in art.onnx.items() if not k.endswith("int8")}
        rate = 1.0 / float(np.median(np.diff(t)))
        r.real_data = sanity_rows(Path(real_data), models, art.logit_lstm_step, rate)
        r.notes.append(
            f"Real-data section: ClassyGlass head IMU ({real_data}; real data, 100 Hz resampled "
            f"to {rate:.0f} Hz, orientation from the firmware's own filter, no per-sample "
            "labels): % of time each detector labels motion."
        )
    src = r.data_source.split(" (")[0]
    w0 = float(t[0]) + 0.25 * float(t[-1] - t[0])
    preds = {k: labels[k][0] for k in ("Otsu", pluto_key) if k}
    r.figures["labels"] = figures.label_timeline(
        out / "labels.png",
        t,
        md.motion,
        preds,
        (w0, w0 + 60.0),
        f"Labels vs ground truth, {subject} ({src} data)",
    ).name
    delays = {k: next(d for d in res if d.name == k).temporal.starts.delays_s for k in preds}
    r.figures["start_delays"] = figures.delay_histogram(
        out / "start_delays.png", delays, f"Motion-start detection delay ({src} data)"
    ).name
    keys = {k: v for k, v in tracks.items() if k in ("Pluto, STF", "KF, STF")}
    if not any(k.startswith("Pluto") for k in keys):
        keys = {k: v for k, v in tracks.items() if k in ("Oracle, STF", "KF, STF")}
    picks = list(
        np.random.default_rng(stf.seed).choice(len(segs), min(4, len(segs)), replace=False)
    )
    r.figures["trajectories"] = figures.trajectories(
        out / "trajectories.png",
        segs,
        keys,
        [int(p) for p in picks],
        f"Bird's-eye trajectories with simulated tracking failure ({src} data)",
    ).name
    write(out, r)
    return r
