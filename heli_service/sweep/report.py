"""What a sweep shows: the robustness map (PNG) and ``sweep.rrd`` (the map, and the full
signals of each variant's worst scenarios under ``/runs/<label>/`` for the comparison
dashboard)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from heli_service.core.metrics import OUTCOME_RANK, Outcome

if TYPE_CHECKING:
    from heli_service.sweep.schedule import Plan, SweepDir

MAP_FILE = "robustness.png"
RECORDING_FILE = "sweep.rrd"
MAP_ENTITY = "sweep/robustness"  #: where sweep.rrd holds the map image
#: outcome → colour of the map (colour-blind-safe: Okabe-Ito)
OUTCOME_COLORS = {
    Outcome.TRACKED: "#009E73",
    Outcome.DEGRADED: "#E69F00",
    Outcome.LOST: "#D55E00",
    Outcome.INFEASIBLE: "#999999",
    Outcome.UNJUDGED: "#CCCCCC",
}


def _axis_values(values: list[Any]) -> tuple[list[float], list[str] | None]:
    """Numbers stay numbers; anything else is placed by its index among the distinct values."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    names = sorted({str(v) for v in values})
    return [float(names.index(str(v))) for v in values], names


def write_map(
    path: Path, rows: Sequence[dict[str, Any]], keys: Sequence[str], variants: Sequence[str]
) -> Path:
    """The robustness map: the first two varied keys (one: a strip), one panel per variant,
    each point coloured by its outcome (the worst by ``OUTCOME_RANK`` when other keys vary too:
    a cell is infeasible only where no run started), outlined in black when a run there left
    its original funnel (DESIGN §9: the claim's funnel)."""
    # the object API: no pyplot (its import alone was 0.65 s of a sweep's 2 s of drawing)
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from heli_service.sweep.results import breaches

    x_key = keys[0]
    y_key = keys[1] if len(keys) > 1 else None
    xs, x_names = _axis_values([r[x_key] for r in rows])
    ys, y_names = _axis_values([r[y_key] for r in rows]) if y_key else ([0.0] * len(rows), None)
    fig = Figure(figsize=(max(3.2 * len(variants) + 0.6, 6.4), 3.4))  # room for the legend
    axes = fig.subplots(1, len(variants), squeeze=False, sharey=True)
    for ax, variant in zip(axes[0], variants, strict=True):
        cell: dict[tuple[float, float], Outcome] = {}
        breached: set[tuple[float, float]] = set()
        for row, x, y in zip(rows, xs, ys, strict=True):
            if row["variant"] != variant:
                continue
            outcome = Outcome(row["outcome"])
            held = cell.get((x, y))
            if held is None or OUTCOME_RANK[outcome] < OUTCOME_RANK[held]:
                cell[(x, y)] = outcome
            if outcome is not Outcome.INFEASIBLE and breaches(row) > 0:
                breached.add((x, y))
        points = list(cell.items())
        ax.scatter(
            [p[0][0] for p in points],
            [p[0][1] for p in points],
            c=[OUTCOME_COLORS[p[1]] for p in points],
            marker="s",
            s=max(12.0, 2400.0 / max(1, len(points))),
            edgecolors=["black" if p[0] in breached else "none" for p in points],
            linewidths=1.5,
        )
        counts = {o: sum(1 for _, held in points if held is o) for o in Outcome}
        shown = ", ".join(f"{n} {o}" for o, n in counts.items() if n)
        if breached:
            # a line of its own: three panels side by side have no room for both on one
            shown += f"\n{len(breached)} outside the original funnel"
        ax.set_title(f"{variant}\n{shown}", fontsize=9)
        ax.set_xlabel(x_key, fontsize=9)
        if x_names:
            ax.set_xticks(range(len(x_names)), x_names)
        ax.tick_params(labelsize=8)
    axes[0][0].set_ylabel(y_key or "", fontsize=9)
    if y_names:
        axes[0][0].set_yticks(range(len(y_names)), y_names)
    if y_key is None:
        axes[0][0].set_yticks([])
    handles = [
        Line2D([], [], marker="s", linestyle="", color=color, label=str(o))
        for o, color in OUTCOME_COLORS.items()
    ]
    handles.append(
        Line2D(
            [], [], marker="s", linestyle="", color="white", markeredgecolor="black",
            label="outlined: left the original funnel",
        )
    )  # fmt: skip
    # one panel has no room for the legend on one line: two lines under it
    columns = 5 if len(variants) > 1 else 3
    fig.legend(handles=handles, loc="lower center", ncol=columns, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08 if len(variants) > 1 else 0.15, 1, 1))
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=130)
    tmp.replace(path)
    return path


def write_recording(path: Path, map_png: Path, runs: Sequence) -> Path:
    """``sweep.rrd``: ``runs`` (:class:`~heli_service.record.readback.RecordedRun`) as a
    comparison recording, with the robustness map at :data:`MAP_ENTITY` (no runs: the map
    alone, e.g. ``--worst 0``)."""
    import rerun as rr

    from heli_service.record.compare import ComparisonWriter
    from heli_service.record.contract import PARTIAL_SUFFIX
    from heli_service.record.rrd_file import check_writable
    from heli_service.record.stream import close_stream, open_stream

    def add_map(rec: rr.RecordingStream) -> None:
        rec.log(MAP_ENTITY, rr.EncodedImage(path=map_png), static=True)

    if runs:
        return ComparisonWriter(path).write(runs, extra=add_map)
    check_writable(path)
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    rec = open_stream(f"sweep-{path.parent.name}", partial)
    try:
        rec.send_recording_name(f"sweep: {path.parent.name}")
        add_map(rec)
    finally:
        close_stream(rec)
    partial.replace(path)
    return path


def finish_sweep(folder: SweepDir, plan: Plan, worst_count: int) -> dict[str, Any]:
    """Merge the chunks into results.parquet, draw the map, record the ``worst_count`` worst
    runs of each variant again in full: the sweep's summary (what ``heli sweep --json``
    prints)."""
    from heli_service.record.compare import from_result
    from heli_service.sweep.engine import Task, simulate
    from heli_service.sweep.results import RESULTS_FILE, summary, worst, write_table

    jobs = plan.jobs()
    rows, walls = folder.read_chunks([job.index for job in jobs])
    results = write_table(rows, folder.path / RESULTS_FILE)
    figure = write_map(folder.path / MAP_FILE, rows, plan.keys, plan.variants)
    recorded = []
    for variant in plan.variants:
        for rank, row in enumerate(worst(rows, variant, worst_count), start=1):
            task = Task(row["scenario"], variant, tuple(row[key] for key in plan.keys))
            label = f"{variant}-worst{rank}-s{row['scenario']}"
            recorded.append(from_result(simulate(plan.config(task)), label))
    recording = folder.path / RECORDING_FILE
    recording.unlink(missing_ok=True)
    write_recording(recording, figure, recorded)
    return {
        "out": str(folder.path),
        "keys": plan.keys,
        "scenarios": len(plan.scenarios),
        "runs": len(rows),
        "variants": summary(rows, plan.variants, walls),
        "worst": [run.label for run in recorded],
        "files": {"results": str(results), "map": str(figure), "recording": str(recording)},
        "units": {"settled_max_abs_e_rad": "rad", "samples_per_s_per_core": "1/s"},
    }
