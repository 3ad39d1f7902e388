"""Benchmark: the serial path over a real pty against `heli emulator`.

Prints (1) the exchange round trip — SET_VOLTAGES sent to its MEASUREMENT received — paced
at 1 kHz, p50/p99/max; (2) a real-time closed-loop run of ``--duration`` seconds (default 60)
on the serial plant, recorded: loop lateness p50/p99/max, deadline misses, retries and
rejected frames, and the CPU time each process (host, emulator, recorder) used per second
of run — none of them may be near a whole core (DESIGN §12: two busy processes on a 2-vCPU
VM get ~100 ms stalls). ``--hog`` runs it all beside ``python3 -c "while True: pass"``;
``--priority N`` (e.g. 50; default 0, normal scheduling) runs the loop with
``run.realtime_priority = N`` and the emulator with ``--priority N``.
Run: ``.venv/bin/python benchmarks/bench_serial.py [--duration 60] [--hog] [--priority 50]``.
Information only: it exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from load import add_load_options, cpu_hog

HELI = str(Path(sys.executable).with_name("heli"))
TICKS = os.sysconf("SC_CLK_TCK")


def emulator(priority: int) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [HELI, "emulator", "--priority", str(priority)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout is not None
    return proc, proc.stdout.readline().strip()


def cpu_s(pid: int) -> float:
    """User + system CPU time [s] a live process has used (from /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def children_cpu_s() -> float:
    """CPU time of the finished (reaped) children: the recorder process, after its run."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def round_trips(port: str, n: int) -> np.ndarray:
    from drivers.serial_daq import SerialDriver
    from heli_service.run.realtime import Pacer

    driver = SerialDriver(port, 1e-3)
    try:
        driver.read()  # configures the device, primes the exchange
        out = np.empty(n)
        pacer = Pacer(1e-3, 50e-6)
        for k in range(n):
            pacer.wait(k)
            sent = time.perf_counter()
            driver.write(0.0, 0.0)
            driver.read()
            out[k] = time.perf_counter() - sent
        return out
    finally:
        driver.close()


def closed_loop(port: str, duration_s: float, priority: int, folder: Path):
    from heli_service import config
    from heli_service.record.writer import Recorder
    from heli_service.run.loop import run_experiment

    cfg = config.load(
        overrides={
            "plant.kind": "serial",
            "plant.serial.port": port,
            "run.duration_s": duration_s,
            "run.realtime_priority": priority,
            "safety.deadline_miss_budget": 10**9,  # measured here, not enforced
        }
    )
    return run_experiment(cfg, taps=[Recorder(folder / "bench.rrd")], notice=print)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="closed-loop run length [s]")
    parser.add_argument("--exchanges", type=int, default=5000)
    add_load_options(parser)
    args = parser.parse_args()
    print(
        f"serial benchmark: {os.cpu_count()} CPUs, "
        f"{'beside a CPU hog' if args.hog else 'no other load'}, "
        f"run.realtime_priority {args.priority}"
    )
    with cpu_hog(args.hog):
        proc, port = emulator(args.priority)
        try:
            trips = round_trips(port, args.exchanges) * 1e6
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(10)
        print(f"serial exchange round trip over a pty at 1 kHz ({args.exchanges} exchanges):")
        print(
            f"  p50 {np.percentile(trips, 50):7.1f} µs   p99 {np.percentile(trips, 99):7.1f} µs"
            f"   max {trips.max():8.1f} µs   over 20 ms (stale): {int((trips > 20e3).sum())}"
        )
        proc, port = emulator(args.priority)
        with tempfile.TemporaryDirectory() as tmp:
            try:
                cpu0 = (own_cpu_s(), cpu_s(proc.pid), children_cpu_s())
                result = closed_loop(port, args.duration, args.priority, Path(tmp))
                cpu1 = (own_cpu_s(), cpu_s(proc.pid), children_cpu_s())
            finally:
                proc.send_signal(signal.SIGTERM)
                proc.wait(10)
    late = result.column("lateness_s") * 1e6
    n = len(result.samples)
    print(
        f"closed loop on the serial plant, {args.duration:g} s at 1 kHz, recorded: "
        f"{result.status}, {n} samples" + (f" ({result.reason})" if result.reason else "")
    )
    print(
        f"  lateness p50 {np.percentile(late, 50):7.1f} µs   p99 {np.percentile(late, 99):7.1f} µs"
        f"   max {late.max():8.1f} µs"
    )
    print(f"  deadline misses {result.deadline_misses} ({result.deadline_misses / max(n, 1):.3%})")
    print(f"  link: {result.driver_stats}")
    per_s = [(b - a) / result.wall_s for a, b in zip(cpu0, cpu1, strict=True)]
    print("  CPU per second of run (1.00 = a whole core):")
    for name, share in zip(("host (loop)", "emulator", "recorder"), per_s, strict=True):
        print(f"    {name:12s} {share:5.2f}")


if __name__ == "__main__":
    main()
