"""Per-sample cost of this tree against another commit, measured side by side in one run.

For refactors: the same simulated paper run (as fast as possible, 20 s at 1 kHz) is timed in
fresh processes, alternating between the working tree and a git worktree of ``--base``, so
that the machine's noise falls on both alike. Prints each version's µs per sample (median,
quartiles, min) and the ratio of medians. Run from the project root::

    .venv/bin/python benchmarks/bench_versions.py --base b4b6e3d
    .venv/bin/python benchmarks/bench_versions.py --base HEAD~5 --rounds 10 --record

The exit status is 0 either way: the figures are information.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Runs inside the measured tree; imports both layouts (modules moved in issue 9).
PROBE = r"""
import json, sys, tempfile, time
from pathlib import Path
from heli_service import config
try:
    from heli_service.run.loop import run_experiment
except ImportError:
    from heli_service.loop import run_experiment
cfg = config.load(overrides={"run.duration_s": float(sys.argv[1]), "recording.enabled": False})
taps = []
if sys.argv[2] == "record":
    try:
        from heli_service.record.writer import Recorder
    except ImportError:
        from heli_service.recording import Recorder
    folder = Path(tempfile.mkdtemp())
    taps = [Recorder(folder / "run.rrd", background=False)]
run_experiment(cfg, taps=taps)  # warm-up: imports, first-call costs
best = []
for _ in range(int(sys.argv[3])):
    if taps:
        taps = [Recorder(folder / f"run{len(best)}.rrd", background=False)]
    start = time.perf_counter()
    result = run_experiment(cfg, taps=taps)
    best.append((time.perf_counter() - start) / len(result.samples))
print(json.dumps(best))
"""


def measure(tree: Path, duration_s: float, record: bool, repeats: int) -> list[float]:
    """µs per sample of ``repeats`` runs in one fresh process importing from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    mode = "record" if record else "plain"
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(duration_s), mode, str(repeats)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    import json

    return [s * 1e6 for s in json.loads(out)]


def describe(values: list[float]) -> str:
    q1, med, q3 = statistics.quantiles(values, n=4) if len(values) > 1 else (values[0],) * 3
    return f"median {med:6.2f}  quartiles {q1:6.2f}–{q3:6.2f}  min {min(values):6.2f}  (n={len(values)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", required=True, help="git revision to compare against")
    parser.add_argument("--rounds", type=int, default=6, help="alternations (default 6)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per process (default 3)")
    parser.add_argument("--duration", type=float, default=20.0, help="run length [s]")
    parser.add_argument("--record", action="store_true", help="with an inline Rerun recording")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(base_tree), args.base],
            cwd=ROOT,
            check=True,
        )
        try:
            results: dict[str, list[float]] = {"base": [], "this": []}
            for round_no in range(args.rounds):
                order = [("base", base_tree), ("this", ROOT)]
                if round_no % 2:
                    order.reverse()  # neither version always runs first
                for name, tree in order:
                    results[name] += measure(tree, args.duration, args.record, args.repeats)
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT, check=False
            )
    what = "with inline recording" if args.record else "no recording"
    print(f"µs per sample, {args.duration:g} s paper run at 1 kHz, {what}")
    print(f"  base {args.base:>10}: {describe(results['base'])}")
    print(f"  this tree  : {describe(results['this'])}")
    ratio = statistics.median(results["this"]) / statistics.median(results["base"])
    print(f"  ratio this/base (medians): {ratio:.3f}")


if __name__ == "__main__":
    main()
