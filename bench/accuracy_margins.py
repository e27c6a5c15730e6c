"""The margins behind tests/export/test_train.py's accuracy comparisons (issue 9 §4).

Trains the tests' tiny TCN (8 channels, 0.02 s stride) and a Pluto reusing it on
small synthetic sets, for several data and training seeds, and prints, per run:
Otsu's accuracy on the test subject, the TCN's test accuracy (every 0.05 s window),
and the TCN and Pluto (TCN + LogitLSTM) held at the 10 Hz device cadence.

    .venv/bin/python bench/accuracy_margins.py --subjects 2 --minutes 4 --epochs 8
    .venv/bin/python bench/accuracy_margins.py --subjects 2 --minutes 1 --epochs 2 \
        --lstm-epochs 3 --data-seeds 3

Synthetic data only; the sets are written under ``--work`` (kept between runs).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pluto.evaluation import detectors, metrics
from pluto.export.train import TrainSettings, train
from pluto.export.windows import WindowSettings
from pluto.recordings import dataset
from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings

SPARSE = WindowSettings(stride_s=0.02, eval_stride_s=0.05)  # the tests' windows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=2)
    ap.add_argument("--minutes", type=float, default=4.0)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--lstm-epochs", type=int, default=10)
    ap.add_argument("--channels", type=int, default=8)
    ap.add_argument("--data-seeds", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--work", type=Path, default=Path("/tmp/accuracy_margins"))
    a = ap.parse_args()
    ts = TrainSettings(epochs=a.epochs, lstm_epochs=a.lstm_epochs, batch_size=128)
    for dseed in a.data_seeds:
        root = a.work / f"set_{a.subjects}_{a.minutes:g}_{dseed}"
        if not root.exists():
            write_dataset(root, SynthSettings(subjects=a.subjects, minutes=a.minutes, seed=dseed),
                          progress=False)
        ref = next(r for r in dataset.discover(root, "md") if r.split == "test")
        md = dataset.read_md_subject(ref.path)
        otsu = metrics.classification(
            md.motion, detectors.run_otsu(md.inertial.t_s, md.inertial.values[:, :3])).accuracy
        for tseed in a.train_seeds:
            tcn_dir = a.work / f"tcn_{root.name}_{tseed}"
            tcn = train("tcn", root, tcn_dir, settings=ts, seed=tseed, windows=SPARSE,
                        model_overrides={"channels": a.channels}, progress=False, overwrite=True)
            pluto = train("pluto", root, a.work / f"pluto_{root.name}_{tseed}", settings=ts,
                          seed=tseed, tcn_run=tcn_dir, windows=SPARSE, progress=False,
                          overwrite=True)
            print(json.dumps({
                "data_seed": dseed, "train_seed": tseed, "otsu": round(otsu, 3),
                "tcn_test": round(tcn.final["tcn_test_accuracy"], 3),
                "tcn_10hz_held": round(pluto.final["tcn_10hz_held_test_accuracy"], 3),
                "pluto_10hz_held": round(pluto.final["pluto_10hz_held_test_accuracy"], 3)}),
                flush=True)


if __name__ == "__main__":
    main()
