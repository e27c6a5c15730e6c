"""Sweep engine speed (issue 13): the same Otsu-settings sweep with 1 and 2 workers, one run.

The 16-trial grid of ``bench/otsu_settings.py`` (overflow rule × threshold
floor × memory) as a ``detector`` sweep over the *train* subjects of a dataset,
run in one process in-process (``--workers 1``) and on a 2-process
``LocalCluster`` (127.0.0.1); the cluster's start-up alone is timed first.
Prints, per backend: wall time, the sum of the trials' own wall times, the
speed-up over in-process, the one-off cost (the same command again with
``--resume`` and nothing left to run: cluster start and stop, hashing the
data, the summary and plot) and the per-trial engine overhead

    ((wall − one-off) × workers − Σ trial wall) / trials

(worker time not spent inside a trial: submission, scheduling, result
transfer, the table rewrite after each trial, and idle workers at the tail).
Also checks that the two results tables agree (wall times and workers aside),
and first measures what the machine can give two processes right now: the
same pure-Python loop run by one process, then by two at once (capacity =
2 × one-process time / two-process time; 2.0 on an idle 2-core machine). On
a shared machine the sweep's speed-up cannot exceed that.

Then the same two backends on 64 short trials (the grid × 4 seeds over the
train subject of a 2-subject, 1-minute synthetic set made on the spot), where
the engine's cost per trial is not hidden by the trials' own variation.

    .venv/bin/python bench/sweep_speed.py --data DIR
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from pluto.sweep import engine, spec

GRID = """kind = "detector"
data = "{data}"
split = "{split}"
metric = "accuracy"

[grid]
"otsu.overflow" = ["last_bin", "ignore"]
"otsu.min_threshold_m_s2" = [0.0, 0.1, 0.2, 0.3]
"otsu.memory_samples" = [15000, 60000]
"""


def _spin(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i % 7
    return time.perf_counter() - t0


def capacity(n: int = 20_000_000) -> float:
    """2 × (one process's loop time) / (wall time of two processes running it at once)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # start both before timing
        one = pool.apply(_spin, (n,))
        t0 = time.perf_counter()
        pool.map(_spin, [n, n], chunksize=1)
        two = time.perf_counter() - t0
    return 2.0 * one / two


def _stable(result: engine.SweepResult) -> list[tuple[object, ...]]:
    return [(r.trial, r.key, r.status, tuple(sorted(r.metrics.items())))
            for r in result.table.sorted_rows()]


Run = tuple[str, float, float, float, float, engine.SweepResult]


def compare(s: spec.SweepSpec, tmp: Path) -> list[Run]:
    """The sweep in-process and on a 2-process LocalCluster; one row per backend."""
    n = len(s.points) * len(s.seeds)
    runs = []
    for label, workers in (("in-process (--workers 1)", 1), ("LocalCluster, 2 workers", 2)):
        out = tmp / f"w{workers}"
        t0 = time.perf_counter()
        r = engine.run_sweep(s, out, workers=workers)
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        engine.run_sweep(s, out, workers=workers, resume=True)
        fixed = time.perf_counter() - t0
        busy = sum(row.wall_s for row in r.table.rows.values())
        runs.append((label, wall, fixed, busy, ((wall - fixed) * workers - busy) / n, r))
    print("| backend | wall s | one-off s | Σ trial wall s | mean trial s | speed-up | "
          "engine overhead per trial ms |")
    print("|---|---|---|---|---|---|---|")
    for label, wall, fixed, busy, overhead, _ in runs:
        print(f"| {label} | {wall:.2f} | {fixed:.2f} | {busy:.2f} | {busy / n:.3f} | "
              f"{runs[0][1] / wall:.2f}× | {overhead * 1e3:.0f} |")
    print(f"results tables identical (wall time, worker aside): "
          f"{_stable(runs[0][5]) == _stable(runs[1][5])}")
    return runs


def main() -> None:
    from pluto.recordings.synth.generate import write_dataset
    from pluto.recordings.synth.profile import SynthSettings

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", type=Path, required=True, help="dataset root (md/train)")
    ap.add_argument("--split", default="train", choices=["train", "test", "all"])
    args = ap.parse_args()
    import distributed  # noqa: F401  (warm imports: not charged to either backend's run)
    import matplotlib.pyplot  # noqa: F401

    with tempfile.TemporaryDirectory(prefix="sweep_speed_") as tmp:
        path = Path(tmp) / "spec.toml"
        path.write_text(GRID.replace("{data}", str(args.data.resolve()))
                        .replace("{split}", args.split))
        s = spec.load(path)
        print(f"data: {args.data} ({args.split} split), {len(s.points)} trials, load average "
              f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; two-process capacity now "
              f"{capacity():.2f}× one process")
        runs = compare(s, Path(tmp) / "full")
        best = runs[0][5].best
        if best is not None:
            print(f"best: trial {best.trial} {best.settings} accuracy "
                  f"{best.metrics['accuracy']:.4f}")
        # the engine's own cost, on trials too short to hide it: the same grid × 4 seeds over
        # the 30 s train subject of a tiny synthetic set (the test suite's small set)
        small = write_dataset(Path(tmp) / "small", SynthSettings(subjects=2, minutes=1.0, seed=3),
                              progress=False)
        path.write_text("seeds = [0, 1, 2, 3]\n"
                        + GRID.replace("{data}", str(small)).replace("{split}", "train"))
        s = spec.load(path)
        print(f"\nshort trials: {small} (train split), {len(s.points) * len(s.seeds)} trials")
        compare(s, Path(tmp) / "short")
        print(f"two-process capacity after the runs: {capacity():.2f}×; load average "
              f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
