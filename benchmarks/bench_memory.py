"""Benchmark: the memory of ``heli serve`` over consecutive recorded real-time runs.

Starts ``heli serve`` on a free loopback port and sends it ``--runs`` (default 20) starts of
``--duration`` seconds (a list is taken in turn: by default 30 s and 5 s) at 1 kHz, one after
the other, each recorded (the service's normal path), through ``heli cmd`` in other processes.
After each run it prints the service's resident memory (``VmRSS`` of ``/proc/<pid>/status``)
and its peak so far (``VmHWM``), and the largest RSS seen of the run's own process and of
its recorder process (the service's child and grandchild, sampled while they run). Then the slope of the service's RSS over the last half
of the runs [MB per run] and a verdict line. A leak grows with every run; a bounded cost stops
growing after the first few. Runs of different lengths in turn are what showed glibc keeping
freed sample tables (20 runs of 5 s alone stayed flat at ~131 MB before and after the fix).

Run: ``.venv/bin/python benchmarks/bench_memory.py [--runs 20] [--duration 30,5]``; extra
``--env NAME=VALUE`` go to the service's environment (e.g. ``MALLOC_ARENA_MAX=2``).
Information only: the script exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from bench_service import cmd, serving

FLAT_MB_PER_RUN = 0.5  #: a slope below this over the last half reads "flat"


def status_kb(pid: int) -> dict[str, int]:
    """``VmRSS`` and ``VmHWM`` of ``pid`` [kB] (empty if it is gone)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return {}
    fields = (line.split(":", 1) for line in lines)
    return {k: int(v.split()[0]) for k, v in fields if k in ("VmRSS", "VmHWM")}


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (the runs' processes of the service, the recorder of a
    run's process)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return found


class ChildrenWatch:
    """The largest RSS of any child and of any grandchild of ``pid`` [kB], sampled every
    ``every_s`` on a thread."""

    def __init__(self, pid: int, every_s: float = 0.1) -> None:
        self.pid, self.every_s = pid, every_s
        self.peak_kb = [0, 0]  # children, grandchildren
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        while not self._stop.wait(self.every_s):
            for child in children(self.pid):
                self.peak_kb[0] = max(self.peak_kb[0], status_kb(child).get("VmRSS", 0))
                for grandchild in children(child):
                    rss = status_kb(grandchild).get("VmRSS", 0)
                    self.peak_kb[1] = max(self.peak_kb[1], rss)

    def take(self) -> tuple[int, int]:
        """The peaks since the last call (children, grandchildren), and start over."""
        peaks, self.peak_kb = tuple(self.peak_kb), [0, 0]
        return peaks[0], peaks[1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def one_run(endpoint: str, duration_s: float) -> dict:
    """Start a run, wait until the service is idle again; the last run's status."""
    cmd(endpoint, "start", "--duration", str(duration_s))
    time.sleep(duration_s)
    while (status := cmd(endpoint, "status"))["state"] != "idle":
        time.sleep(0.2)
    return status["last_run"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="consecutive runs")
    parser.add_argument(
        "--duration",
        type=lambda text: [float(x) for x in text.split(",")],
        default=[30.0, 5.0],
        help="length of each run [s]; a list is taken in turn (default 30,5)",
    )
    parser.add_argument(
        "--env", action="append", default=[], help="NAME=VALUE for the service's environment"
    )
    args = parser.parse_args()
    env = dict(os.environ)
    env.update(item.split("=", 1) for item in args.env)
    print(
        f"heli serve memory benchmark: {args.runs} recorded runs of"
        f" {' / '.join(f'{d:g}' for d in args.duration)} s at 1 kHz,"
        f" {os.cpu_count()} CPUs, load avg {', '.join(f'{x:.2f}' for x in os.getloadavg())}"
        + (f", service env {' '.join(args.env)}" if args.env else "")
    )
    with tempfile.TemporaryDirectory() as tmp, serving(Path(tmp), env=env) as (endpoint, serve):
        cmd(endpoint, "status")
        idle = status_kb(serve.pid)
        print(f"  idle (one status answered): RSS {idle['VmRSS'] / 1024:6.1f} MB")
        print(
            "  run  length  status     samples  misses  service RSS   HWM [MB]"
            "  run process peak  recorder peak [MB]"
        )
        watch = ChildrenWatch(serve.pid)
        rss_mb: list[float] = []
        for n in range(1, args.runs + 1):
            duration_s = args.duration[(n - 1) % len(args.duration)]
            last = one_run(endpoint, duration_s)
            time.sleep(0.2)
            mem = status_kb(serve.pid)
            rss_mb.append(mem["VmRSS"] / 1024)
            run_kb, recorder_kb = watch.take()
            print(
                f"  {n:3d}  {duration_s:5g} s {last['status']:9s} {last['samples']:8d} "
                f"{last['deadline_misses']:7d}  {rss_mb[-1]:11.1f} {mem['VmHWM'] / 1024:10.1f}"
                f"  {run_kb / 1024:16.1f}  {recorder_kb / 1024:18.1f}",
                flush=True,
            )
        watch.close()
    half = rss_mb[len(rss_mb) // 2 :]
    slope = float(np.polyfit(np.arange(len(half)), half, 1)[0]) if len(half) > 1 else 0.0
    print(
        f"  service RSS: idle {idle['VmRSS'] / 1024:.1f} MB, after run 1 {rss_mb[0]:.1f} MB,"
        f" after run {len(rss_mb)} {rss_mb[-1]:.1f} MB, max {max(rss_mb):.1f} MB"
    )
    print(f"  slope over the last {len(half)} runs: {slope:+.2f} MB per run")
    verdict = "flat" if abs(slope) < FLAT_MB_PER_RUN else "GROWING"
    print(f"  verdict (information only): {verdict} (|slope| < {FLAT_MB_PER_RUN} MB/run is flat)")


if __name__ == "__main__":
    main()
