"""Benchmark of ``heli sweep`` (DESIGN §10/§11): scenario-samples per second of a sweep on all
cores against one ``heli run`` loop, measured in one run.

Run from the project root::

    .venv/bin/python benchmarks/bench_sweep.py                 # 32 scenarios × ppc, 5 s each
    .venv/bin/python benchmarks/bench_sweep.py --scenarios 256 --duration 20
    .venv/bin/python benchmarks/bench_sweep.py --quick         # smoke run

Prints:

1. one ``heli run`` loop (``run_experiment``: offline, the compiled closed loop a scenario goes through too): loop
   wall time per sample and samples per second, median of a few runs;
2. the sweep of ``--scenarios`` random scenarios (x0 and plant mismatch) on all cores
   (a local process pool, as ``heli sweep`` runs it): scenario-samples per second over the
   whole sweep (worker start-up included) and µs per scenario-sample;
3. the ratio sweep / one loop (how much the cores buy), and the DESIGN §10 target
   (≤ 2 µs per scenario-sample) as PASS/MISS (information only: the exit status is 0 either way).

4. a plain per-sample numpy loop: bench_run.py's straightforward numpy transcription of the
   same law (checked there to give the same v), stepped over a recorded paper run's
   measurements (the law alone, no plant: a lower bound on such a loop's cost).

5. the compiled limit (issue 26.5), per law of ``--laws`` (default ppc,lqr_i), each timed as
   a whole process, side by side: ``benchmarks/sweep_bare.py`` (the same scenarios' closed
   loops in one numba call, ``prange`` over them, nothing else) and ``heli sweep`` of the same
   grid (the CLI as a user runs it: plan, workers, metrics, the table, the map, the worst
   runs' recording); µs per scenario-sample of each, the bare kernel's own, and the ratio
   (the target: ≤ 1.3×). ``--rounds`` alternates them that many times.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_run import NaiveController, naive_inputs, record_input, time_naive

from heli_service import config
from heli_service.schema import Variant
from heli_service.sweep.engine import run_scenario, simulate
from heli_service.sweep.schedule import SweepDir, local_workers, make_plan, run_pending

TARGET_US = 2.0  #: DESIGN §10: a sweep costs ≲ 2 µs per scenario-sample on 2 cores


def one_loop(duration_s: float, reps: int) -> tuple[float, float]:
    """Median wall time per sample [s] of a single run of the paper scenario in this process:
    of its loop alone (``RunResult.wall_s``), and of the whole scenario as a sweep runs it
    (:func:`run_scenario`: config, loop, metrics)."""
    cfg = config.load(overrides={"run.duration_s": duration_s})
    loop, whole = [], []
    for _ in range(reps):
        result = simulate(cfg)
        loop.append(result.wall_s / len(result.samples))
        start = time.perf_counter()
        row = run_scenario(cfg)
        whole.append((time.perf_counter() - start) / row["samples"])
    return statistics.median(loop), statistics.median(whole)


def one_sweep(scenarios: int, duration_s: float, workers: int) -> tuple[int, float, float]:
    """(scenario-samples, wall time [s], Σ of the runs' own wall times [s]) of a random sweep
    of ``scenarios`` on ``workers``."""
    base = config.load(overrides={"run.duration_s": duration_s})
    plan = make_plan(
        base,
        ["x0.yaw=-2:2", "plant.scale.m=0.8:1.2", "plant.scale.Kyy=0.8:1.2"],
        [Variant.PPC],
        random=scenarios,
        seed=0,
        workers=workers,
    )
    with tempfile.TemporaryDirectory() as folder:
        out = SweepDir(Path(folder) / "sweep")
        out.start(plan)
        start = time.perf_counter()
        ran = run_pending(out, plan, workers=workers)
        wall = time.perf_counter() - start
    samples = sum(int(row["samples"]) for done in ran for row in done.rows)
    return samples, wall, sum(w for done in ran for w in done.wall_s)


HERE = Path(__file__).parent
GRID = ("x0.yaw=-2:2", "plant.scale.m=0.8:1.2", "plant.scale.Kyy=0.8:1.2")  #: sweep_bare's


def _timed(argv: list[str]) -> tuple[float, str]:
    started = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv[:3])}… failed: {done.stderr.strip()[-400:]}")
    return wall, done.stdout


def compiled_limit(law: str, scenarios: int, duration_s: float) -> tuple[float, float, float]:
    """(bare process [s], its kernel [s], heli sweep process [s]) per scenario-sample."""
    bare = [sys.executable, str(HERE / "sweep_bare.py"), "--variant", law]
    bare += ["--scenarios", str(scenarios), "--duration", f"{duration_s:g}"]
    wall_bare, printed = _timed(bare)
    figures = json.loads(printed.strip().splitlines()[-1])
    samples = figures["scenario_samples"]
    heli = str(Path(sys.executable).with_name("heli"))
    with tempfile.TemporaryDirectory() as folder:
        argv = [heli, "sweep", "--out", str(Path(folder) / "s"), "--variants", law, "--json"]
        argv += ["--random", str(scenarios), "--seed", "0", "--duration", f"{duration_s:g}"]
        for item in GRID:
            argv += ["--vary", item]
        wall_sweep, printed = _timed(argv)
    swept = json.loads(printed)["variants"][law]["samples"]
    if swept != samples:  # the same scenarios: they must run the same samples
        print(f"  note: heli sweep ran {swept} scenario-samples, the bare loop {samples}")
    return wall_bare / samples, figures["kernel_s"] / samples, wall_sweep / samples


def numpy_loop(samples: int = 2000) -> float:
    """Median wall time per sample [s] of the naive numpy law over a 2 s paper run."""
    cfg = config.load(overrides={"run.duration_s": samples / 1000.0})
    _, meas, refs = record_input(cfg)
    ctrl = NaiveController(cfg.controller_params(), 1.0 / cfg.run.rate_hz)
    times_ns = time_naive(ctrl, naive_inputs(meas, refs, samples), samples, warmup=200)
    return float(statistics.median(times_ns)) * 1e-9


def main() -> None:
    """Measure and print (see the module's docstring)."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=32)
    parser.add_argument("--duration", type=float, default=5.0, help="run length [s]")
    parser.add_argument("--reps", type=int, default=3, help="single runs for the loop figure")
    parser.add_argument("--quick", action="store_true", help="8 scenarios of 1 s, 1 rep")
    parser.add_argument("--laws", default="ppc,lqr_i", help="laws of the compiled-limit part")
    parser.add_argument("--rounds", type=int, default=2, help="compiled-limit rounds per law")
    args = parser.parse_args()
    if args.quick:
        args.scenarios, args.duration, args.reps = 8, 1.0, 1
    workers = local_workers()
    load = os.getloadavg()[0]
    loop_s, whole_s = one_loop(args.duration, args.reps)
    samples, wall, busy = one_sweep(args.scenarios, args.duration, workers)
    sweep_s = wall / samples
    print(
        f"engine: heli_service.sweep.engine.simulate (run.loop.simulate: the compiled closed loop); {workers} cores; "
        f"load average {load:.2f} at the start"
    )
    print(f"one heli run loop      : {loop_s * 1e6:8.2f} µs/sample  {1 / loop_s:12,.0f} samples/s")
    print(
        f"one scenario (+metrics): {whole_s * 1e6:8.2f} µs/sample  {1 / whole_s:12,.0f} samples/s"
    )
    print(
        f"in the sweep, per run  : {busy / samples * 1e6:8.2f} µs/sample (the runs' own wall time)"
    )
    print(
        f"sweep, {args.scenarios} scenarios × {args.duration:g} s on {workers} workers: "
        f"{sweep_s * 1e6:8.2f} µs/scenario-sample  {1 / sweep_s:12,.0f} scenario-samples/s "
        f"({wall:.1f} s, start-up included)"
    )
    print(
        f"sweep / one loop       : {loop_s / sweep_s:8.2f} ×  (sweep / one scenario: {whole_s / sweep_s:.2f} ×)"
    )
    numpy_s = numpy_loop()
    print(
        f"plain numpy per-sample loop (the law alone): {numpy_s * 1e6:8.2f} µs/sample  "
        f"{1 / numpy_s:12,.0f} samples/s; the sweep is {numpy_s / sweep_s:,.0f} × faster"
    )
    verdict = "PASS" if sweep_s * 1e6 <= TARGET_US else "MISS"
    print(f"target ≤ {TARGET_US:g} µs per scenario-sample: {verdict} ({sweep_s * 1e6:.2f} µs)")
    for law in args.laws.split(","):
        print(
            f"compiled limit, {law}, {args.scenarios} scenarios × {args.duration:g} s (whole processes):"
        )
        ratios = []
        for _ in range(args.rounds):
            bare_s, kernel_s, heli_s = compiled_limit(law, args.scenarios, args.duration)
            ratios.append(heli_s / bare_s)
            print(
                f"  bare prange loop {bare_s * 1e6:6.2f} µs (its kernel {kernel_s * 1e6:5.2f})"
                f"   heli sweep {heli_s * 1e6:6.2f} µs   ratio {heli_s / bare_s:5.2f} ×"
            )
        print(f"  ratio median {statistics.median(ratios):.2f} × (target ≤ 1.3 ×)")


if __name__ == "__main__":
    main()
