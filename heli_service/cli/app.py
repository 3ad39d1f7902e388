"""``heli``: the command line (Typer). A thin layer over functions that can be called directly.

Every user-facing error is one line on stderr, ``error: <what is wrong and how to fix it>``,
with exit code 2 for bad input and 1 for a run that ended in a fault; never a traceback.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import tomllib
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from heli_service import config as config_mod
from heli_service.core.metrics import METRIC_NAMES
from heli_service.errors import ConfigError, HeliError
from heli_service.run.loop import RunControl, RunResult, new_run_info, run_experiment
from heli_service.run.realtime import DEFAULT_REALTIME_PRIORITY

app = typer.Typer(
    help="Run, record and compare adaptive controllers on the Quanser 2-DOF helicopter.",
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[s]" is a unit, not a markup tag
)
out = Console(width=None if sys.stdout.isatty() else 160)  # tables stay whole in pipes and logs
err = Console(stderr=True)

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 1
EXIT_INTERRUPTED = 130


def say_error(message: str) -> None:
    """The one line a user sees for a failure (no wrapping, no markup)."""
    print(f"error: {message}", file=sys.stderr, flush=True)


def say_note(message: str) -> None:
    """One line the user should know about while the command goes on."""
    print(f"note: {message}", file=sys.stderr, flush=True)


def _print_version(value: bool) -> None:
    if value:
        from heli_service import __version__

        out.print(f"heli_service {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", callback=_print_version, is_eager=True
        ),
    ] = False,
) -> None:
    """Run, record and compare adaptive controllers on the Quanser 2-DOF helicopter."""


def parse_x0(text: str) -> tuple[float, float, float, float]:
    """``"θ,φ,θ̇,φ̇"`` (rad, rad/s) → a 4-tuple, or a ConfigError naming the problem."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise ConfigError(
            f"--x0 needs 4 comma-separated numbers θ,φ,θ̇,φ̇ (rad, rad/s), got {text!r}"
        )
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ConfigError(
            f"--x0 needs numbers, got {text!r} (example: --x0 0.2,0.2,0.2,0.2)"
        ) from None
    if not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--x0 values must be finite, got {text!r}")
    return values  # type: ignore[return-value]


def parse_set(items: list[str]) -> dict[str, Any]:
    """``key.path=value`` pairs; values are TOML literals (bare words are strings)."""
    overrides: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(
                f"--set needs key=value, got {item!r} (example: --set plant.params.m=1.6)"
            )
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        overrides[key.strip()] = value
    return overrides


def _fmt(value: float | None) -> str:
    if value is None:
        return "–"
    if isinstance(value, int):
        return str(value)
    if value != value:
        return "–"
    return f"{value:.4g}"


def metrics_table(metrics: dict[str, dict[str, float]], title: str) -> Table:
    """Rows = metrics, columns = axes."""
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    for axis in metrics:
        table.add_column(axis, justify="right")
    for name in METRIC_NAMES:
        table.add_row(name, *(_fmt(metrics[axis][name]) for axis in metrics))
    return table


def _result_json(result: RunResult) -> dict[str, Any]:
    from heli_service.record.writer import finite

    return finite(
        {
            "run_id": result.info.run_id,
            "variant": result.info.variant,
            "plant": result.info.plant_kind,
            "status": result.status,
            "reason": result.reason,
            "samples": len(result.samples),
            "wall_s": result.wall_s,
            "deadline_misses": result.deadline_misses,
            "lateness": result.lateness(),
            "recording": result.recording_path,
            "driver": result.driver_stats,
            "metrics": result.metrics,
        }
    )


