"""Benchmark: a burst of maximum-size request bodies during a 1 kHz ``heli serve`` run.

Starts ``heli serve`` on a free loopback port (its own config: the deadline-miss budget lifted
so a run that misses is measured, not tripped), then ``--pairs`` pairs of real-time runs of
the same length, side by side: one quiet, one with a burst fired from this process (another
process than the service) half-way through:

* ``--reference`` ``cmd/reference`` queries, each the largest valid ``steps`` reference
  (``MAX_MOVES`` moves) padded to exactly ``service.max_body_bytes``;
* ``--status`` ``cmd/status`` queries with a body of exactly the limit;
* ``--oversized`` queries one byte over the limit and ``--huge`` of 1 MiB, refused unread.

All of a burst's queries are in flight at once. The sender stands in for a remote operator:
on a rig its work is done by another computer, here it shares the 2 cores with the service, so
it runs at ``--sender-nice`` 19 (every thread of this process) and what is measured is what the
service does with the bodies; ``--sender-nice 0`` measures the sender's CPU competing too. Prints, for each run, its deadline misses
(lateness + compute over the period) over the whole run and within the burst's window (the
same window of the quiet run), the worst lateness in that window, and how the burst was
answered (ok / refused, how long it took); then the sums over the pairs, and the background:
the quiet runs' miss rate over their whole length, times the windows' length.

Run: ``.venv/bin/python benchmarks/bench_bodies.py [--duration 10] [--hog] [--priority 50]``.
Information only: the script exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh
from bench_service import cmd, serving
from load import add_load_options, cpu_hog

from heli_service.config import MAX_MOVES, ServiceConfig

LIMIT = ServiceConfig().max_body_bytes
RIG = "rig1"


def steps_body(limit: int) -> bytes:
    """The largest valid ``steps`` reference (MAX_MOVES moves, within the envelope), padded
    to exactly ``limit`` bytes."""
    moves = range(MAX_MOVES)
    ref = {
        "kind": "steps",
        "times_s": [0.1 + 0.0123456789 * i for i in moves],
        "pitch": [0.1 + 1e-9 * i for i in moves],
        "yaw": [0.2 + 1e-9 * i for i in moves],
    }
    body = json.dumps(ref).encode()
    return body + b" " * (limit - len(body))


def status_body(limit: int) -> bytes:
    head = b'{"pad": "'
    return head + b"x" * (limit - len(head) - 2) + b'"}'


def session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def renice_self(nice: int) -> None:
    """Every thread of this process (Zenoh's included) at ``nice``: Linux nice is per thread."""
    for tid in os.listdir("/proc/self/task"):
        os.setpriority(os.PRIO_PROCESS, int(tid), nice)


def status(s: zenoh.Session) -> dict:
    for reply in s.get(f"heli/{RIG}/cmd/status", timeout=10):
        return json.loads(reply.ok.payload.to_string())
    raise SystemExit("status: no reply")


def burst(s: zenoh.Session, args: argparse.Namespace) -> dict:
    """Fire every query at once, then collect the replies: counts and wall time."""
    plan = (
        [("reference", steps_body(LIMIT))] * args.reference
        + [("status", status_body(LIMIT))] * args.status
        + [("status", b" " * (LIMIT + 1))] * args.oversized
        + [("reference", b" " * (1 << 20))] * args.huge
    )
    began = time.monotonic()
    pending = [s.get(f"heli/{RIG}/cmd/{op}", payload=payload, timeout=30) for op, payload in plan]
    ok = refused = silent = 0
    errors: set[str] = set()
    for replies in pending:
        got = False
        for reply in replies:
            got = True
            if reply.ok is not None:
                ok += 1
            else:
                refused += 1
                errors.add(json.loads(reply.err.payload.to_string())["error"].split(" bytes")[0])
        silent += not got
    return {
        "sent": len(plan),
        "ok": ok,
        "refused": refused,
        "silent": silent,
        "wall_s": time.monotonic() - began,
        "bytes": sum(len(p) for _, p in plan),
    }


def one_run(endpoint: str, s: zenoh.Session, args: argparse.Namespace, fire: bool) -> dict:
    """A run of ``--duration`` s; with ``fire``, the burst at half-way. Run times of the burst."""
    cmd(endpoint, "start", "--duration", str(args.duration))
    half = args.duration / 2
    while (now := status(s)).get("elapsed_s", 0.0) < half:
        time.sleep(0.05)
    window = [now["elapsed_s"], now["elapsed_s"]]
    fired = burst(s, args) if fire else None
    window[1] = status(s).get("elapsed_s", window[0])
    while (last := status(s))["state"] != "idle":
        time.sleep(0.2)
    return {"last": last["last_run"], "window": window, "burst": fired}


def misses_in(run, t0: float, t1: float, period: float) -> tuple[list[str], int, float, float]:
    """Deadline misses within [t0, t1] s (each: its time, lateness + compute), and there the
    samples that used over half the period, the worst lateness and compute [µs]."""
    t = run.column("time_s")
    late = run.column("lateness_s")
    compute = run.column("compute_s")
    inside = (t >= t0) & (t <= t1)
    missed = inside & (late + compute > period)
    details = [
        f"{t[i]:.3f} s ({late[i] * 1e6:.0f} + {compute[i] * 1e6:.0f} µs)"
        for i in np.flatnonzero(missed)
    ]
    near = int((inside & (late + compute > period / 2)).sum())
    return details, near, float(late[inside].max() * 1e6), float(compute[inside].max() * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="length of each run [s]")
    parser.add_argument("--reference", type=int, default=200, help="max-size reference queries")
    parser.add_argument("--status", type=int, default=200, help="max-size status queries")
    parser.add_argument("--oversized", type=int, default=50, help="queries 1 byte over the limit")
    parser.add_argument("--huge", type=int, default=10, help="1 MiB queries")
    parser.add_argument("--pairs", type=int, default=2, help="quiet/burst pairs, alternating")
    parser.add_argument(
        "--sender-nice", type=int, default=19, help="nice of this (sending) process, 0-19"
    )
    add_load_options(parser)
    args = parser.parse_args()
    from heli_service.record.readback import read_run

    print(
        f"heli serve body-burst benchmark: {args.pairs} × (quiet, burst) runs of {args.duration:g} s at 1 kHz, "
        f"{os.cpu_count()} CPUs, load avg {', '.join(f'{x:.2f}' for x in os.getloadavg())}, "
        f"{'beside a CPU hog' if args.hog else 'no other load'}, body limit {LIMIT} B; burst: "
        f"{args.reference} reference + {args.status} status of {LIMIT} B, {args.oversized} of "
        f"{LIMIT + 1} B, {args.huge} of 1 MiB; sender at nice {args.sender_nice}"
    )
    with cpu_hog(args.hog), tempfile.TemporaryDirectory() as tmp:
        service_toml = (
            "[safety]\ndeadline_miss_budget = 1000000000\n"
            f"[run]\nrealtime_priority = {args.priority}\n"
        )
        with serving(Path(tmp), service_toml) as (endpoint, _), session(endpoint) as s:
            renice_self(args.sender_nice)  # after the service started: it must not inherit it
            pairs = [
                (one_run(endpoint, s, args, False), one_run(endpoint, s, args, True))
                for _ in range(args.pairs)
            ]
        in_window: dict[str, list[int]] = {"quiet": [], "burst": []}
        near_window: dict[str, list[int]] = {"quiet": [], "burst": []}
        quiet_misses, quiet_s, windows_s = 0, 0.0, 0.0
        for i, (quiet, loud) in enumerate(pairs, 1):
            window = loud["window"]
            t0, t1 = window[0] - 0.05, window[1] + 0.05  # the burst's, and the same when quiet
            for name, out in (("quiet", quiet), ("burst", loud)):
                last = out["last"]
                run = read_run(last["recording"])
                n = len(run.samples)
                missed, near, worst, compute = misses_in(run, t0, t1, 1.0 / run.config.run.rate_hz)
                inside = len(missed)
                in_window[name].append(inside)
                near_window[name].append(near)
                if name == "quiet":
                    quiet_misses += last["deadline_misses"]
                    quiet_s += n / run.config.run.rate_hz
                    windows_s += t1 - t0
                late = run.column("lateness_s") * 1e6
                print(
                    f"  pair {i} {name}: {last['status']}, {n} samples, deadline misses "
                    f"{last['deadline_misses']} ({last['deadline_misses'] / n:.2%}); in "
                    f"[{t0:.2f}, {t1:.2f}] s: {inside} misses, {near} over half a period, lateness max {worst:.0f} µs, compute max "
                    f"{compute:.0f} µs; "
                    f"run lateness p99 {np.percentile(late, 99):.0f} µs, max {late.max():.0f} µs"
                    + (f"; missed at {', '.join(missed)}" if missed else "")
                )
            fired = loud["burst"]
            print(
                f"  pair {i} burst: {fired['sent']} queries, {fired['bytes'] / 2**20:.1f} MiB, "
                f"answered in {fired['wall_s'] * 1e3:.0f} ms: {fired['ok']} ok, "
                f"{fired['refused']} refused, {fired['silent']} unanswered"
            )
        quiet_sum, burst_sum = sum(in_window["quiet"]), sum(in_window["burst"])
        print(
            f"misses within the burst's window, summed over {args.pairs} pairs: quiet {quiet_sum} "
            f"{in_window['quiet']}, burst {burst_sum} {in_window['burst']}: "
            f"{burst_sum - quiet_sum:+d} with the burst; samples over half a period there: quiet "
            f"{sum(near_window['quiet'])} {near_window['quiet']}, burst {sum(near_window['burst'])} "
            f"{near_window['burst']}"
        )
        # the background: what the quiet runs miss anywhere, at the windows' length (a burst
        # window's count within it is no evidence of the burst)
        rate = quiet_misses / quiet_s if quiet_s else 0.0
        print(
            f"background: the quiet runs missed {quiet_misses} in {quiet_s:.0f} s "
            f"({rate:.2f}/s), {rate * windows_s:.1f} expected in windows of {windows_s:.1f} s "
            f"in all, against {burst_sum} in the burst windows"
        )


if __name__ == "__main__":
    main()
