"""Benchmark: read a 20 s recording back and compute its metrics (target < 0.5 s, DESIGN §10).

Run: ``.venv/bin/python benchmarks/bench_readback.py [--reps N]``. Prints the distribution of
wall times for reading (RrdReader → sample table) and for the metrics, measured in one run.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from heli_service import config
from heli_service.record.readback import read_run
from heli_service.record.writer import Recorder
from heli_service.run.loop import run_experiment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=15)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "paper.rrd"
        result = run_experiment(config.load(), taps=[Recorder(path, background=False)])
        size_mb = path.stat().st_size / 1e6
        read_s, metrics_s, total_s = [], [], []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            run = read_run(path)
            t1 = time.perf_counter()
            metrics = run.metrics  # recomputed from the samples read back
            t2 = time.perf_counter()
            read_s.append(t1 - t0)
            metrics_s.append(t2 - t1)
            total_s.append(t2 - t0)
        # the numbers read back are the loop's own (time is stored in whole nanoseconds)
        assert math.isclose(metrics["pitch"]["iae"], result.metrics["pitch"]["iae"], rel_tol=1e-9)
    print(
        f"read back a 20 s recording ({len(run.samples)} samples, {size_mb:.1f} MB), {args.reps} reps"
    )
    for name, values in (
        ("read (RrdReader → table)", read_s),
        ("metrics", metrics_s),
        ("total", total_s),
    ):
        ms = sorted(v * 1e3 for v in values)
        print(
            f"  {name:26s} median {statistics.median(ms):7.1f} ms   min {ms[0]:7.1f}   max {ms[-1]:7.1f}"
        )
    median_total = statistics.median(total_s)
    verdict = "PASS" if median_total < 0.5 else "MISS"
    print(
        f"  target total < 500 ms: {median_total * 1e3:.0f} ms median ({verdict}, information only)"
    )
    print(f"  share of reading in the total: {statistics.median(read_s) / median_total:.0%}")


if __name__ == "__main__":
    main()
