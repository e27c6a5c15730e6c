"""The README's user timing test, run as written but on the test fixtures' folders."""

from __future__ import annotations

from pathlib import Path

from pluto import firmware_sim
from pluto.firmware_sim import inputs


def test_no_deadline_miss_on_the_m7(small_set: Path, bundle: Path) -> None:
    subject = inputs.subject_folder(small_set)
    result = firmware_sim.simulate(str(subject), artifacts=str(bundle),
                                   profile="cortex-m7-480", seconds=20)
    t = firmware_sim.timing(result)
    assert t["tasks"]["filter"]["misses"] == 0
    assert t["tasks"]["detector"]["worst_us"] <= t["tasks"]["detector"]["bound_us"]
    assert t["ring"]["overflows"] == 0
