"""``pluto demo``: the whole product on the embedded defaults, in one go.

Stages run in data-flow order; each one that exists today runs for real, and
the ones that later issues add are listed as not built yet, so the demo
never pretends. Nothing needs hardware, a network or a GPU.
"""

from __future__ import annotations

import time
from pathlib import Path

from pluto.recordings import info
from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings

# Default demo set: the paper's 4 subjects (3 train, 1 test), 8 minutes in all.
DEMO_SETTINGS = SynthSettings(subjects=4, minutes=8.0)
QUICK_SETTINGS = SynthSettings(subjects=2, minutes=1.0)

NOT_BUILT = (
    ("train + export", "TCN/CNN/LSTM/Pluto training, ONNX fp32/int8, MCU payload (issue 4)"),
    ("firmware simulation", "cycle-counted MCU simulation of the firmware (later issue)"),
    ("hardware-in-the-loop", "CAN/serial replay into the device emulator (later issue)"),
    ("evaluation", "paper metrics, navigation under tracking failure, report (issue 5)"),
)


def run(out: Path, *, quick: bool = False, seed: int = 0, progress: bool = True) -> dict[str, Path]:
    """Run every built stage into ``out``; returns the paths written, by name."""
    out = Path(out)
    base = QUICK_SETTINGS if quick else DEMO_SETTINGS
    settings = SynthSettings(subjects=base.subjects, minutes=base.minutes, seed=seed)
    written: dict[str, Path] = {}

    print(
        f"[1/5] synthetic recordings: {settings.subjects} subjects, {settings.minutes:g} min, "
        f"seed {seed} (synthetic data)"
    )
    start = time.perf_counter()
    data = write_dataset(out / "data", settings, overwrite=True, progress=progress)
    written["dataset"] = data
    print(f"      wrote {data}/ in {time.perf_counter() - start:.1f} s")
    print(info.format_table(info.dataset_info(data)))

    for k, (name, what) in enumerate(NOT_BUILT, start=2):
        print(f"[{k}/5] {name}: not built yet — {what}")

    print("\nwritten:")
    for name, path in written.items():
        print(f"  {name:10s} {path}/")
    return written
