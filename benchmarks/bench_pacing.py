"""Benchmark: how the loop waits for its deadlines — spin tail and priority, side by side.

Paces a bare loop at 1 kHz with the project's :class:`~heli_service.run.realtime.Pacer` (and
:func:`~heli_service.run.realtime.realtime_thread`) under each setting, in one process, one
after the other, with ~70 µs of work per sample as the control law costs, and prints per
setting: lateness p50 / p99 / p99.9 / max, the share of samples written after the next
deadline (a deadline miss), and the CPU share the loop used (1.00 = a whole core: a busy
process, which on a 2-vCPU VM beside another busy one gets ~100 ms stalls).

This is what chose ``run.spin_s`` (a short tail, not the period); ``bench_bodies.py`` chose
``run.realtime_priority``'s default (SCHED_FIFO 50 where allowed). ``--hog`` runs it beside
``python3 -c "while True: pass"``.
Run: ``.venv/bin/python benchmarks/bench_pacing.py [--seconds 10] [--hog] [--priority 50]``.
Information only: it exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from load import cpu_hog

from heli_service.run.realtime import Pacer, realtime_thread

PERIOD_S = 1e-3
WORK_S = 70e-6  #: per-sample work, about what the controller and the plant cost here


def work(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def paced(n: int, spin_s: float, priority: int) -> tuple[np.ndarray, float, str]:
    """Lateness of ``n`` samples [s], the loop's CPU share, and the priority note."""
    late = np.empty(n)
    with realtime_thread(priority) as note:
        cpu0 = time.thread_time()
        pacer = Pacer(PERIOD_S, spin_s)
        for k in range(n):
            late[k] = pacer.wait(k)
            work(WORK_S)
        cpu = (time.thread_time() - cpu0) / (n * PERIOD_S)
    return late, cpu, note


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per setting")
    parser.add_argument("--hog", action="store_true", help="beside a busy-looping process")
    parser.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority to try")
    args = parser.parse_args()
    n = round(args.seconds / PERIOD_S)
    settings = [
        (0.0, 0),
        (50e-6, 0),
        (200e-6, 0),
        (PERIOD_S, 0),
        (0.0, args.priority),
        (50e-6, args.priority),
        (200e-6, args.priority),
    ]
    print(
        f"pacing at 1 kHz, {args.seconds:g} s per setting, {WORK_S * 1e6:.0f} µs of work per "
        f"sample, {os.cpu_count()} CPUs, {'beside a CPU hog' if args.hog else 'no other load'}"
    )
    print(
        f"  {'spin tail':>10} {'priority':>9} {'p50':>8} {'p99':>8} {'p99.9':>8} {'max':>9}"
        f" {'misses':>8} {'CPU':>5}   (lateness in µs)"
    )
    with cpu_hog(args.hog):
        for spin_s, priority in settings:
            late, cpu, note = paced(n, spin_s, priority)
            us = late * 1e6
            misses = float(np.mean(late + WORK_S > PERIOD_S))
            p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
            label = "SCHED_FIFO" if priority and not note else "normal"
            print(
                f"  {spin_s * 1e6:8.0f}µs {label:>9} {p50:8.1f} {p99:8.1f} {p999:8.1f}"
                f" {us.max():9.1f} {misses:8.2%} {cpu:5.2f}"
            )
            if note:
                print(f"    ({note})")


if __name__ == "__main__":
    main()
