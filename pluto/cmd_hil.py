"""``pluto hil …``: bus load, replay, device emulator, recorder, fake SLCAN adapter.

Each command parses, calls one function of ``pluto.hil``, prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def _link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", required=True,
                   help="python-can interface (virtual, slcan, socketcan, udp_multicast, pcan, "
                   "...) or 'serial' for the framed UART link")
    p.add_argument("--channel", default=None,
                   help="channel: virtual bus name, serial port / pty path, can0, group address")
    p.add_argument("--bitrate", type=int, default=500_000, help="CAN bitrate, bit/s")
    p.add_argument("--baudrate", type=int, default=None, help="serial: UART baud rate")
    p.add_argument("--dbc", type=Path, default=None, help="wire protocol (default: hil/pluto.dbc)")


def add(sub: Any) -> None:
    """Register ``pluto hil`` and its subcommands."""
    hil = sub.add_parser("hil", help="hardware-in-the-loop bridge over CAN or a UART")
    hs = hil.add_subparsers(dest="hil_command", required=True)

    p = hs.add_parser("busload", help="worst-case CAN bus load of the protocol, per ID")
    p.add_argument("--bitrate", type=int, default=500_000)
    p.add_argument("--rate", type=float, default=500.0, help="IMU sample rate, Hz")
    p.add_argument("--mag-rate", type=float, default=100.0, help="magnetometer rate, Hz")
    p.add_argument("--tracker-rate", type=float, default=100.0, help="tracker velocity rate, Hz")
    p.add_argument("--output-rate", type=float, default=10.0, help="device output rate, Hz")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor")
    p.add_argument("--max-load", type=float, default=0.7, help="refuse above this fraction")
    p.set_defaults(func=cmd_busload)


def cmd_busload(args: argparse.Namespace) -> int:
    from pluto.hil import busload

    s = args.speed
    load = busload.nominal_load(args.rate * s, args.mag_rate * s, args.tracker_rate * s,
                                args.output_rate * s, args.bitrate)
    print(load.format())
    load.check(args.max_load)
    print(f"ok: below the limit {args.max_load:.0%}")
    return 0


def _err(text: str) -> None:
    print(text, file=sys.stderr)
