"""Classical-difficulty anchor of the default synthetic set (issue 2).

One global threshold on the md flavour's ‖a‖₂ (per sample, and averaged over
the last 0.2 s), fitted on train, scored on the held-out test subject. The
generator is too easy if the first scores ≥ 0.85 or the second ≥ 0.90.

    .venv/bin/python bench/threshold_anchor.py [--data DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from pluto.recordings import difficulty
from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: make one)")
    args = ap.parse_args()
    root = args.data
    if root is None:
        root = write_dataset(Path(tempfile.mkdtemp()) / "default", SynthSettings(), progress=False)
    print(f"data: {root} ")
    for window_s, limit in ((0.0, 0.85), (0.2, 0.90)):
        r = difficulty.global_threshold(root, window_s)
        name = "per-sample ‖a‖" if window_s == 0 else f"‖a‖ mean over {window_s:g} s"
        verdict = "ok (hard enough)" if r.test_accuracy < limit else "TOO EASY"
        print(
            f"{name:22s} threshold {r.threshold_m_s2:.3f} m/s²  train acc {r.train_accuracy:.3f}"
            f"  test acc {r.test_accuracy:.3f}  (must be < {limit}) {verdict}"
        )


if __name__ == "__main__":
    main()
