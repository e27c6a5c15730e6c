"""CAN bus load: worst-case stuffed frame length per message, load per ID and in total.

Worst-case length of a classic data frame with ``n`` data bytes, bit stuffing
and the 3-bit interframe space included:

* 11-bit ID: ``8n + 47 + ⌊(34 + 8n − 1) / 4⌋`` bits
* 29-bit ID: ``8n + 67 + ⌊(54 + 8n − 1) / 4⌋`` bits

(The stuffable region is 34 + 8n bits, resp. 54 + 8n; one stuff bit per four
after the first.) Load = Σ rate × bits / bitrate. A replay computes this from
its own schedule before sending and refuses (:class:`ConfigError`) above the
configured limit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pluto.runtime.errors import ConfigError

DEFAULT_LIMIT = 0.7  # fraction of the bitrate a replay may use


def frame_bits(data_bytes: int, extended_id: bool = False) -> int:
    """Worst-case bits on the wire of one classic CAN frame (incl. interframe space)."""
    if not 0 <= data_bytes <= 8:
        raise ConfigError(f"data length {data_bytes}: expected 0..8 bytes (classic CAN)")
    n8 = 8 * data_bytes
    if extended_id:
        return n8 + 67 + (54 + n8 - 1) // 4
    return n8 + 47 + (34 + n8 - 1) // 4


@dataclass(frozen=True)
class LoadRow:
    """One message: frames per second, worst-case bits per frame and share of the bus."""

    name: str
    arbitration_id: int
    rate_hz: float
    bits: int
    load: float  # fraction of the bitrate

    @property
    def bits_per_s(self) -> float:
        return self.rate_hz * self.bits


@dataclass(frozen=True)
class BusLoad:
    bitrate: int
    rows: tuple[LoadRow, ...]

    @property
    def total(self) -> float:
        return sum(r.load for r in self.rows)

    def check(self, limit: float = DEFAULT_LIMIT) -> None:
        """Raise :class:`ConfigError` naming the load, limit and remedies above ``limit``."""
        if self.total > limit:
            top = max(self.rows, key=lambda r: r.load)
            raise ConfigError(
                f"bus load {self.total:.1%} at {self.bitrate} bit/s exceeds the limit "
                f"{limit:.0%} (largest: {top.name} {top.load:.1%}); use a higher --bitrate, "
                f"a lower --speed, or raise --max-load"
            )

    def format(self) -> str:
        lines = [f"{'message':12s} {'ID':>6s} {'rate Hz':>9s} {'bits':>5s} {'load':>7s}"]
        for r in self.rows:
            lines.append(f"{r.name:12s} 0x{r.arbitration_id:03X} {r.rate_hz:9.1f} {r.bits:5d} "
                         f"{r.load:7.2%}")
        lines.append(f"{'total':12s} {'':6s} {sum(r.rate_hz for r in self.rows):9.1f} {'':5s} "
                     f"{self.total:7.2%}  of {self.bitrate} bit/s (worst-case stuffing)")
        return "\n".join(lines)


def bus_load(messages: Sequence[tuple[str, int, int, bool, float]], bitrate: int) -> BusLoad:
    """``messages``: (name, ID, data bytes, extended ID, frames per second)."""
    if bitrate <= 0:
        raise ConfigError(f"bitrate {bitrate}: expected a positive number of bit/s")
    rows = []
    for name, arb, n, ext, rate in messages:
        bits = frame_bits(n, ext)
        rows.append(LoadRow(name, arb, rate, bits, rate * bits / bitrate))
    return BusLoad(bitrate, tuple(rows))


def stream_load(frames: Sequence[tuple[str, int, int]], duration_s: float, bitrate: int,
                speed: float = 1.0) -> BusLoad:
    """Load of a replay: ``frames`` as (name, ID, data bytes), ``duration_s`` of
    recording time, played at ``speed``."""
    counts: dict[tuple[str, int, int], int] = {}
    for key in frames:
        counts[key] = counts.get(key, 0) + 1
    span = max(duration_s, 1e-9) / speed
    return bus_load([(n, a, b, False, c / span) for (n, a, b), c in sorted(
        counts.items(), key=lambda kv: kv[0][1])], bitrate)


def nominal_load(rate_hz: float, mag_hz: float, tracker_hz: float, output_hz: float,
                 bitrate: int) -> BusLoad:
    """The protocol's load at nominal rates (``pluto hil busload``)."""
    return bus_load([
        ("IMU_ACCEL", 0x100, 8, False, rate_hz), ("IMU_GYRO", 0x101, 8, False, rate_hz),
        ("IMU_MAG", 0x102, 8, False, mag_hz), ("IMU_TIME", 0x103, 8, False, rate_hz),
        ("TRACKER_VEL", 0x110, 8, False, tracker_hz), ("DEV_STATE", 0x200, 8, False, output_hz),
        ("DEV_POS", 0x201, 8, False, output_hz), ("DEV_VEL", 0x202, 8, False, output_hz),
    ], bitrate)
