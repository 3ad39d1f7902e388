"""Benchmark: what ``heli monitor`` keeps up with, what it costs, and what it costs the rig.

For each control rate (1 and 2 kHz: ``run.rate_hz`` in the service's config), starts ``heli
serve`` on a free loopback port and makes one run of ``--duration`` seconds (default 10) per
way of watching it:

* ``none``: nobody watches (the rig's loop alone);
* ``terminal``: ``heli monitor`` (the terminal view, its output to /dev/null);
* ``rrd``: ``heli monitor --rrd FILE`` (the terminal view and the Rerun recording);
* ``web`` (with ``--web``): ``heli monitor --rrd FILE --view --web`` (and the web viewer's
  server streaming to nobody; its own process is not counted).

Prints per run: samples received by the monitor against the samples the run made, the
monitor's CPU per second of the run (user + system, from ``/proc/<pid>/stat``, from the
run's start to the monitor's exit), and the rig's loop as the service measured it (lateness
p50 / p99 over the whole run from its recording, deadline misses, telemetry put p99), so the rows with and without a monitor show
what watching costs the loop (nothing expected: the state is put with congestion control
DROP and a subscriber never slows it).

Run: ``.venv/bin/python benchmarks/bench_monitor.py [--duration 10] [--web]``.
Information only: the script exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_service import HELI, cmd, free_port, serving

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """User + system CPU of process ``pid`` so far [s]; None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS


def watched_run(folder: Path, rate_hz: int, duration_s: float, how: str) -> dict:
    """One run at ``rate_hz`` watched ``how``; the monitor's counts and CPU, the loop's stats."""
    toml = f"[run]\nrate_hz = {rate_hz}\n[safety]\ndeadline_miss_budget = 1000000000\n"
    with serving(folder, toml) as (endpoint, _):
        monitor = None
        args = [HELI, "monitor", "--connect", endpoint, "--runs", "1", "--timeout", "60"]
        if how in ("rrd", "web"):
            args += ["--rrd", str(folder / f"watched-{rate_hz}-{how}.rrd")]
        if how == "web":
            web, grpc = free_port(), free_port()
            args += ["--view", "--web", "--view-port", str(web), "--view-grpc-port", str(grpc)]
        if how != "none":
            monitor = subprocess.Popen(
                args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
            )
            time.sleep(4.0)  # imported, connected, subscribed
        cpu0 = cpu_s(monitor.pid) if monitor else None
        wall0 = time.monotonic()
        cmd(endpoint, "start", "--duration", str(duration_s))
        cpu1, wall1 = cpu0, wall0
        if monitor is not None:
            while (now := cpu_s(monitor.pid)) is not None and monitor.poll() is None:
                cpu1, wall1 = now, time.monotonic()
                time.sleep(0.05)
            out = monitor.communicate(timeout=60)[0]
        while (status := cmd(endpoint, "status"))["state"] != "idle":
            time.sleep(0.2)
    from heli_service.record.readback import read_run

    last = status["last_run"]
    lateness = read_run(last["recording"]).column("lateness_s")  # the whole run's
    result = {"last": last, "received": None, "cpu_per_s": None, "lateness_s": lateness}
    if monitor is not None:
        got = re.search(r"(\d+) samples received of (\d+) expected", out)
        result["received"] = int(got.group(1)) if got else 0
        result["cpu_per_s"] = (cpu1 - cpu0) / (wall1 - wall0) if wall1 > wall0 else None
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="run length [s]")
    parser.add_argument("--web", action="store_true", help="also watch with --view --web")
    parser.add_argument("--rates", default="1000,2000", help="control rates [Hz]")
    args = parser.parse_args()
    ways = ["none", "terminal", "rrd"] + (["web"] if args.web else [])
    print(
        f"heli monitor benchmark: {args.duration:g} s runs, {os.cpu_count()} CPUs, load avg "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(
        f"  {'rate':>6} {'monitor':>9} {'received':>17} {'monitor CPU':>12}"
        f" {'lateness p50':>13} {'p99':>9} {'misses':>7} {'put p99':>8}"
    )
    for rate in (int(r) for r in args.rates.split(",")):
        for how in ways:
            with tempfile.TemporaryDirectory() as tmp:
                got = watched_run(Path(tmp), rate, args.duration, how)
            last, loop = got["last"], got["last"]["loop"]
            p50, p99 = np.percentile(got["lateness_s"], [50, 99]) * 1e6
            made = last["samples"]
            seen = (
                "–"
                if got["received"] is None
                else f"{got['received']}/{made} ({got['received'] / made:.2%})"
            )
            cpu = "–" if got["cpu_per_s"] is None else f"{got['cpu_per_s']:.1%}"
            print(
                f"  {rate:>4}Hz {how:>9} {seen:>17} {cpu:>12}"
                f" {p50:>10.1f} µs {p99:>6.1f} µs"
                f" {last['deadline_misses']:>7} {loop['put_p99_s'] * 1e6:>5.1f} µs"
            )


if __name__ == "__main__":
    main()
