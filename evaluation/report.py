"""``report.md`` and ``report.json``: our figures beside the paper's, and what they came from.

Tables carry the paper's captions ("Motion Detection Metrics", "Motion
Detection Performance", "Relative Positioning Drift"); every table states
its data source, and the paper's numbers sit in their own columns (they come
from the authors' real data, not from this run). Acceptance checks are listed
with the measured values, and a check that is not reached says so.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pluto.evaluation import paper
from pluto.evaluation.metrics import Classification, EventScores, Temporal
from pluto.evaluation.navigation import DriftRow
from pluto.recordings import atomic


@dataclass
class DetectorResult:
    """One detector's scores on the test subject."""

    name: str
    classification: Classification
    temporal: Temporal
    cadence: str  # how it was run, e.g. "every sample" or "10 Hz, label held"


@dataclass
class Check:
    """An acceptance comparison: what, measured value(s), and whether it holds."""

    statement: str
    measured: str
    holds: bool


@dataclass
class Results:
    """Everything a report shows."""

    data_source: str
    subject: str
    detectors: list[DetectorResult]
    drift: list[DriftRow]
    checks: list[Check] = field(default_factory=list)
    real_data: list[dict[str, Any]] = field(default_factory=list)
    figures: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    per_subject: list[dict[str, Any]] = field(default_factory=list)


def _f(v: float | None, digits: int = 3) -> str:
    return "—" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.{digits}f}"


def _fp(e: EventScores) -> str:
    if e.fp_interval_mean_s is not None:
        return f"{e.fp_interval_mean_s:.3f} \\| {_f(e.fp_interval_std_s)}"
    return f"> {e.fp_interval_lower_bound_s:.1f} ({e.false_positives} FP) \\| —"


