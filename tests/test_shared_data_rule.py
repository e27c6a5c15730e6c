"""The ../shared/data rule: a missing folder skips a test locally and fails it under CI."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


def test_missing_shared_data_skips_locally_and_fails_under_ci(
        require_shared: Callable[[str], Path], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="not present"):
        require_shared("no_such_recordings")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match=r"CI must provide \.\./shared/data"):
        require_shared("no_such_recordings")