def _install_signal_handlers(control: RunControl) -> None:
    def handle(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if control.stopping and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: give up on the graceful stop
        control.stop(f"{name} received")

    signal.signal(signal.SIGINT, handle)
    signal.signal(signal.SIGTERM, handle)


def execute(
    cfg: config_mod.Config,
    *,
    record: Path | None,
    show_progress: bool,
    recording: bool = True,
    stream_urls: tuple[str, ...] = (),
) -> RunResult:
    """Run one experiment, recorded as configured (unless ``recording`` is False)."""
    from heli_service.record.writer import Recorder

    info = new_run_info(cfg, cfg.plant.kind)
    taps = []
    if recording and cfg.recording.enabled:
        if record is None:
            folder = Path(cfg.recording.dir)
            folder.mkdir(parents=True, exist_ok=True)
            record = folder / f"{info.run_id}.rrd"
        taps.append(
            Recorder(
                record,
                flush_interval_s=cfg.recording.flush_interval_s,
                background=cfg.realtime,
                stream_urls=stream_urls,
            )
        )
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
        task = progress.add_task(f"{info.variant} on {cfg.plant.kind}", total=None)

        def report(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        return run_experiment(
            cfg, taps=taps, control=control, progress=report, info=info, notice=say_note
        )


# -- options shared by the commands that run experiments ------------------------------------
DurationOpt = Annotated[
    float | None, typer.Option("--duration", help="Run length [s] (default 20).")
]
RateOpt = Annotated[float | None, typer.Option("--rate", help="Control rate [Hz] (default 1000).")]
ConfigOpt = Annotated[Path | None, typer.Option("--config", help="TOML configuration file.")]
RealtimeOpt = Annotated[bool, typer.Option("--realtime", help="Pace the loop to the wall clock.")]
X0Opt = Annotated[str | None, typer.Option("--x0", help="Initial state θ,φ,θ̇,φ̇ [rad, rad/s].")]
SeedOpt = Annotated[
    int | None, typer.Option("--seed", help="Seed of the RBF centres and the noise.")
]
PlantOpt = Annotated[
    str | None, typer.Option("--plant", help="Plant: sim (default), serial (--port), quanser.")
]
PortOpt = Annotated[str | None, typer.Option("--port", help="Serial DAQ device (--plant serial).")]
YesOpt = Annotated[
    bool, typer.Option("--yes", help="Confirm energising real hardware (serial, quanser).")
]
SetOpt = Annotated[
    list[str] | None, typer.Option("--set", help="Override any config key: key.path=value.")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON.")]
PLANTS = ("sim", "serial", "quanser")


def experiment_config(
    config_file: Path | None,
    set_: list[str] | None,
    *,
    duration: float | None = None,
    rate: float | None = None,
    realtime: bool = False,
    x0: str | None = None,
    seed: int | None = None,
    plant: str | None = None,
    port: str | None = None,
    extra: dict[str, Any] | None = None,
) -> config_mod.Config:
    """The config file with ``--set`` and the dedicated options applied on top."""
    overrides = parse_set(set_ or [])
    overrides.update(extra or {})
    if duration is not None:
        overrides["run.duration_s"] = duration
    if rate is not None:
        overrides["run.rate_hz"] = rate
    if realtime:
        overrides["run.realtime"] = True
    if x0 is not None:
        overrides["run.x0"] = list(parse_x0(x0))
    if seed is not None:
        overrides["run.seed"] = seed
    if plant is not None:
        if plant not in PLANTS:
            raise ConfigError(f"unknown plant '{plant}'; use one of: {', '.join(PLANTS)}")
        overrides["plant.kind"] = plant
    if port is not None:
        overrides["plant.serial.port"] = port
    return config_mod.load(config_file, overrides)


def confirm_hardware(cfg: config_mod.Config, yes: bool) -> None:
    """Real hardware is energised only with --yes or an interactive yes."""
    if cfg.plant.kind not in config_mod.HARDWARE_PLANTS or yes:
        return
    where = cfg.plant.serial.port if cfg.plant.kind == "serial" else cfg.plant.quanser.card_type
    if sys.stdin.isatty():
        if typer.confirm(f"Energise the {cfg.plant.kind} rig ({where}) now?", default=False):
            return
        raise typer.Exit(EXIT_INTERRUPTED)
    raise ConfigError(f"refusing to energise the {cfg.plant.kind} rig ({where}) without --yes")


@app.command()
def run(
    ppc: Annotated[
        bool, typer.Option("--ppc/--no-ppc", help="With global PPC (default) or the ablation.")
    ] = True,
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
    web: Annotated[
        bool, typer.Option("--web", help="With --view: serve the web viewer on 127.0.0.1.")
    ] = False,
    view_port: Annotated[int, typer.Option(help="With --view --web: HTTP port.")] = 9090,
    view_grpc_port: Annotated[
        int, typer.Option(help="With --view: the viewer's gRPC port.")
    ] = 9876,
) -> None:
    """Run one experiment (the paper's scenario in simulation by default) and print its metrics."""
    extra: dict[str, Any] = {"run.global_ppc": ppc}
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
        result = execute(cfg, record=record, show_progress=not as_json, stream_urls=sinks)
        print_result(result, as_json)
        if live is not None:
            _serve_until_interrupted(live)
    finally:
        if live is not None:
            live.stop()
    _finish(result)


def print_result(result: RunResult, as_json: bool) -> None:
    """The end of a run: its metrics table and figures, or the result as JSON."""
    if as_json:
        out.print_json(json.dumps(_result_json(result)))
        return
    out.print(metrics_table(result.metrics, f"run {result.info.run_id} — {result.status}"))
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


def stop_on_signals() -> threading.Event:
    """An event that Ctrl-C (SIGINT) or SIGTERM sets, for commands that run until told."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _serve_until_interrupted(server) -> None:
    """After a live run, keep the web viewer up (it holds the data) until Ctrl-C / SIGTERM."""
    import time

    stop = stop_on_signals()
    err.print("run finished; the web viewer keeps serving it (Ctrl-C to stop)")
    while not stop.is_set() and server.running():
        time.sleep(0.2)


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
            values = [_fmt(runs[label][axis][name]) for label in labels]
            ratios = [_fmt(document["ratios"][label][axis][name]) for label in labels[1:]]
            table.add_row(axis, name, *values, *ratios)
        table.add_section()
    return table


@app.command()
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
                _finish(result)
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


@app.command()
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


# -- the Zenoh service and its clients ------------------------------------------------------
RigOpt = Annotated[str | None, typer.Option("--rig", help="Rig id (default rig1).")]
ConnectOpt = Annotated[
    str,
    typer.Option(
        "--connect", help="Endpoint of the service or router (default tcp/127.0.0.1:7447)."
    ),
]
ZenohConfigOpt = Annotated[
    Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config (auth, TLS, ACL).")
]
UserOpt = Annotated[str | None, typer.Option("--user", help="Zenoh user name (usrpwd auth).")]
PasswordOpt = Annotated[
    str | None,
    typer.Option(
        "--password", envvar="HELI_ZENOH_PASSWORD", help="Zenoh password (or HELI_ZENOH_PASSWORD)."
    ),
]


def _endpoint(connect: str, rig: str | None, zenoh_cfg: Path | None, user, password):
    from heli_service.service.client import Endpoint
    from heli_service.service.telemetry import DEFAULT_RIG, check_rig

    return Endpoint(connect, check_rig(rig or DEFAULT_RIG), zenoh_cfg, user, password)


@app.command()
def serve(
    rig: RigOpt = None,
    listen: Annotated[
        str | None, typer.Option(help="Endpoint to listen on (default tcp/127.0.0.1:7447).")
    ] = None,
    recordings: Annotated[
        Path | None, typer.Option(help="Folder for the recordings (default recordings/).")
    ] = None,
    connect: Annotated[
        str | None,
        typer.Option(help="Also join this `heli router` (several rigs behind one address)."),
    ] = None,
    config_file: ConfigOpt = None,
    zenoh_cfg: ZenohConfigOpt = None,
) -> None:
    """Run the rig's Zenoh control service until Ctrl-C or SIGTERM."""
    from heli_service.service.server import Service
    from heli_service.service.telemetry import DEFAULT_ENDPOINT, DEFAULT_RIG, check_rig

    base = config_mod.load(config_file)
    service_cfg = base.service
    rig_id = check_rig(rig or service_cfg.rig or DEFAULT_RIG)
    endpoint = listen or service_cfg.listen or DEFAULT_ENDPOINT
    folder = recordings or Path(service_cfg.recordings or base.recording.dir)
    zenoh_file = zenoh_cfg or (Path(service_cfg.zenoh_config) if service_cfg.zenoh_config else None)
    service = Service(
        base,
        rig=rig_id,
        listen=endpoint,
        recordings=folder,
        connect=connect or service_cfg.connect,
        zenoh_config_file=zenoh_file,
        config_file=config_file,
        log=lambda line: print(f"heli serve: {line}", flush=True),
    )

    def handle(signum: int, _frame: object) -> None:
        service.shutdown(f"{signal.Signals(signum).name} received")

    signal.signal(signal.SIGINT, handle)
    signal.signal(signal.SIGTERM, handle)
    failure: list[BaseException] = []

    def run_service() -> None:
        try:
            service.serve()
        except BaseException as exc:  # reported on the main thread as one line
            failure.append(exc)
            service.ready.set()

    thread = threading.Thread(target=run_service, name="heli-serve", daemon=True)
    thread.start()
    service.ready.wait()
    if not failure:
        out.print(
            f"heli serve: rig {rig_id} on {endpoint}, recordings in {folder} (Ctrl-C to stop)"
        )
    while thread.is_alive():
        thread.join(0.2)  # the main thread stays free for signals
    if failure:
        raise failure[0]
    out.print("heli serve: stopped")


@app.command()
def router(
    listen: Annotated[
        str, typer.Option(help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 for the lab.")
    ] = "tcp/127.0.0.1:7447",
    zenoh_cfg: ZenohConfigOpt = None,
) -> None:
    """A Zenoh router: every `heli serve --connect` joins it, clients reach every rig through it."""
    from heli_service.service.telemetry import open_session, zenoh_config

    stop = stop_on_signals()
    conf = zenoh_config(mode="router", listen=listen, config_file=zenoh_cfg)
    with open_session(conf, f"heli router on {listen}"):
        out.print(f"heli router: listening on {listen} (Ctrl-C to stop)")
        while not stop.wait(0.2):
            pass
    out.print("heli router: stopped")


@app.command()
def rigs(
    connect: ConnectOpt = "tcp/127.0.0.1:7447",
    zenoh_cfg: ZenohConfigOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    timeout: Annotated[float, typer.Option(help="How long to collect answers [s].")] = 2.0,
) -> None:
    """List the rigs whose `heli serve` is alive behind an endpoint (a service or a router)."""
    from heli_service.service.client import CommandError, alive_rigs

    found = alive_rigs(_endpoint(connect, None, zenoh_cfg, user, password), timeout)
    if not found:
        raise CommandError(f"no heli service is alive behind {connect} (is `heli serve` running?)")
    for rig_id in found:
        out.print(rig_id)


@app.command()
def monitor(
    rig: RigOpt = None,
    connect: ConnectOpt = "tcp/127.0.0.1:7447",
    zenoh_cfg: ZenohConfigOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Decoded samples as JSON lines.")] = False,
    count: Annotated[int | None, typer.Option(help="Stop after N samples.", min=1)] = None,
    timeout: Annotated[
        float | None, typer.Option(help="Give up when no sample came for this long [s].")
    ] = None,
) -> None:
    """Watch a rig live: run state, angles, errors against the funnel, voltages, ‖Ŵ‖, gaps.

    Waits for a service that is not up yet (or went away). With --json, samples are JSON
    lines on stdout and run-state changes are lines on stderr.
    """
    from heli_service.cli.monitor_view import LiveView
    from heli_service.service.client import monitor as run_monitor

    endpoint = _endpoint(connect, rig, zenoh_cfg, user, password)
    if as_json:

        def emit(values, stats) -> None:
            strict = {
                k: v if not isinstance(v, float) or math.isfinite(v) else None
                for k, v in values.items()
            }  # JSON has no ∞: a funnel start's bound is null
            sys.stdout.write(json.dumps(strict) + "\n")

        def ready() -> None:
            print(f"monitor: subscribed to heli/{endpoint.rig}/state", file=sys.stderr, flush=True)

        def state(stats) -> None:
            print(f"monitor: {stats.describe(endpoint.rig)}", file=sys.stderr, flush=True)

        try:
            run_monitor(
                endpoint, emit, count=count, timeout_s=timeout, on_ready=ready, on_state=state
            )
        except KeyboardInterrupt:
            pass
        sys.stdout.flush()
        return
    view = LiveView(endpoint.rig, console=out)
    with view:
        try:
            stats = run_monitor(
                endpoint,
                view.on_sample,
                count=count,
                timeout_s=timeout,
                on_idle=view.on_idle,
                on_state=view.on_state,
            )
        except KeyboardInterrupt:
            return
    out.print(f"{stats.received} samples received, {stats.gaps} gaps ({stats.missing} missing)")


@app.command()
def cmd(
    op: Annotated[str, typer.Argument(help="start | stop | estop | status | reference")],
    body: Annotated[str | None, typer.Option(help="JSON request body.")] = None,
    duration: DurationOpt = None,
    variant: Annotated[str | None, typer.Option(help="start: ppc or no_ppc.")] = None,
    x0: X0Opt = None,
    rig: RigOpt = None,
    connect: ConnectOpt = "tcp/127.0.0.1:7447",
    zenoh_cfg: ZenohConfigOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    timeout: Annotated[float, typer.Option(help="Reply timeout [s].")] = 10.0,
    attach: Annotated[
        bool,
        typer.Option(
            "--attach",
            help="start: stay with the run until it ends; it e-stops if this client goes away.",
        ),
    ] = False,
) -> None:
    """Send an operator command to a running `heli serve` and print its reply."""
    from heli_service.service.client import attached_start, command
    from heli_service.service.server import OPS

    if op not in OPS:
        raise ConfigError(f"unknown command '{op}'; use one of: {', '.join(OPS)}")
    data: dict[str, Any] = {}
    if body is not None:
        try:
            data = json.loads(body)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--body is not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ConfigError("--body must be a JSON object")
    if duration is not None:
        data["duration_s"] = duration
    if variant is not None:
        data["variant"] = variant
    if x0 is not None:
        data["x0"] = list(parse_x0(x0))
    endpoint = _endpoint(connect, rig, zenoh_cfg, user, password)
    if attach:
        if op != "start":
            raise ConfigError("--attach goes with `heli cmd start` only")

        def started(reply: Any) -> None:
            out.print_json(json.dumps(reply))
            err.print("attached: Ctrl-C stops the run; if this client dies, the run e-stops")

        last = attached_start(endpoint, data, timeout, on_started=started)
        out.print_json(json.dumps({"last_run": last}))
        if last.get("status") not in ("completed", "stopped"):
            say_error(f"run ended: {last.get('status')}: {last.get('reason')}")
            raise typer.Exit(EXIT_RUN_FAILED)
        return
    reply = command(endpoint, op, data if (data or op in ("start", "reference")) else None, timeout)
    out.print_json(json.dumps(reply))


@app.command()
def emulator(
    corrupt: Annotated[
        float, typer.Option(help="Fraction of answers with a flipped bit.", min=0, max=1)
    ] = 0.0,
    drop: Annotated[
        float, typer.Option(help="Fraction of answers never sent.", min=0, max=1)
    ] = 0.0,
    latency_ms: Annotated[
        float, typer.Option(help="Extra delay of every answer [ms].", min=0)
    ] = 0.0,
    freeze_at: Annotated[
        float | None, typer.Option(help="Stop answering at this time [s].", min=0)
    ] = None,
    freeze_for: Annotated[float, typer.Option(help="... for this long [s].", min=0)] = 0.05,
    vanish_at: Annotated[
        float | None, typer.Option(help="Close the device at this time [s].", min=0)
    ] = None,
    duration: Annotated[float | None, typer.Option(help="Exit after this long [s].", min=0)] = None,
    seed: SeedOpt = None,
    config_file: ConfigOpt = None,
    priority: Annotated[
        int,
        typer.Option(
            help="SCHED_FIFO priority 1-99 of the device loop where allowed, as "
            "run.realtime_priority (0: normal scheduling, the default).",
            min=0,
            max=99,
        ),
    ] = DEFAULT_REALTIME_PRIORITY,
) -> None:
    """Emulate the serial DAQ on a pseudo-terminal (its path is the first line on stdout).

    The plant behind it is ``[plant.params]`` of the config (Quanser defaults), resting at
    −40.5° pitch; the log of applied outputs, watchdog and faults goes to stderr.
    """
    from drivers.emulator import DeviceEmulator, Faults

    cfg = config_mod.load(config_file)
    device = DeviceEmulator(
        cfg.plant.true_params(),
        faults=Faults(corrupt, drop, latency_ms * 1e-3, freeze_at, freeze_for, vanish_at),
        calibration=cfg.plant.calibration.build(),
        seed=seed or 0,
    )
    from heli_service.run.realtime import realtime_thread

    print(device.open(), flush=True)
    stop = stop_on_signals()
    with realtime_thread(priority) as note:
        if note:
            say_note(note.replace("run.realtime_priority", "--priority"))
        code = device.serve(duration, stop=stop)
    raise typer.Exit(code)


def _register_view() -> None:
    from heli_service.cli.view import view

    app.command("view")(view)


_register_view()


def _finish(result: RunResult) -> None:
    if result.status in ("completed", "stopped"):
        return
    if result.status == "interrupted":
        raise typer.Exit(EXIT_INTERRUPTED)
    say_error(f"run ended: {result.status}: {result.reason}")
    raise typer.Exit(EXIT_RUN_FAILED)


def main() -> None:
    """Console-script entry point: run the app, turn every known error into one line."""
    try:
        args = sys.argv[1:] or ["--help"]  # `heli` alone: the help, and nothing failed
        code = app(args=args, standalone_mode=False)  # a typer.Exit comes back as its code
        sys.exit(code if isinstance(code, int) else 0)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        sys.exit(EXIT_INTERRUPTED)
    except typer.TyperException as exc:
        say_error(f"{exc.format_message()} (see --help)")
        sys.exit(EXIT_BAD_INPUT)
    except HeliError as exc:
        from heli_service.service.client import CommandError

        say_error(str(exc))
        sys.exit(EXIT_RUN_FAILED if isinstance(exc, CommandError) else EXIT_BAD_INPUT)
    except KeyboardInterrupt:
        sys.exit(EXIT_INTERRUPTED)
    except Exception as exc:  # a bug: still one line, the traceback on request
        if os.environ.get("HELI_DEBUG"):
            raise
        say_error(
            f"internal error: {type(exc).__name__}: {exc} (set HELI_DEBUG=1 for the traceback)"
        )
        sys.exit(EXIT_RUN_FAILED)


if __name__ == "__main__":
    main()
