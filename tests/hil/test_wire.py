"""Samples → frames → samples: the device rebuilds exactly the quantised samples."""

from __future__ import annotations

import math
from pathlib import Path

from pluto.hil import wire
from pluto.hil.protocol import Protocol
from pluto.hil.samples import Stream


def test_schedule_reproduces_gaps_jitter_and_quantises_within_half_lsb(
        protocol: Protocol, stream: Stream) -> None:
    sched = wire.schedule(protocol, stream)
    got, _ = wire.quantised(protocol, stream)
    assert [s.seq for s in got] == [s.seq for s in stream.samples]
    assert [s.t_us for s in got] == [s.t_us for s in stream.samples]  # jitter kept, µs exact
    gaps = sum(b.seq - a.seq - 1 for a, b in zip(stream.samples, stream.samples[1:], strict=False))
    assert gaps > 0 and sched.recording_gaps == gaps
    # send times follow the recording's own timestamps
    first = {i: t for t, i in zip(sched.t_us, sched.sample_of, strict=True) if i >= 0}
    t0 = stream.samples[0].t_us
    assert all(first[i] == s.t_us - t0 for i, s in enumerate(stream.samples))
    for a, b in zip(stream.samples, got, strict=True):
        for x, y, lsb in ((a.accel_m_s2, b.accel_m_s2, 0.005), (a.gyro_rad_s, b.gyro_rad_s, 0.001)):
            assert max(abs(u - v) for u, v in zip(x, y, strict=True)) <= lsb / 2 + 1e-12
        assert (a.mag_ut is None) == (b.mag_ut is None)
        assert math.isnan(b.temperature_c) or abs(a.temperature_c - b.temperature_c) <= 0.01
    assert sum(s.mag_ut is not None for s in got) == sched.mag_frames > 0


def test_a_recording_without_temperature_replays_with_no_temperature_on_the_wire(
        protocol: Protocol, subject: Path, tmp_path: Path) -> None:
    import shutil

    from pluto.hil.samples import head, load_stream

    folder = tmp_path / subject.name
    shutil.copytree(subject, folder)
    (folder / "temperature.csv").unlink()
    stream = head(load_stream(folder), 300)
    assert all(math.isnan(s.temperature_c) for s in stream.samples)
    got, _ = wire.quantised(protocol, stream)
    assert len(got) == 300 and all(math.isnan(s.temperature_c) for s in got)
    assert protocol.clipped["IMU_TIME.Temperature"] == 0  # not sent, so nothing clipped
