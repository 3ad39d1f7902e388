"""``heli run``: one experiment on the simulator or the rig, recorded, its metrics printed."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from heli_service import config as config_mod
from heli_service.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_RUN_FAILED,
    ConfigOpt,
    DurationOpt,
    JsonOpt,
    LawOpt,
    LiveGrpcPortOpt,
    LiveWebOpt,
    LiveWebPortOpt,
    PlantOpt,
    PortOpt,
    PpcOpt,
    RateOpt,
    RealtimeOpt,
    SeedOpt,
    SetOpt,
    VariantOpt,
    X0Opt,
    YesOpt,
    confirm_hardware,
    err,
    experiment_config,
    law_overrides,
    metrics_table,
    out,
    say_error,
    say_note,
    say_warning,
    stop_on_signals,
)
from heli_service.core.metrics import Outcome
from heli_service.errors import ConfigError
from heli_service.record.viewer import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT
from heli_service.run.loop import RunControl, Tap, run_experiment
from heli_service.run.prepare import PreparedRun, prepare_run
from heli_service.run.result import RunResult
from heli_service.schema import EventKind, Status


def _install_signal_handlers(control: RunControl) -> None:
    def handle(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if control.stopping and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: give up on the graceful stop
        control.stop(f"{name} received")

    signal.signal(signal.SIGINT, handle)
    signal.signal(signal.SIGTERM, handle)


def recorder_taps(prepared: PreparedRun, stream_urls: tuple[str, ...] = ()) -> list[Tap]:
    """The run's recording as its ``recording`` config says (none when disabled), to the
    path :func:`~heli_service.run.prepare.prepare_run` chose; also streamed to ``stream_urls``.

    Always in a recorder process, offline runs too: spawned now, it loads rerun (~0.4 s) on
    the other core while this process loads the law's kernels (~1 s, numba), which an inline
    writer would do one after the other (benchmarks/bench_startup.py: 1.95 s against 2.07 s
    for a recorded 20 s run, medians side by side)."""
    settings = prepared.config.recording
    if not settings.enabled:
        return []
    from heli_service.record.writer import Recorder  # rerun: ~0.35 s, only to record

    folder = Path(settings.dir)
    if prepared.recording.parent == folder:  # made on first use; a --record folder must exist
        folder.mkdir(parents=True, exist_ok=True)
    return [
        Recorder(
            prepared.recording,
            flush_interval_s=settings.flush_interval_s,
            background=True,
            stream_urls=stream_urls,
        )
    ]


def execute(
    cfg: config_mod.Config,
    *,
    record: Path | None,
    show_progress: bool,
    recording: bool = True,
    stream_urls: tuple[str, ...] = (),
    config_file: Path | None = None,
) -> RunResult:
    """Run one experiment, recorded as configured (unless ``recording`` is False).

    A quanser run whose rig and config (``config_file``) have no passed ``heli rig check``
    says so in one loud line and in its events.
    """
    prepared = prepare_run(cfg, record=record, config_file=config_file)
    for _, line in prepared.warnings:
        say_warning(line)
    taps = recorder_taps(prepared, stream_urls) if recording else []
    control = RunControl()
    _install_signal_handlers(control)
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} samples"),
        TimeRemainingColumn(),
        console=err,
        transient=True,
        disable=not (show_progress and err.is_terminal),
    )
    with progress:
        task = progress.add_task(f"{prepared.info.variant} on {cfg.plant.kind}", total=None)

        def report(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        return run_experiment(
            cfg,
            taps=taps,
            control=control,
            progress=report,
            info=prepared.info,
            notice=say_note,
            warnings=prepared.warnings,
        )


def run(
    variant: VariantOpt = None,
    ppc: PpcOpt = None,
    law: LawOpt = None,
    duration: DurationOpt = None,
    rate: RateOpt = None,
    config_file: ConfigOpt = None,
    record: Annotated[
        Path | None, typer.Option(help="Recording file (default: recordings/<run id>.rrd).")
    ] = None,
    no_record: Annotated[
        bool, typer.Option("--no-record", help="Do not write a recording.")
    ] = False,
    realtime: RealtimeOpt = False,
    x0: X0Opt = None,
    seed: SeedOpt = None,
    plant: PlantOpt = None,
    port: PortOpt = None,
    yes: YesOpt = False,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
    view: Annotated[
        bool, typer.Option("--view", help="Stream live to a viewer while writing the file.")
    ] = False,
    web: LiveWebOpt = False,
    view_port: LiveWebPortOpt = DEFAULT_WEB_PORT,
    view_grpc_port: LiveGrpcPortOpt = DEFAULT_GRPC_PORT,
) -> None:
    """Run one experiment (the paper's scenario in simulation by default) and print its metrics.

    \b
    Examples:
      heli run                               # the paper's run, global PPC
      heli run --variant lqr_i --duration 10 --json
      heli run --set controller.k1=[20,20] --x0 -0.5,1,0,0
    """
    extra: dict[str, Any] = law_overrides(variant, ppc, law)
    if no_record:
        extra["recording.enabled"] = False
    cfg = experiment_config(
        config_file,
        set_,
        duration=duration,
        rate=rate,
        realtime=realtime,
        x0=x0,
        seed=seed,
        plant=plant,
        port=port,
        extra=extra,
    )
    confirm_hardware(cfg, yes)
    live = None
    sinks: tuple = ()
    if view and no_record:
        raise ConfigError("--view streams the recording; drop --no-record")
    if view:
        live, sinks = _start_live_view(web, view_port, view_grpc_port)
    try:
        result = execute(
            cfg,
            record=record,
            show_progress=not as_json,
            stream_urls=sinks,
            config_file=config_file,
        )
        print_result(result, as_json)
        if live is not None:
            _serve_until_interrupted(live)
    finally:
        if live is not None:
            live.stop()
    finish(result)


def print_result(result: RunResult, as_json: bool) -> None:
    """The end of a run: its metrics table and figures, or the result as JSON."""
    if as_json:
        out.print_json(json.dumps(result.to_json()))
        return
    if result.status is Status.INFEASIBLE:  # no sample: a table of metrics would say nothing
        out.print(f"run {result.info.run_id} — {result.status}: no voltage applied")
        if result.recording_path:
            out.print(f"recording: {result.recording_path}")
        return
    title = f"run {result.info.run_id} — {result.status}; outcome {result.outcome}"
    if result.outcome is Outcome.UNJUDGED:
        settle_s = result.info.config.run.settle_s
        title += f" (shorter than run.settle_s = {settle_s:g} s, where the outcome's rule looks)"
    out.print(metrics_table(result.metrics, title))
    speed = len(result.samples) / result.wall_s if result.wall_s > 0 else float("inf")
    out.print(
        f"{len(result.samples)} samples in {result.wall_s:.2f} s ({speed:,.0f} samples/s), "
        f"deadline misses {result.deadline_misses}"
    )
    if result.realtime:
        late = result.lateness()
        out.print(
            f"loop lateness p50 {late['p50_s'] * 1e6:.0f} µs, p99 {late['p99_s'] * 1e6:.0f} µs, "
            f"max {late['max_s'] * 1e6:.0f} µs"
        )
    if result.recording_path:
        out.print(f"recording: {result.recording_path}")


def _start_live_view(web: bool, web_port: int, grpc_port: int):
    """Start the viewer a live run streams to; returns (web server or None, stream URLs)."""
    from heli_service.record import viewer

    if web or not viewer.has_display():
        if not web:
            err.print("no display: serving the web viewer instead (--web)")
        server = viewer.serve_web([], web_port=web_port, grpc_port=grpc_port, live=True)
        print(f"web viewer: {server.url}", flush=True)
        return server, (viewer.live_url(grpc_port),)
    viewer.spawn_native_live(grpc_port)
    return None, (viewer.live_url(grpc_port),)


def _serve_until_interrupted(server) -> None:
    """After a live run, keep the web viewer up (it holds the data) until Ctrl-C / SIGTERM."""
    stop = stop_on_signals()
    err.print("run finished; the web viewer keeps serving it (Ctrl-C to stop)")
    while not stop.wait(0.2) and server.running():
        pass


def finish(result: RunResult) -> None:
    """Exit with the code of how the run ended (0 completed or stopped, 130 Ctrl-C, else 1).

    A run that went on after its recording was lost (a full disk, a dead recorder) ends 1.
    """
    lost = [e for e in result.events if e.kind is EventKind.RECORDER]
    if result.status.ok and lost:
        say_error(f"run {result.status}, but its {lost[0].message}")
        raise typer.Exit(EXIT_RUN_FAILED)
    if result.status.ok:
        return
    if result.status is Status.INTERRUPTED:
        raise typer.Exit(EXIT_INTERRUPTED)
    if result.status is Status.INFEASIBLE:  # the reason says why, naming the key
        say_error(result.reason)
        raise typer.Exit(EXIT_RUN_FAILED)
    say_error(f"run ended: {result.status}: {result.reason}")
    raise typer.Exit(EXIT_RUN_FAILED)
