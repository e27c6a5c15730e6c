"""What a replay streams: a recording as IMU samples and tracker velocities.

A raw-flavour subject becomes ``ImuSample``s (the firmware's input type) and
tracker velocity updates ``(arrival_us, velocity | None)``. A recording that
does not read cleanly (what ``pluto data check`` reports as an error) is
refused with :class:`RecordingFormatError`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pluto.recordings import dataset
from pluto.runtime.errors import RecordingFormatError

Vec3 = tuple[float, float, float]
Velocity = tuple[int, Vec3 | None]


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One raw IMU sample (the field layout of ``pluto.runtime.firmware.ImuSample``)."""

    seq: int
    t_us: int
    temperature_c: float
    gyro_rad_s: Vec3
    accel_m_s2: Vec3
    mag_ut: Vec3 | None


@dataclass(frozen=True)
class Stream:
    """A replayable recording: samples in time order, tracker velocities, a name."""

    name: str
    samples: Sequence[ImuSample]
    velocities: Sequence[Velocity]
    rate_hz: float


def subject_folder(path: Path) -> Path:
    """The single raw subject under ``path`` (a subject folder or a dataset root with one
    test subject); raises :class:`RecordingFormatError` otherwise."""
    refs = [r for r in dataset.discover(Path(path), "raw")]
    if len(refs) > 1:
        tests = [r for r in refs if r.split == "test"]
        refs = tests[:1] if tests else refs
    if not refs:
        raise RecordingFormatError(f"{path}: no raw subject found")
    return refs[0].path


def load_stream(path: Path) -> Stream:
    """Read a raw subject (errors as ``pluto data check`` reports them are refused)."""
    from pluto.recordings.format import raise_if_errors

    folder = subject_folder(path)
    problems: list[object] = []
    raw = dataset.read_raw_subject(folder, problems)  # type: ignore[arg-type]
    raise_if_errors(problems)  # type: ignore[arg-type]
    samples, velocities = _from_raw(raw)
    if len(samples) < 2:
        raise RecordingFormatError(f"{folder}: fewer than 2 IMU samples")
    span_s = (samples[-1].t_us - samples[0].t_us) / 1e6
    rate = (samples[-1].seq - samples[0].seq) / span_s if span_s > 0 else 0.0
    return Stream(folder.name, samples, velocities, rate)


def _from_raw(raw: dataset.RawSubject) -> tuple[list[ImuSample], list[Velocity]]:
    try:
        from pluto.runtime import firmware  # the firmware composition, when it is there
    except ImportError:
        firmware = None  # type: ignore[assignment]
    if firmware is not None and hasattr(firmware, "load_raw_samples"):
        loaded = firmware.load_raw_samples(raw)
        if isinstance(loaded, tuple):
            return list(loaded[0]), list(loaded[1])
        return list(loaded), []
    return _samples_fallback(raw), []


def _samples_fallback(raw: dataset.RawSubject) -> list[ImuSample]:
    import numpy as np

    t_s = raw.accel_m_s2.t_s
    period = float(np.median(np.diff(t_s)))
    seq = np.rint((t_s - t_s[0]) / period).astype(np.int64)
    mag_at: dict[int, Vec3] = {}
    if raw.mag_ut is not None:
        idx = np.searchsorted(t_s, raw.mag_ut.t_s)
        for i, j in enumerate(idx):
            if j < len(t_s) and abs(t_s[j] - raw.mag_ut.t_s[i]) < 1e-6:
                v = raw.mag_ut.values[i]
                mag_at[int(j)] = (float(v[0]), float(v[1]), float(v[2]))
    temp = np.full(len(t_s), np.nan)
    if raw.temperature_c is not None:
        k = np.searchsorted(raw.temperature_c.t_s, t_s, side="right") - 1
        ok = k >= 0
        temp[ok] = raw.temperature_c.values[k[ok], 0]
    out = []
    for i in range(len(t_s)):
        a, g = raw.accel_m_s2.values[i], raw.gyro_rad_s.values[i]
        out.append(ImuSample(
            int(seq[i]), round(float(t_s[i]) * 1e6), float(temp[i]),
            (float(g[0]), float(g[1]), float(g[2])), (float(a[0]), float(a[1]), float(a[2])),
            mag_at.get(i),
        ))
    return out
