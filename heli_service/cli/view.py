"""``heli view``, ``compare``, ``report``: recordings opened in the viewer, compared, reported.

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
    RateOpt,
    SeedOpt,
    SetOpt,
    X0Opt,
    experiment_config,
    fmt,
    metrics_table,
    out,
    say_error,
)
from heli_service.cli.run import execute, finish
from heli_service.core.metrics import METRIC_NAMES
from heli_service.errors import ConfigError
from heli_service.record.viewer import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, open_native, serve_web
from heli_service.run.schema import Status, Variant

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
    """Open recordings in the Rerun viewer; with --web, serve them to a browser until Ctrl-C."""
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


def comparison_table(document: dict[str, Any]) -> Table:
    """Metrics of every run side by side, with each run's ratio to the first; a variant that
    could not start is named under the table."""
    runs = document["runs"]
    labels = list(runs)
    infeasible = document.get("infeasible", {})
    caption = "; ".join(f"{label}: infeasible ({why})" for label, why in infeasible.items())
    table = Table(
        title=f"comparison: {' vs '.join(labels)}",
        title_justify="left",
        caption=caption or None,
        caption_justify="left",
    )
    table.add_column("axis")
    table.add_column("metric")
    for label in labels:
        table.add_column(label, justify="right")
    for label in labels[1:]:
        table.add_column(f"{label}/{labels[0]}", justify="right")
    for axis in ("pitch", "yaw"):
        for name in METRIC_NAMES:
            values = [fmt(runs[label][axis][name]) for label in labels]
            ratios = [fmt(document["ratios"][label][axis][name]) for label in labels[1:]]
            table.add_row(axis, name, *values, *ratios)
        table.add_section()
    return table


def compare(
    recordings: Annotated[
        list[Path] | None,
        typer.Argument(help="Recordings to compare; none: run the variants now."),
    ] = None,
    variants: Annotated[
        str | None,
        typer.Option(help="Comma-separated variants to run now (default: ppc,no_ppc,classic_ppc)."),
    ] = None,
    labels: Annotated[
        str | None, typer.Option(help="Comma-separated labels, one per run (default: variants).")
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option(help="Comparison recording (default: recordings/<time>-compare-<id>.rrd)."),
    ] = None,
    figure: Annotated[
        Path | None, typer.Option(help="PNG figure (default: next to the recording, .png).")
    ] = None,
    metrics: Annotated[Path | None, typer.Option(help="Write the metrics as JSON here.")] = None,
    duration: DurationOpt = None,
    rate: RateOpt = None,
    config_file: ConfigOpt = None,
    x0: X0Opt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Compare the variants on identical conditions (or recorded runs): one recording, a
    figure, metrics side by side."""
    from heli_service.record import compare as cmp

    label_list = [x.strip() for x in labels.split(",")] if labels else None
    infeasible: dict[str, str] = {}
    if recordings:
        given = (duration, rate, config_file, x0, seed, variants)
        if any(v is not None for v in given) or set_:
            raise ConfigError(
                "run options (--variants, --duration, --config, …) apply only when no "
                "recordings are given"
            )
        runs = cmp.load_recordings(recordings, label_list)
        outputs = Outputs.checked(record, figure, metrics, config_mod.RecordingConfig().dir)
    else:
        cfg = experiment_config(config_file, set_, duration=duration, rate=rate, x0=x0, seed=seed)
        chosen = parse_variants(variants)
        names = labels_now(label_list, chosen)
        outputs = Outputs.checked(record, figure, metrics, cfg.recording.dir)
        runs, infeasible = runs_made_now(cfg, names, chosen, show_progress=not as_json)
    document = outputs.write(runs, infeasible)
    if as_json:
        out.print_json(json.dumps({**document, **outputs.paths()}))
        return
    out.print(comparison_table(document))
    for name, path in outputs.paths().items():
        out.print(f"{name}: {path}")


