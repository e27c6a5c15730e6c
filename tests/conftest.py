"""Shared fixtures: small synthetic sets generated once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from pluto.recordings.synth.generate import write_dataset
from pluto.recordings.synth.profile import SynthSettings

DATA = Path(__file__).parent / "data"
SMALL = SynthSettings(subjects=2, minutes=1.0, seed=3)


@pytest.fixture(scope="session")
def small_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-subject, 1-minute synthetic dataset root (read-only for tests)."""
    return write_dataset(tmp_path_factory.mktemp("small") / "set", SMALL, progress=False)


@pytest.fixture(scope="session")
def default_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default synthetic set (4 subjects, 30 min, seed 0) — about 15 s to make."""
    return write_dataset(
        tmp_path_factory.mktemp("default") / "set", SynthSettings(), progress=False
    )