def classification_table(r: Results) -> list[str]:
    lines = [
        "### Motion Detection Metrics",
        "",
        f"Data: {r.data_source}; test subject(s) `{r.subject}`. Motion is the positive class. "
        "Paper columns: the authors' real test subject.",
        "",
        "| method | run | accuracy | precision | recall | F1 | paper accuracy | paper precision "
        "| paper recall | paper F1 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in r.detectors:
        c = d.classification
        base = d.name.split(" ")[0]
        pc = paper.CLASSIFICATION.get(base)
        pa = (
            (pc[0],)
            if pc
            else ((paper.TEST_ACCURACY[base],) if base in paper.TEST_ACCURACY else ())
        )
        cols = [*(f"{v:.3f}" for v in (pc or pa)), *(["—"] * (4 - len(pc or pa)))]
        lines.append(
            f"| {d.name} | {d.cadence} | {c.accuracy:.3f} | {c.precision:.3f} | "
            f"{c.recall:.3f} | {c.f1:.3f} | {' | '.join(cols)} |"
        )
    return lines


def temporal_table(r: Results) -> list[str]:
    lines = [
        "### Motion Detection Performance, [s]",
        "",
        f"Data: {r.data_source}; test subject(s) `{r.subject}`. Matching rule: "
        "`evaluation/metrics.py` (a GT event owns the window up to the next GT event of its "
        "kind; the first detection inside is its true positive). Delay: lower is better; "
        "interval between false positives: higher is better.",
        "",
        "| method | start delay μ \\| σ | start FP interval μ \\| σ | stop delay μ \\| σ "
        "| stop FP interval μ \\| σ | starts TP/missed/FP | stops TP/missed/FP | paper "
        "(start delay, start FP int., stop delay, stop FP int.) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for d in r.detectors:
        s, e = d.temporal.starts, d.temporal.stops
        p = paper.TEMPORAL.get(d.name.split(" ")[0])
        pcol = f"{p[0]:.3f}, {p[2]:.3f}, {p[4]:.3f}, {p[6]:.3f}" if p else "—"
        lines.append(
            f"| {d.name} | {_f(s.delay_mean_s)} \\| {_f(s.delay_std_s)} | {_fp(s)} | "
            f"{_f(e.delay_mean_s)} \\| {_f(e.delay_std_s)} | {_fp(e)} | "
            f"{s.true_positives}/{s.missed}/{s.false_positives} | "
            f"{e.true_positives}/{e.missed}/{e.false_positives} | {pcol} |"
        )
    return lines


def drift_table(r: Results) -> list[str]:
    lines = [
        "### Relative Positioning Drift, %",
        "",
        f"Data: {r.data_source}; test subject(s) `{r.subject}`; "
        f"{len(r.drift[0].per_segment_pct) if r.drift else 0} segments with one simulated "
        "tracking failure (STF) each; mean and σ over segments (`evaluation/navigation.py`).",
        "",
        "| condition | μ | σ | paper μ | paper σ |",
        "|---|---|---|---|---|",
    ]
    for row in r.drift:
        p = paper.DRIFT.get(row.condition)
        lines.append(
            f"| {row.condition} | {row.mean_pct:.2f} | {row.std_pct:.2f} | "
            f"{_f(p[0], 2) if p else '—'} | {_f(p[1], 2) if p else '—'} |"
        )
    return lines


def per_subject_table(r: Results) -> list[str]:
    """Accuracy and F1 of every detector on every test subject (rows: detectors)."""
    subjects = list(dict.fromkeys(row["subject"] for row in r.per_subject))
    dets = list(dict.fromkeys(row["detector"] for row in r.per_subject))
    cell = {(row["subject"], row["detector"]): row for row in r.per_subject}
    lines = ["### Per test subject (accuracy / F1)", "",
             f"Data: {r.data_source}.", "",
             "| method | " + " | ".join(f"`{s}`" for s in subjects) + " |",
             "|---|" + "---|" * len(subjects)]
    for d in dets:
        vals = [cell.get((s, d)) for s in subjects]
        lines.append(f"| {d} | " + " | ".join(
            "—" if v is None else f"{v['accuracy']:.3f} / {v['f1']:.3f}" for v in vals) + " |")
    return lines


def markdown(r: Results) -> str:
    out = ["# Pluto evaluation report", "", f"**Data: {r.data_source}.**", ""]
    if r.checks:
        out += ["## Acceptance checks", "", "| check | measured | holds |", "|---|---|---|"]
        out += [
            f"| {c.statement} | {c.measured} | {'yes' if c.holds else '**not reached**'} |"
            for c in r.checks
        ]
        out.append("")
    out += ["## Tables", ""]
    out += [*classification_table(r), "", *temporal_table(r), "", *drift_table(r), ""]
    if r.per_subject:
        out += [*per_subject_table(r), ""]
    if r.figures:
        out += ["## Figures", ""]
        out += [f"![{name}]({rel})" for name, rel in r.figures.items()]
        out.append("")
    if r.real_data:
        out += ["## Real-data sanity check", ""]
        keys = list(r.real_data[0])
        out += ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        out += ["| " + " | ".join(str(row[k]) for k in keys) + " |" for row in r.real_data]
        out.append("")
    if r.notes:
        out += ["## Notes", ""] + [f"- {n}" for n in r.notes] + [""]
    return "\n".join(out)


def _events(e: EventScores) -> dict[str, Any]:
    return {
        "gt_events": e.gt_events,
        "detected": e.detected,
        "true_positives": e.true_positives,
        "missed": e.missed,
        "false_positives": e.false_positives,
        "delay_mean_s": e.delay_mean_s,
        "delay_std_s": e.delay_std_s,
        "fp_interval_mean_s": e.fp_interval_mean_s,
        "fp_interval_std_s": e.fp_interval_std_s,
        "fp_interval_lower_bound_s": e.fp_interval_lower_bound_s,
    }


def as_json(r: Results) -> dict[str, Any]:
    return {
        "data_source": r.data_source,
        "subject": r.subject,
        "detectors": [
            {
                "name": d.name,
                "cadence": d.cadence,
                "classification": vars(d.classification),
                "starts": _events(d.temporal.starts),
                "stops": _events(d.temporal.stops),
            }
            for d in r.detectors
        ],
        "drift": [vars(row) for row in r.drift],
        "per_subject": r.per_subject,
        "checks": [vars(c) for c in r.checks],
        "real_data": r.real_data,
        "figures": r.figures,
        "notes": r.notes,
        "paper": {
            "classification": paper.CLASSIFICATION,
            "temporal": paper.TEMPORAL,
            "drift": paper.DRIFT,
            "test_accuracy": paper.TEST_ACCURACY,
        },
    }


def write(out_dir: Path, r: Results) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.json`` into ``out_dir`` (atomically)."""
    out_dir = Path(out_dir)
    md, js = out_dir / "report.md", out_dir / "report.json"
    atomic.write_bytes(md, markdown(r).encode())
    atomic.write_bytes(js, (json.dumps(as_json(r), indent=1, default=float) + "\n").encode())
    return md, js