def parse_variants(text: str | None) -> list[Variant]:
    """``--variants ppc,classic_ppc`` → the variants in that order (None: all three)."""
    if text is None:
        return list(Variant)
    names = [name.strip() for name in text.split(",")]
    known = ", ".join(Variant)
    for name in names:
        if name not in set(Variant):
            raise ConfigError(f"--variants: unknown variant {name!r}; use some of: {known}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--variants names a variant twice: {text}")
    return [Variant(name) for name in names]


def labels_now(labels: list[str] | None, variants: list[Variant]) -> list[str]:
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
    cfg: config_mod.Config, labels: list[str], variants: list[Variant], show_progress: bool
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

    @classmethod
    def checked(
        cls, record: Path | None, figure: Path | None, metrics: Path | None, folder: str
    ) -> Outputs:
        """The targets (defaults under ``folder``), each checked writable before any work."""
        from heli_service.record import compare as cmp
        from heli_service.record.writer import check_writable

        if record is None:
            Path(folder).mkdir(parents=True, exist_ok=True)
            record = cmp.comparison_path(Path(folder))
        recording = cmp.ComparisonWriter(record)
        figure = figure or record.with_suffix(".png")
        check_writable(figure, "--figure")
        if metrics is not None:
            check_writable(metrics, "--metrics")
        return cls(recording, figure, metrics)

    def write(
        self, runs: list[RecordedRun], infeasible: dict[str, str] | None = None
    ) -> dict[str, Any]:
        """Write the recording, the figure and the metrics of ``runs`` (the variants in
        ``infeasible`` only in the metrics); the metrics document."""
        from heli_service.record import compare as cmp
        from heli_service.record.figure import write_figure

        document = cmp.metrics_document(runs, infeasible)
        self.recording.write(runs)
        write_figure(
            self.figure, runs, title=cmp.figure_title(runs), settle_s=runs[0].config.run.settle_s
        )
        if self.metrics is not None:
            self.metrics.write_text(json.dumps(document, indent=2))
        return document

    def paths(self) -> dict[str, str]:
        """``{"recording": …, "figure": …[, "metrics": …]}``."""
        paths = {"recording": str(self.recording.path), "figure": str(self.figure)}
        return paths | ({"metrics": str(self.metrics)} if self.metrics is not None else {})


def report(
    recording: Annotated[Path, typer.Argument(help="A recording from heli run or heli compare.")],
    partial: Annotated[
        bool,
        typer.Option(
            "--partial",
            help="Also read a recording the run never closed (a .partial): what it holds.",
        ),
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Metrics of a recording (every run in it, for a comparison recording)."""
    from heli_service.record import compare as cmp

    runs = cmp.load_recordings([recording], partial=partial, empty=True)
    if as_json:
        document = cmp.metrics_document(runs)
        document["status"] = {run.label: outcome(run.result) for run in runs}
        out.print_json(json.dumps(document))
        return
    for run in runs:
        said = outcome(run.result)
        out.print(metrics_table(run.metrics, f"{recording.name}: {run.label} — {said}"))
        if not run.result:
            out.print(
                f"{run.label}: the run did not end in this recording: {len(run.samples)} samples, "
                f"to t = {run.column('time_s')[-1]:.2f} s, no outcome"
            )
        elif not _ended_well(run.result):
            out.print(f"{run.label}: the run {said}")


def _ended_well(result: dict[str, Any]) -> bool:
    """The recorded status is one that :attr:`Status.ok` calls good (an unknown one is not)."""
    status = result.get("status")
    return status in set(Status) and Status(status).ok


def outcome(result: dict[str, Any]) -> str:
    """How a recorded run ended, in a few words: ``completed``, ``failed: <reason>``, …"""
    if not result:
        return "did not end (unfinished recording)"
    status = str(result.get("status", "?"))
    reason = str(result.get("reason") or "-")
    return status if reason == "-" else f"{status}: {reason}"
