"""HIL fixtures: a short raw subject cut from the session's small synthetic set."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pluto.hil.fake_adapter import FakeSlcanAdapter, NullModem
from pluto.hil.link import LinkSettings
from pluto.hil.protocol import Protocol
from pluto.hil.samples import Stream, head, load_stream


@pytest.fixture(scope="session")
def protocol() -> Protocol:
    return Protocol()


@pytest.fixture(scope="session")
def subject(small_set: Path) -> Path:
    """The small set's test subject (raw flavour, 500 Hz, ~31 s, with gaps and jitter)."""
    return next((small_set / "raw" / "test").iterdir())


@pytest.fixture(scope="session")
def stream(subject: Path) -> Stream:
    return load_stream(subject)


def cut(stream: Stream, n: int) -> Stream:
    """The first ``n`` samples of ``stream`` and the velocities that arrive during them."""
    return head(stream, n)


@contextlib.contextmanager
def link_pair(kind: str, name: str = "hil") -> Iterator[tuple[LinkSettings, LinkSettings, Any]]:
    """Host and device link settings of one kind: ``virtual``, ``slcan`` (two ports of a
    fake SLCAN adapter on ptys) or ``uart`` (a null-modem pty pair). Yields the
    relay too (None for virtual) so a test can pull the plug."""
    if kind == "virtual":
        yield LinkSettings("virtual", name), LinkSettings("virtual", name), None
        return
    relay: Any = FakeSlcanAdapter(2) if kind == "slcan" else NullModem()
    iface = "slcan" if kind == "slcan" else "uart"
    try:
        yield LinkSettings(iface, relay.paths[0]), LinkSettings(iface, relay.paths[1]), relay
    finally:
        relay.close()
