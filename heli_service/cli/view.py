"""``heli view``, ``compare``, ``report``: recordings opened in the viewer, compared, reported.

The command body only; ``heli_service.cli.app`` registers it with ``app.command("view")(view)``.
Errors are :class:`HeliError` (one line, exit 2, printed by ``cli.main``); a web server that
dies while serving is reported here as one ``error:`` line with exit code 1.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from heli_service import config as config_mod
from heli_service.cli.common import (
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
)
from heli_service.cli.run import execute, finish
from heli_service.core.metrics import METRIC_NAMES
from heli_service.errors import ConfigError
from heli_service.record.viewer import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, open_native, serve_web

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
    """Metrics of every run side by side, with each run's ratio to the first."""
    runs = document["runs"]
    labels = list(runs)
    table = Table(title=f"comparison: {' vs '.join(labels)}", title_justify="left")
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
        typer.Argument(help="Recordings to compare; none: run with and without global PPC now."),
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
    """Compare runs with and without global PPC: one recording, a figure, metrics side by side."""
    from heli_service.record import compare as cmp
    from heli_service.record.figure import write_figure
    from heli_service.record.writer import check_writable

    label_list = [x.strip() for x in labels.split(",")] if labels else None
    if recordings:
        if any(v is not None for v in (duration, rate, config_file, x0, seed)) or set_:
            raise ConfigError(
                "run options (--duration, --config, …) apply only when no recordings are given"
            )
        runs = cmp.load_recordings(recordings, label_list)
        folder = Path(config_mod.RecordingConfig().dir)
    else:
        cfg = experiment_config(config_file, set_, duration=duration, rate=rate, x0=x0, seed=seed)
        if label_list is not None and len(label_list) != 2:
            raise ConfigError("--labels needs two labels when the runs are made now (ppc, no_ppc)")
        names = label_list or ["ppc", "no_ppc"]
        for name in names:
            cmp.check_label(name)
        folder = Path(cfg.recording.dir)
        runs = []
        for name, variant in zip(names, cmp.same_conditions(cfg), strict=True):
            result = execute(variant, record=None, show_progress=not as_json, recording=False)
            if result.status != "completed":
                finish(result)
            runs.append(cmp.from_result(result, name))
    if record is None:
        folder.mkdir(parents=True, exist_ok=True)
        record = cmp.comparison_path(folder)
    if figure is None:
        figure = record.with_suffix(".png")
    check_writable(record)
    check_writable(figure)
    if metrics is not None:
        check_writable(metrics)
    document = cmp.metrics_document(runs)
    cmp.write_comparison(record, runs)
    first = json.loads(runs[0].properties["config_json"])["run"]
    write_figure(
        figure,
        runs,
        title=f"{' vs '.join(r.label for r in runs)} — x0 = {first['x0']}, {first['duration_s']:g} s "
        f"at {first['rate_hz']:g} Hz",
        settle_s=runs[0].settle_s,
    )
    if metrics is not None:
        metrics.write_text(json.dumps(document, indent=2))
    if as_json:
        out.print_json(json.dumps({**document, "recording": str(record), "figure": str(figure)}))
        return
    out.print(comparison_table(document))
    out.print(f"recording: {record}")
    out.print(f"figure: {figure}")
    if metrics is not None:
        out.print(f"metrics: {metrics}")


def report(
    recording: Annotated[Path, typer.Argument(help="A recording from heli run or heli compare.")],
    as_json: JsonOpt = False,
) -> None:
    """Metrics of a recording (every run in it, for a comparison recording)."""
    from heli_service.record import compare as cmp

    runs = cmp.load_recordings([recording])
    if as_json:
        out.print_json(json.dumps(cmp.metrics_document(runs)))
        return
    for run in runs:
        status = run.result.get("status", "?")
        out.print(metrics_table(run.metrics, f"{recording.name}: {run.label} — {status}"))
