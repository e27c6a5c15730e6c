"""Fault injection: the device's counters equal exactly what the fault link injected."""

from __future__ import annotations

import threading

from hypothesis import given, settings
from hypothesis import strategies as st

from pluto.hil import framing, wire
from pluto.hil.clock import ManualClock
from pluto.hil.device import Device
from pluto.hil.fault import FaultLink, FaultRates
from pluto.hil.link import LinkSettings, open_link
from pluto.hil.protocol import Protocol
from pluto.hil.replay import replay
from pluto.hil.samples import Stream
from pluto.runtime.firmware import Firmware, FirmwareSettings


def test_one_percent_of_each_fault_is_counted_exactly(protocol: Protocol, stream: Stream) -> None:
    sched = wire.schedule(protocol, stream)
    host = open_link(LinkSettings("virtual", "faults"))
    dev_link = open_link(LinkSettings("virtual", "faults"))
    faulty = FaultLink(host, FaultRates(), seed=7,
                       protect=frozenset({protocol.ids["HIL_END"]}))
    device = Device(dev_link, protocol, Firmware(FirmwareSettings(detector="otsu")))
    t = threading.Thread(target=device.run, kwargs={"replays": 1, "idle_timeout_s": 10.0})
    t.start()
    report = replay(faulty, protocol, sched, ManualClock(),
                    sample_seqs=[s.seq for s in stream.samples])
    t.join(20.0)
    host.close()
    dev_link.close()
    inj = faulty.injected
    n = len(sched.frames)
    for kind in ("dropped", "duplicated", "reordered", "corrupted"):
        assert 0.007 * n < inj[kind] < 0.013 * n, (kind, inj[kind], n)
    acc = device.reports[0]
    tot = acc.totals()
    assert acc.ended
    assert tot["lost"] == inj["dropped"]
    assert tot["duplicated"] == inj["duplicated"]
    assert tot["reordered"] == inj["reordered"]
    assert tot["corrupted"] == inj["corrupted"]
    assert tot["missing"] == inj["dropped"] + inj["corrupted"]
    assert acc.extra["samples_processed"] > 0.9 * sched.samples  # the device kept running
    assert report.answered and report.rx.totals()["lost"] == 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=30))
def test_serial_decoder_never_raises_on_random_bytes(chunks: list[bytes]) -> None:
    d = framing.Decoder()
    for c in chunks:
        for f in d.feed(c):
            assert len(f.data) <= 8


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.integers(0, 17), st.integers(0, 7))
def test_a_flipped_bit_is_caught(arb: int, data: bytes, pos: int, bit: int) -> None:
    from pluto.hil.protocol import Frame

    wire_bytes = bytearray(framing.encode(Frame(arb, data)))
    pos %= len(wire_bytes) - 1
    wire_bytes[pos] ^= 1 << bit
    d = framing.Decoder()
    frames = d.feed(bytes(wire_bytes))
    assert frames == []
    assert d.corrupted >= 1
