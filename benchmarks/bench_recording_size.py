"""Benchmark: the bytes a recording takes per sample and per scalar (issue 27.5), and what
Rerun's chunking and compression, or another layout of the same numbers, would make of it.

Run: ``.venv/bin/python benchmarks/bench_recording_size.py [--duration 20]``. Records one
paper run as ``heli run`` does (the entity contract, DESIGN §6), then measures, side by side:

1. the file as written;
2. the same file through ``rerun rrd optimize`` with each of its profiles and with chunks of
   up to a million rows (Rerun's column chunking: what compaction can still gain);
3. the same numbers (every sample, float64, read back from the file) written again in other
   layouts: one entity per contract group (a rewrite, the control of this part), one wide
   entity holding every column (what the live view streams), and that wide entity on the
   ``time`` timeline only.

Every rewrite is read back and compared with the original bit for bit (a layout that lost a
sample or its precision would say so). Prints bytes per sample (a row of every signal) and per
scalar, and each layout's ratio to the file as written. Rerun 0.41 compresses every chunk with
LZ4 and offers no other codec, so compression has no setting to try.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from heli_service import config
from heli_service.record.contract import STEP_TIMELINE, TIME_TIMELINE
from heli_service.record.writer import Recorder
from heli_service.run.loop import run_experiment

SCALARS = "Scalars:scalars"


def series(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every entity with scalars on the ``time`` timeline: (time [ns], step, values (n, k))."""
    found: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for chunk in RrdReader(path).stream().filter(has_timeline=TIME_TIMELINE, components=SCALARS):
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if SCALARS not in names:
            continue
        time_ns = batch.column(TIME_TIMELINE).cast("int64").to_numpy()
        step = (
            batch.column(STEP_TIMELINE).to_numpy()
            if STEP_TIMELINE in names
            else np.zeros(len(time_ns), dtype=np.int64)
        )
        lists = batch.column(SCALARS)
        width = len(lists[0])
        values = lists.flatten().to_numpy().reshape(-1, width)
        found.setdefault(str(chunk.entity_path), []).append((time_ns, step, values))
    return {
        entity: tuple(np.concatenate(parts) for parts in zip(*pieces, strict=True))  # type: ignore[misc]
        for entity, pieces in found.items()
    }


def write(path: Path, layout: dict[str, tuple[np.ndarray, np.ndarray | None, np.ndarray]]) -> None:
    """One recording of ``layout``: entity → (time [ns], step or None, values (n, k))."""
    rec = rr.RecordingStream("heli_2dof", recording_id="size-bench")
    rec.save(str(path))
    for entity, (time_ns, step, values) in layout.items():
        indexes = [rr.TimeColumn(TIME_TIMELINE, duration=time_ns.astype("timedelta64[ns]"))]
        if step is not None:
            indexes.append(rr.TimeColumn(STEP_TIMELINE, sequence=step))
        n, width = values.shape
        rec.send_columns(
            entity,
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=values.reshape(-1)).partition([width] * n),
        )
    rec.flush()
    rec.disconnect()


def same_numbers(original: dict, path: Path, wide: list[str] | None) -> bool:
    """Whether ``path`` holds every value of ``original`` bit for bit (``wide``: the entities
    in the order their columns were joined into one)."""
    back = series(path)
    if wide is None:
        return all(
            np.array_equal(back[e][0], original[e][0])
            and np.array_equal(back[e][2].view(np.int64), original[e][2].view(np.int64))
            for e in original
        )
    ((time_ns, _, values),) = back.values()
    joined = np.column_stack([original[e][2] for e in wide])
    first = original[wide[0]][0]
    return np.array_equal(time_ns, first) and np.array_equal(
        values.view(np.int64), joined.view(np.int64)
    )


def optimized(path: Path, out: Path, *options: str) -> int:
    """Size [B] of ``path`` through ``rerun rrd optimize`` with ``options``."""
    rerun = Path(sys.executable).with_name("rerun")
    subprocess.run(
        [str(rerun), "rrd", "optimize", *options, str(path), "-o", str(out)],
        check=True,
        capture_output=True,
    )
    return out.stat().st_size


def main() -> None:
    """Record, measure and print (see the module's docstring)."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="run length [s]")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = folder / "run.rrd"
        cfg = config.load(overrides={"run.duration_s": args.duration})
        result = run_experiment(cfg, taps=[Recorder(path, background=False)])
        samples = len(result.samples)
        original = series(path)
        scalars = sum(values.shape[1] for _, _, values in original.values())
        base = path.stat().st_size
        print(
            f"a {args.duration:g} s paper run: {samples} samples, {len(original)} entities, "
            f"{scalars} scalars per sample ({samples * scalars * 8 / 1e6:.1f} MB of float64)"
        )
        rows: list[tuple[str, int, str]] = [("as written (the entity contract)", base, "")]
        for label, options in (
            ("rrd optimize, profile object-store", ("--profile", "object-store")),
            ("rrd optimize, profile live", ("--profile", "live")),
            ("rrd optimize, chunks ≤ 1e6 rows", ("--max-rows", "1000000", "--max-size", "1GiB")),
        ):
            rows.append((label, optimized(path, folder / "opt.rrd", *options), "(Rerun's)"))
        order = list(original)
        per_entity = {e: original[e] for e in order}
        wide_values = np.column_stack([original[e][2] for e in order])
        time_ns, step = original[order[0]][0], original[order[0]][1]
        for label, layout, wide in (
            ("rewritten, one entity per group", per_entity, None),
            ("one wide entity, time and step", {"/all": (time_ns, step, wide_values)}, order),
            ("one wide entity, time only", {"/all": (time_ns, None, wide_values)}, order),
        ):
            out = folder / "layout.rrd"
            write(out, layout)  # type: ignore[arg-type]
            lossless = same_numbers(original, out, wide)
            rows.append((label, out.stat().st_size, "lossless" if lossless else "LOST NUMBERS"))
        print(f"  {'layout':40s} {'MB':>7s} {'B/sample':>9s} {'B/scalar':>9s} {'ratio':>6s}")
        for label, size, said in rows:
            print(
                f"  {label:40s} {size / 1e6:7.2f} {size / samples:9.0f} "
                f"{size / (samples * scalars):9.2f} {size / base:6.2f}  {said}"
            )
        print(
            "  per row and entity Rerun stores a 16 B row id, 8 B per timeline and a 4 B list "
            "offset beside the 8 B per scalar; LZ4 is the only codec"
        )


if __name__ == "__main__":
    main()
