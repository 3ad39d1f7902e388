"""``heli view``, ``compare``, ``report``, ``export``: recordings opened in the viewer,
compared, reported, exported.

The command bodies only; :mod:`heli_service.cli.app` registers them. Errors are
:class:`HeliError` (one line, exit 2, printed by :func:`heli_service.cli.app.main`); a web
server that dies while serving is reported here as one ``error:`` line with exit code 1.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from heli_service import config as config_mod
from heli_service.cli.common import (
    EXIT_RUN_FAILED,
    ConfigOpt,
    DurationOpt,
    JsonOpt,
    LawOpt,
    RateOpt,
    SeedOpt,
    SetOpt,
    X0Opt,
    experiment_config,
    fmt,
    laws_with,
    metrics_table,
    out,
    say_error,
    say_warning,
)
from heli_service.cli.run import execute, finish
from heli_service.core.metrics import METRIC_UNITS
from heli_service.core.model import AXES
from heli_service.errors import ConfigError
from heli_service.record.export import ExportFormat
from heli_service.record.figure import FigureSize
from heli_service.record.viewer import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, open_native, serve_web
from heli_service.run.result import RunSummary
from heli_service.schema import Status, Variant, parse_variants

if TYPE_CHECKING:  # the record modules load rerun and matplotlib: only when a command needs them
    from heli_service.record.compare import ComparisonWriter
    from heli_service.record.readback import RecordedRun

#: How often the wait for Ctrl-C / SIGTERM also checks that the server is alive [s].
POLL_S = 0.2


def view(
    files: Annotated[
        list[Path],
        typer.Argument(help="One or more .rrd recordings.", metavar="FILES...", show_default=False),
    ],
    web: Annotated[
        bool,
        typer.Option(
            "--web", help="Serve the web viewer on 127.0.0.1 instead of opening a window."
        ),
    ] = False,
    port: Annotated[
        int, typer.Option("--port", help="Web viewer HTTP port (with --web).")
    ] = DEFAULT_WEB_PORT,
    grpc_port: Annotated[
        int, typer.Option("--grpc-port", help="Port the recordings are served on (with --web).")
    ] = DEFAULT_GRPC_PORT,
) -> None:
    """Open recordings in the Rerun viewer; with --web, serve them to a browser until Ctrl-C.

    \b
    Examples:
      heli view recordings/*.rrd
      heli view --web recordings/run.rrd        # in a browser, headless machines too
    """
    if not web:
        code = open_native(files)
        if code:
            raise typer.Exit(code)
        return

    stop = threading.Event()

    def handle(_signum: int, _frame: object) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with serve_web(files, web_port=port, grpc_port=grpc_port) as viewer:
            print(f"web viewer: {viewer.url}", flush=True)
            print("Ctrl-C to stop", file=sys.stderr, flush=True)
            while not stop.wait(POLL_S):
                if not viewer.running():
                    print(
                        f"error: the web viewer stopped (rerun exit code "
                        f"{viewer.process.returncode}): {viewer.last_line()}",
                        file=sys.stderr,
                        flush=True,
                    )
                    raise typer.Exit(1)
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


#: the metrics a many-run report shows per axis, and their short headers (heli report
#: --json has them all)
RUNS_TABLE_METRICS = {
    "max_abs_e_settled": "max|e|",
    "rms_e_settled": "rms e",
    "settling_time_s": "t_settle",
    "energy": "energy",
}


def runs_table(document: dict[str, Any], status: dict[str, str], title: str) -> Table:
    """Many runs, one row each: how it ended, its outcome, and :data:`RUNS_TABLE_METRICS`
    per axis (the columns do not grow with the runs; ``--json`` has every metric)."""
    from rich.markup import escape

    from heli_service.core.metrics import METRIC_UNITS

    table = Table(
        title=title,
        title_justify="left",
        caption="max|e|, rms e: after run.settle_s; t_settle: settling_time_s (heli report"
        " --json: every metric)",
        caption_justify="left",
    )
    table.add_column("run")
    table.add_column("ended")
    table.add_column("outcome")
    for axis in AXES:
        for name, short in RUNS_TABLE_METRICS.items():
            symbol = "θ" if axis == "pitch" else "φ"
            unit = escape(f"[{METRIC_UNITS.get(name, '')}]")  # a unit, not a markup tag
            table.add_column(f"{symbol} {short} {unit}", justify="right")
    outcomes = document.get("outcome", {})
    for label, metrics in document["runs"].items():
        cells = [
            fmt(metrics.get(axis, {}).get(name)) for axis in AXES for name in RUNS_TABLE_METRICS
        ]
        table.add_row(label, status.get(label, ""), str(outcomes.get(label, "")), *cells)
    return table


def comparison_table(
    document: dict[str, Any], status: dict[str, str] | None = None, title: str | None = None
) -> Table:
    """Metrics of every run side by side, and each later run against the first: a ratio for
    a continuous metric (``n/a`` where the first run's is 0 or none), a difference for a
    count (``+3``, ``0``). ``status`` adds a row saying how each run ended; a variant that
    could not start (the document's ``infeasible``) is named under the table."""
    runs = document["runs"]
    labels = list(runs)
    first, later = labels[0], labels[1:]
    infeasible = document.get("infeasible", {})
    said = "".join(f"; {label}: infeasible ({why})" for label, why in infeasible.items())
    table = Table(
        title=title or f"comparison: {' vs '.join(labels)}",
        title_justify="left",
        caption=f"x/{first}: the ratio to {first}; for counts (integers), the difference (+n)"
        + said,
        caption_justify="left",
    )
    table.add_column("axis")
    table.add_column("metric")
    table.add_column("unit")
    for label in labels:
        table.add_column(label, justify="right")
    for label in later:
        table.add_column(f"{label}/{first}", justify="right")
    for axis in AXES:
        names = dict.fromkeys(name for label in labels for name in runs[label].get(axis, {}))
        for name in names:
            if not all(
                isinstance(runs[label].get(axis, {}).get(name), int | float | None)
                for label in labels
            ):
                continue  # not a number (a verdict, a unit): not a row of numbers
            values = [fmt(runs[label].get(axis, {}).get(name)) for label in labels]
            against = [_against(document, label, axis, name) for label in later]
            table.add_row(axis, name, METRIC_UNITS.get(name, ""), *values, *against)
        table.add_section()
    if status is not None:
        table.add_row("run", "status", "", *(status[label] for label in labels), *[""] * len(later))
    misses = [document["differences"][label]["deadline_misses"] for label in later]
    if any(value is not None for value in misses) or not later:
        table.add_row(
            "run",
            "deadline_misses",
            "1",
            *(fmt(document["deadline_misses"].get(label)) for label in labels),
            *(_difference(value) for value in misses),
        )
    return table


def outcomes_line(document: dict[str, Any]) -> str:
    """``outcome: ppc tracked, no_ppc degraded`` (DESIGN §9)."""
    return "outcome: " + ", ".join(f"{label} {said}" for label, said in document["outcome"].items())


def _against(document: dict[str, Any], label: str, axis: str, name: str) -> str:
    """The ratio or the difference the document holds for one metric of one run."""
    differences = document["differences"][label][axis]
    if name in differences:
        return _difference(differences[name])
    value = document["ratios"][label][axis].get(name)
    return "n/a" if value is None else fmt(value)


def _difference(value: int | None) -> str:
    if value is None:
        return "n/a"
    return "0" if value == 0 else f"{value:+d}"


def config_diff_table(document: dict[str, Any]) -> Table | None:
    """The config keys whose values differ between the runs (None when none do); a key marked
    ``*`` is a condition the runs were meant to share."""
    diff = document["config_diff"]
    if not diff:
        return None
    conditions = set(document["conditions_differ"])
    labels = list(document["runs"])
    table = Table(title="config differences", title_justify="left")
    table.add_column("key")
    for label in labels:
        table.add_column(label, justify="right")
    for key, values in diff.items():
        mark = " *" if key in conditions else ""
        table.add_row(f"{key}{mark}", *(json.dumps(values.get(label)) for label in labels))
    return table


def print_comparison(document: dict[str, Any], status: dict[str, str] | None = None) -> None:
    """The side-by-side table, then the config differences if there are any."""
    out.print(comparison_table(document, status))
    print_config_diff(document)


def print_config_diff(document: dict[str, Any]) -> None:
    """The config differences of a comparison, if there are any."""
    diff = config_diff_table(document)
    if diff is not None:
        out.print(diff)
        if document["conditions_differ"]:
            out.print("* a condition the runs were meant to share")


def checked_comparison(runs: list[RecordedRun]) -> None:
    """Refuse what cannot be compared; warn (one line) about conditions that differ."""
    from heli_service.record import compare as cmp

    cmp.check_comparable(runs)
    warning = cmp.differences_warning(cmp.config_diff(runs))
    if warning:
        say_warning(warning)


def compare(
    recordings: Annotated[
        list[Path] | None,
        typer.Argument(help="Recordings to compare; none: run the variants now."),
    ] = None,
    variants: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated laws to run now, e.g. ppc,lqr_i,pid (default: ppc,no_ppc,"
            "classic_ppc)."
        ),
    ] = None,
    labels: Annotated[
        str | None, typer.Option(help="Comma-separated labels, one per run (default: variants).")
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option(help="Comparison recording (default: recordings/<time>-compare-<id>.rrd)."),
    ] = None,
    figure: Annotated[
        Path | None,
        typer.Option(
            help="The figure, PNG, or vector by its suffix: .pdf, .svg "
            "(default: next to the recording, .png)."
        ),
    ] = None,
    size: Annotated[
        FigureSize,
        typer.Option(
            "--size",
            help="paper: a two-column journal figure, 7.16 in wide, text ≥ 8 pt; screen: large.",
            case_sensitive=False,
        ),
    ] = FigureSize.PAPER,
    metrics: Annotated[Path | None, typer.Option(help="Write the metrics as JSON here.")] = None,
    duration: DurationOpt = None,
    rate: RateOpt = None,
    config_file: ConfigOpt = None,
    x0: X0Opt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    law: LawOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Compare the variants on identical conditions (or recorded runs): one recording, a
    figure, metrics side by side.

    \b
    Examples:
      heli compare                           # ppc, no_ppc, classic_ppc on the paper's run
      heli compare --variants ppc,lqr_i,pid --duration 10
      heli compare recordings/a.rrd recordings/b.rrd --labels before,after
    """
    from heli_service.record import compare as cmp

    label_list = [x.strip() for x in labels.split(",")] if labels else None
    infeasible: dict[str, str] = {}
    if recordings:
        given = (duration, rate, config_file, x0, seed, variants, law)
        if any(v is not None for v in given) or set_:
            raise ConfigError(
                "run options (--variants, --duration, --config, …) apply only when no "
                "recordings are given"
            )
        runs = cmp.load_recordings(recordings, label_list)
        checked_comparison(runs)
        outputs = Outputs.checked(record, figure, metrics, config_mod.RecordingConfig().dir, size)
    else:
        variants, extra = laws_with(variants, law)
        cfg = experiment_config(
            config_file, set_, duration=duration, rate=rate, x0=x0, seed=seed, extra=extra
        )
        chosen = parse_variants(variants)
        names = labels_now(label_list, chosen)
        outputs = Outputs.checked(record, figure, metrics, cfg.recording.dir, size)
        runs, infeasible = runs_made_now(cfg, names, chosen, show_progress=not as_json)
    document = outputs.write(runs, infeasible)
    if as_json:
        out.print_json(json.dumps({**document, **outputs.paths()}))
        return
    print_comparison(document, {run.label: outcome(run.result) for run in runs})
    out.print(outcomes_line(document))
    for name, path in outputs.paths().items():
        out.print(f"{name}: {path}")


def labels_now(labels: list[str] | None, variants: list[Variant | str]) -> list[str]:
    """The labels of the runs made now: one per variant (the variants' names unless given)."""
    from heli_service.record import compare as cmp

    if labels is not None and len(labels) != len(variants):
        raise ConfigError(
            f"--labels needs {len(variants)} labels when the runs are made now, one per variant "
            f"({', '.join(variants)})"
        )
    names = labels or [str(variant) for variant in variants]
    for name in names:
        cmp.check_label(name)
    return names


def runs_made_now(
    cfg: config_mod.Config, labels: list[str], variants: list[Variant | str], show_progress: bool
) -> tuple[list[RecordedRun], dict[str, str]]:
    """Run ``cfg`` once per variant (unrecorded): the runs, and label → reason of the variants
    that could not start (infeasible). Any other failed run, or no run at all, ends the command."""
    from heli_service.record import compare as cmp

    runs, infeasible = [], {}
    for label, variant in zip(labels, cmp.same_conditions(cfg, variants), strict=True):
        result = execute(variant, record=None, show_progress=show_progress, recording=False)
        if result.status is Status.INFEASIBLE:
            infeasible[label] = result.reason
            continue
        if result.status is not Status.COMPLETED:
            finish(result)
        runs.append(cmp.from_result(result, label))
    if not runs:
        say_error("; ".join(infeasible.values()))
        raise typer.Exit(EXIT_RUN_FAILED)
    return runs, infeasible


@dataclass
class Outputs:
    """Where a comparison goes: its recording, its figure and (optionally) its metrics."""

    recording: ComparisonWriter
    figure: Path
    metrics: Path | None
    size: FigureSize = FigureSize.PAPER  #: the figure's size (paper: a journal figure)

    @classmethod
    def checked(
        cls,
        record: Path | None,
        figure: Path | None,
        metrics: Path | None,
        folder: str,
        size: FigureSize = FigureSize.PAPER,
    ) -> Outputs:
        """The targets (defaults under ``folder``), each checked writable before any work; the
        figure's file type by its suffix (.png, .pdf, .svg)."""
        from heli_service.record import compare as cmp
        from heli_service.record.figure import figure_format
        from heli_service.record.rrd_file import check_writable

        if figure is not None:
            figure_format(figure)
        if record is None:
            Path(folder).mkdir(parents=True, exist_ok=True)
            record = cmp.comparison_path(Path(folder))
        recording = cmp.ComparisonWriter(record)
        figure = figure or record.with_suffix(".png")
        check_writable(figure, "--figure")
        if metrics is not None:
            check_writable(metrics, "--metrics")
        return cls(recording, figure, metrics, size)

    def write(
        self, runs: list[RecordedRun], infeasible: dict[str, str] | None = None
    ) -> dict[str, Any]:
        """Write the recording, the figure and the metrics of ``runs`` (the variants in
        ``infeasible`` only in the metrics); the metrics document."""
        from heli_service.record import compare as cmp
        from heli_service.record.figure import write_figure

        document = cmp.metrics_document(runs, infeasible)
        self.recording.write(runs)
        write_figure(self.figure, runs, title=cmp.figure_title(runs), size=self.size)
        if self.metrics is not None:
            self.metrics.write_text(json.dumps(document, indent=2))
        return document

    def paths(self) -> dict[str, str]:
        """``{"recording": …, "figure": …[, "metrics": …]}``."""
        paths = {"recording": str(self.recording.path), "figure": str(self.figure)}
        return paths | ({"metrics": str(self.metrics)} if self.metrics is not None else {})


def report(
    recordings: Annotated[
        list[Path],
        typer.Argument(
            help="Recordings from heli run or heli compare; several: compared side by side.",
            metavar="RECORDINGS...",
            show_default=False,
        ),
    ],
    partial: Annotated[
        bool,
        typer.Option(
            "--partial",
            help="Also read a recording the run never closed (a .partial): what it holds.",
        ),
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Metrics of a recording; of several runs (a comparison, or several files) side by side.

    \b
    Examples:
      heli report recordings/run.rrd
      heli report recordings/*.rrd --json
    """
    from heli_service.record import compare as cmp

    runs = cmp.load_recordings(recordings, partial=partial, empty=True)
    if len(runs) > 1:
        checked_comparison(runs)
    document = cmp.metrics_document(runs)
    status = {run.label: outcome(run.result) for run in runs}
    if as_json:
        document["status"] = status
        document["info"] = {run.label: cmp.run_info(run) for run in runs}
        out.print_json(json.dumps(document))
        return
    if len(runs) > cmp.MANY_RUNS:  # a row per run: readable at any count
        out.print(runs_table(document, status, f"{len(recordings)} recordings, {len(runs)} runs"))
    elif len(runs) > 1:
        names = ", ".join(path.name for path in recordings)
        out.print(comparison_table(document, status, f"{names}: {' vs '.join(status)}"))
        out.print(outcomes_line(document))
        print_config_diff(document)
    else:
        (run,) = runs
        out.print(
            metrics_table(
                run.metrics,
                f"{recordings[0].name}: {run.label} — {status[run.label]}; outcome {run.outcome}",
            )
        )
    for run in runs:
        said = status[run.label]
        if run.result is None:
            out.print(
                f"{run.label}: the run did not end in this recording: {len(run.samples)} samples, "
                f"to t = {run.column('time_s')[-1]:.2f} s, no outcome"
            )
        elif not _ended_well(run.result):
            out.print(f"{run.label}: the run {said}")


def _ended_well(result: RunSummary) -> bool:
    """The recorded status is one that :attr:`Status.ok` calls good."""
    return result.status is not None and result.status.ok


def outcome(result: RunSummary | None) -> str:
    """How a recorded run ended, in a few words: ``completed``, ``failed: <reason>``, …"""
    return "did not end (unfinished recording)" if result is None else result.ended()


def export(
    recording: Annotated[Path, typer.Argument(help="A recording from heli run or heli compare.")],
    format_: Annotated[
        ExportFormat | None,
        typer.Option(
            "--format",
            help="csv, parquet or mat (MATLAB) (default: --out's suffix).",
            case_sensitive=False,
            show_default=False,
        ),
    ] = None,
    out_path: Annotated[
        Path | None,
        typer.Option("--out", help="Target file (default: next to the recording, new suffix)."),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing target.")] = False,
    run_label: Annotated[
        str | None, typer.Option("--run", help="Which run of a comparison recording (its label).")
    ] = None,
    partial: Annotated[
        bool,
        typer.Option("--partial", help="Also read a recording the run never closed (a .partial)."),
    ] = False,
) -> None:
    """Write a run's samples (every signal by name) as CSV, Parquet or a MATLAB .mat file.

    \b
    Examples:
      heli export recordings/run.rrd --out run.csv
      heli export recordings/run.rrd --format mat --out run.mat
    """
    from heli_service.record import compare as cmp
    from heli_service.record.export import default_path, export_format, export_run
    from heli_service.record.readback import pick_run

    format_ = export_format(format_, out_path)
    runs = cmp.load_recordings([recording], partial=partial, empty=True)
    run = pick_run(runs, run_label, recording)
    target = out_path or default_path(recording, format_)
    export_run(run, format_, target, force=force)
    out.print(f"{format_.value}: {target} ({len(run.samples)} samples, {len(run.signals)} signals)")
