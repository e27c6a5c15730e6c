"""How late a paced sender wakes up: plain sleep, timer slack, spinning, SCHED_FIFO.

    .venv/bin/python bench/hil_sleep_precision.py [--realtime]

Waits for 4000 absolute deadlines 0.5 ms apart (2 kHz) with each strategy and
prints the lateness percentiles (µs). Explains the choices in
``pluto.hil.clock.MonotonicClock``: 1 ns timer slack, no spin by default.
"""

from __future__ import annotations

import argparse
import ctypes
import time

import numpy as np


def _slack(ns: int) -> None:
    ctypes.CDLL(None).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK


def run(spin_ns: int, slack_ns: int, yield_in_spin: bool, n: int = 4000,
        period_ns: int = 500_000) -> str:
    _slack(slack_ns)
    start = time.perf_counter_ns() + 1_000_000
    err = np.zeros(n)
    for i in range(n):
        t = start + i * period_ns
        left = t - time.perf_counter_ns()
        if left > spin_ns:
            time.sleep((left - spin_ns) / 1e9)
        while time.perf_counter_ns() < t:
            if yield_in_spin:
                time.sleep(0)
        err[i] = time.perf_counter_ns() - t
    e = err / 1000
    return (f"spin {spin_ns // 1000:4d} µs{' (yielding)' if yield_in_spin else '           '}"
            f"  slack {slack_ns:6d} ns:  p50 {np.percentile(e, 50):7.0f}  p99 "
            f"{np.percentile(e, 99):7.0f}  max {e.max():7.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--realtime", action="store_true", help="SCHED_FIFO priority 10")
    args = ap.parse_args()
    if args.realtime:
        import os

        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    print(f"load average {open('/proc/loadavg').read().split()[0]}, "
          f"{'SCHED_FIFO' if args.realtime else 'SCHED_OTHER'}")
    for spin, slack, yld in ((0, 50_000, False), (0, 1, False), (100_000, 1, False),
                             (100_000, 1, True), (400_000, 1, True)):
        print(run(spin, slack, yld), flush=True)


if __name__ == "__main__":
    main()
