"""Default training run on the default synthetic set: wall time and held-out accuracy.

Trains the default ``pluto`` detector (TCN, then the LogitLSTM on its 10 Hz
logits) exactly as ``pluto train`` does with default settings, on the default
synthetic set (4 subjects, 30 min, seed 0; made here unless ``--data`` is
given), with both cores. Budget: the whole run in ≤ 10 min. Goal: the TCN
beats the best global ‖a‖ threshold (fitted on train,
:func:`pluto.recordings.difficulty.global_threshold`) by ≥ 8 accuracy points
on the held-out test subject.

Accuracies on the test subject: TCN on windows every 10 ms; TCN alone and
Pluto (TCN + LogitLSTM) run at the device cadence (10 Hz) with the label held
between updates, scored on every sample from the first update on.

    .venv/bin/python bench/train_speed.py [--data DIR] [--out RUN_DIR] [--model pluto]

Recorded (2-core VM, torch 2.13 CPU, default set seed 0, seed 0): quiet
machine, 2 threads: 126.8 s wall, TCN 14 epochs (best 10, early stopping),
LogitLSTM 28 epochs; TCN test acc 0.851 (train 0.897, val 0.871); at 10 Hz
held: TCN 0.840, Pluto 0.860; best global threshold 0.719 → +13.1 points.
With other jobs saturating both cores, two torch threads slow down ~10×
(oversubscribed OpenMP; 72–123 s per TCN epoch instead of ~8 s): 445 s wall,
the time budget cut the TCN to 3 epochs, test acc 0.822 (+10.3 points), the
LogitLSTM got 1 epoch and Pluto at 10 Hz scored 0.787; ``--threads 1`` under
similar load: 249 s, 14 epochs, TCN 0.851, Pluto 0.858.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from pluto.export.train import DEFAULT_TRAIN, MODEL_NAMES, train
from pluto.recordings import difficulty
from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings

BUDGET_S = 600.0
MARGIN = 0.08


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: make one)")
    ap.add_argument("--out", type=Path, default=None, help="run folder (default: a temp dir)")
    ap.add_argument("--model", choices=MODEL_NAMES, default="pluto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=DEFAULT_TRAIN.threads,
                    help="torch intra-op threads (default: both cores)")
    ap.add_argument("--progress", action="store_true", help="show the tqdm bars")
    args = ap.parse_args()
    root = args.data
    if root is None:
        root = write_dataset(Path(tempfile.mkdtemp()) / "default", SynthSettings(),
                             progress=False)
    out = args.out or Path(tempfile.mkdtemp()) / "run"
    start, cpu_start = time.perf_counter(), time.process_time()
    result = train(args.model, root, out, seed=args.seed, progress=args.progress,
                   settings=replace(DEFAULT_TRAIN, threads=args.threads), overwrite=True)
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    arch = "tcn" if args.model == "pluto" else args.model
    f = result.final
    print(f"data: {root}\nrun:  {out}")
    for stage, s in result.config["summary"].items():
        params = result.config["stages"][stage].get("parameters")
        print(f"{stage:10s} {params} weights; epochs run {s.get('epochs_run')}, best epoch "
              f"{s.get('best_epoch')}, stopped by {s.get('stopped_by')}")
    verdict = "ok" if wall <= BUDGET_S else "OVER BUDGET"
    print(f"wall time {wall:.1f} s (budget {BUDGET_S:.0f} s) {verdict}; process CPU time "
          f"{cpu:.1f} s (≈ 2 × wall when both cores are ours; less = other load on the machine)")
    print(f"{arch} train acc {f[f'{arch}_train_accuracy']:.3f} loss {f[f'{arch}_train_loss']:.3f}"
          f" | val acc {f[f'{arch}_val_accuracy']:.3f} loss {f[f'{arch}_val_loss']:.3f}"
          f" | test acc {f[f'{arch}_test_accuracy']:.3f} loss {f[f'{arch}_test_loss']:.3f}")
    if "pluto_10hz_held_test_accuracy" in f:
        print(f"10 Hz, label held: TCN test acc {f['tcn_10hz_held_test_accuracy']:.3f}, "
              f"Pluto (TCN+LogitLSTM) test acc {f['pluto_10hz_held_test_accuracy']:.3f}")
    anchor = max(difficulty.global_threshold(root, w).test_accuracy for w in (0.0, 0.2))
    gain = f[f"{arch}_test_accuracy"] - anchor
    verdict = "ok" if gain >= MARGIN else "BELOW GOAL"
    print(f"best global ‖a‖ threshold test acc {anchor:.3f}; {arch} - threshold = "
          f"{100 * gain:+.1f} points (goal ≥ +{100 * MARGIN:.0f}) {verdict}")


if __name__ == "__main__":
    main()
