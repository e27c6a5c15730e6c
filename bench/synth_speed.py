"""Generation and read-back speed of the default synthetic set (issue 2).

Prints wall time to generate + write the default set (4 subjects, 30 min,
seed 0; budget 60 s), to read every file back with full validation (budget
10 s), and the reader's cost as a ratio to bare ``np.loadtxt`` of the same
files in the same process (the validation overhead).

    .venv/bin/python bench/synth_speed.py [--out DIR]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from pluto.recordings import dataset
from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp()) if args.out is None else args.out
    root = tmp / "default"
    settings = SynthSettings()
    t0 = time.perf_counter()
    write_dataset(root, settings, overwrite=True, progress=False)
    gen_s = time.perf_counter() - t0
    size_mb = sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6

    t0 = time.perf_counter()
    rows = 0
    for ref in dataset.discover(root):
        if ref.flavour == "raw":
            raw = dataset.read_raw_subject(ref.path)
            rows += len(raw.accel_m_s2) + len(raw.gyro_rad_s) + len(raw.mocap)
        else:
            rows += len(dataset.read_md_subject(ref.path).inertial)
    read_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    for f in sorted(root.glob("*/*/*/*.csv")):
        np.loadtxt(f, skiprows=1, ndmin=2)
    bare_s = time.perf_counter() - t0

    print(
        f"default set: {settings.subjects} subjects, {settings.minutes:g} min, "
        f"{size_mb:.0f} MB on disk (synthetic data)"
    )
    print(f"generate + write : {gen_s:6.1f} s   (budget 60 s)")
    print(f"read + validate  : {read_s:6.1f} s   (budget 10 s)")
    print(f"bare np.loadtxt  : {bare_s:6.1f} s   -> reader/bare = {read_s / bare_s:.2f}x")
    if args.out is None:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
