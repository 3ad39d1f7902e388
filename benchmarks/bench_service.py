"""Benchmark: a real-time run of ``heli serve`` publishing and recording, watched from outside.

Starts ``heli serve`` on a free loopback port, a subscriber (``heli monitor --json``) in
another process, then one run of ``--duration`` seconds (default 60) at 1 kHz. Prints, from
the run's own recording and the subscriber's count:

* loop lateness p50 / p99 / max and deadline misses (targets: p99 ≤ 200 µs, misses ≤ 0.1 %);
* the cost of a telemetry put, p50 / p99 (target ≲ 50 µs p99), as the service measured it;
* samples received by the subscriber against samples published (target: all).

The run keeps the default deadline-miss budget (so "completed" means it held); ``--no-budget``
lifts it to measure a run that would trip. ``--hog`` runs everything beside
``python3 -c "while True: pass"``; ``--priority N`` asks for ``run.realtime_priority = N``.

Run: ``.venv/bin/python benchmarks/bench_service.py [--duration 60] [--hog] [--priority 50]``.
Information only: the script exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from load import add_load_options, cpu_hog

HELI = str(Path(sys.executable).with_name("heli"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cmd(endpoint: str, op: str, *args: str) -> dict:
    done = subprocess.run(
        [HELI, "cmd", op, "--connect", endpoint, *args], capture_output=True, text=True, timeout=60
    )
    if done.returncode != 0:
        raise SystemExit(f"heli cmd {op} failed: {done.stderr.strip()}")
    return json.loads(done.stdout)


@contextmanager
def serving(
    folder: Path, service_toml: str = "", env: dict[str, str] | None = None
) -> Iterator[tuple[str, subprocess.Popen]]:
    """``heli serve`` on a free loopback port, configured by ``service_toml`` (a remote start
    may not set the priority nor lift the budget), recording under ``folder``; yields its
    endpoint and process, and stops it with SIGTERM."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service_cfg = folder / "service.toml"
    service_cfg.write_text(service_toml)
    serve = subprocess.Popen(
        [HELI, "serve", "--listen", endpoint, "--recordings", str(folder / "recordings")]
        + ["--config", str(service_cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    assert serve.stdout is not None
    try:
        assert serve.stdout.readline().startswith("heli serve:")
        # its log lines, read so that a full pipe never blocks it
        threading.Thread(target=serve.stdout.read, daemon=True).start()
        yield endpoint, serve
    finally:
        serve.send_signal(signal.SIGTERM)
        serve.wait(30)


def service_run(duration_s: float, folder: Path, service_toml: str) -> dict:
    """One run of ``heli serve`` configured by ``service_toml``, watched by a monitor."""
    with serving(folder, service_toml) as (endpoint, _):
        total = round(duration_s * 1000)
        monitor = subprocess.Popen(
            [
                HELI,
                "monitor",
                "--connect",
                endpoint,
                "--json",
                "--count",
                str(total),
                "--timeout",
                "10",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert monitor.stderr.readline().startswith("monitor: subscribed")
        started = cmd(endpoint, "start", "--duration", str(duration_s))
        received = sum(1 for _ in monitor.stdout)
        monitor.wait(30)
        while (status := cmd(endpoint, "status"))["state"] != "idle":
            time.sleep(0.2)
        return {"started": started, "status": status, "received": received}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="run length [s]")
    add_load_options(parser)
    parser.add_argument("--no-budget", action="store_true", help="lift the deadline-miss budget")
    args = parser.parse_args()
    from heli_service.record.readback import read_run

    service_toml = f"[run]\nrealtime_priority = {args.priority}\n"
    if args.no_budget:
        service_toml += "[safety]\ndeadline_miss_budget = 1000000000\n"
    print(
        f"heli serve benchmark: {args.duration:g} s at 1 kHz, {os.cpu_count()} CPUs, "
        f"load avg {', '.join(f'{x:.2f}' for x in os.getloadavg())}, "
        f"{'beside a CPU hog' if args.hog else 'no other load'}, service config {service_toml.strip().replace(chr(10), ' ')!r}"
    )
    with cpu_hog(args.hog), tempfile.TemporaryDirectory() as tmp:
        out = service_run(args.duration, Path(tmp), service_toml)
        last = out["status"]["last_run"]
        run = read_run(last["recording"])
    lateness_us = run.column("lateness_s") * 1e6
    compute_us = run.column("compute_s") * 1e6
    n = len(run.samples)
    misses = last["deadline_misses"]
    p50, p99, p999 = np.percentile(lateness_us, [50, 99, 99.9])
    print(
        f"  run {last['run_id']}: {last['status']}, {n} samples"
        + (f" ({last['reason']})" if last["reason"] else "")
    )
    print(
        f"  loop lateness   p50 {p50:7.1f} µs   p99 {p99:7.1f} µs   p99.9 {p999:7.1f} µs   max {lateness_us.max():8.1f} µs"
    )
    print(
        f"  compute         p50 {np.percentile(compute_us, 50):7.1f} µs   p99 {np.percentile(compute_us, 99):7.1f} µs"
    )
    print(f"  deadline misses {misses} ({misses / n:.3%})")
    print(
        f"  subscriber (other process) received {out['received']} of {n} ({out['received'] / n:.2%})"
    )
    loop = last["loop"]
    c50, c99 = loop["put_p50_s"] * 1e6, loop["put_p99_s"] * 1e6
    print(
        f"  telemetry put   p50 {c50:7.1f} µs   p99 {c99:7.1f} µs   max {loop['put_max_s'] * 1e6:8.1f} µs"
        " (as the service measured it)"
    )
    print("  targets (information only):")
    for name, ok in (
        ("p99 lateness ≤ 200 µs", p99 <= 200),
        ("deadline misses ≤ 0.1 %", misses <= 0.001 * n),
        ("every sample received", out["received"] == n),
        ("put p99 ≲ 50 µs", c99 <= 50),
    ):
        print(f"    {name:26s} {'PASS' if ok else 'MISS'}")


if __name__ == "__main__":
    main()
