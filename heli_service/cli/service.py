"""``heli serve``, ``router``, ``rigs``, ``monitor``, ``cmd``: the Zenoh service and its clients."""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from heli_service import config as config_mod
from heli_service.cli.common import (
    EXIT_RUN_FAILED,
    ConfigOpt,
    DurationOpt,
    LiveGrpcPortOpt,
    LiveWebOpt,
    LiveWebPortOpt,
    X0Opt,
    err,
    out,
    parse_x0,
    say_error,
    say_note,
    say_warning,
    stop_on_signals,
)
from heli_service.errors import ConfigError
from heli_service.record.contract import LIVE_WINDOW_S
from heli_service.record.viewer import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT
from heli_service.service.protocol import (
    DEFAULT_ENDPOINT,
    DEFAULT_RIG,
    OPS,
    Op,
    check_rig,
    last_run_body,
)

# -- the Zenoh service and its clients ------------------------------------------------------
RigOpt = Annotated[str | None, typer.Option("--rig", help=f"Rig id (default {DEFAULT_RIG}).")]


ConnectOpt = Annotated[
    str,
    typer.Option(
        "--connect", help=f"Endpoint of the service or router (default {DEFAULT_ENDPOINT})."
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


def endpoint_of(connect: str, rig: str | None, zenoh_cfg: Path | None, user, password):
    """The endpoint the client options name (rig id checked, default :data:`DEFAULT_RIG`)."""
    from heli_service.service.client import Endpoint

    return Endpoint(connect, check_rig(rig or DEFAULT_RIG), zenoh_cfg, user, password)


def serve(
    rig: RigOpt = None,
    listen: Annotated[
        str | None, typer.Option(help=f"Endpoint to listen on (default {DEFAULT_ENDPOINT}).")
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
    """Run the rig's Zenoh control service until Ctrl-C or SIGTERM.

    \b
    Examples:
      heli serve                             # rig1 on tcp/127.0.0.1:7447
      heli serve --config rig.toml --listen tcp/0.0.0.0:7447
      heli serve --connect tcp/lab-router:7447 --rig rigB
    """
    from heli_service.service.server import Service

    base = config_mod.load(config_file)
    service_cfg = base.service
    rig_id = check_rig(rig or service_cfg.rig or DEFAULT_RIG)
    endpoint = listen or service_cfg.listen or DEFAULT_ENDPOINT
    folder = recordings or Path(service_cfg.recordings or base.recording.dir)
    zenoh_file = zenoh_cfg or (Path(service_cfg.zenoh_config) if service_cfg.zenoh_config else None)
    service = Service(
        rig=rig_id,
        listen=endpoint,
        recordings=folder,
        connect=connect or service_cfg.connect,
        zenoh_config_file=zenoh_file,
        config_file=config_file,
        max_body_bytes=service_cfg.max_body_bytes,
        log=lambda line: say_line(f"heli serve: {line}"),
    )
    _serve_until_signalled(
        service, f"heli serve: rig {rig_id} on {endpoint}, recordings in {folder} (Ctrl-C to stop)"
    )
    say_line("heli serve: stopped")


#: how long ``heli serve`` takes at most to end after SIGINT / SIGTERM [s]: the run's stop and
#: its recording's close (runs.SHUTDOWN_S, then a killed run's KILLED_RUN_S), the session's close
SERVE_EXIT_S = 20.0


def say_line(line: str) -> None:
    """One line on stdout. A reader that went away (``heli serve | tee log``, and the same
    Ctrl-C ended ``tee``) costs the line, never the service: stdout then goes to /dev/null."""
    try:
        print(line, flush=True)
    except (OSError, ValueError):
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass


def _serve_until_signalled(service, banner: str) -> None:
    """``service.serve()`` on a thread, the main thread free for SIGINT / SIGTERM (shutdown),
    which ends it within :data:`SERVE_EXIT_S` whatever state its run is in."""
    exit_by: list[float] = []

    def handle(signum: int, _frame: object) -> None:
        service.shutdown(f"{signal.Signals(signum).name} received")
        if not exit_by:
            exit_by.append(time.monotonic() + SERVE_EXIT_S)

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
        say_line(banner)
    while thread.is_alive():
        thread.join(0.2)  # the main thread stays free for signals
        if exit_by and time.monotonic() > exit_by[0]:
            say_error(f"heli serve did not stop within {SERVE_EXIT_S:g} s of the signal; exiting")
            sys.stderr.flush()
            os._exit(EXIT_RUN_FAILED)  # its Zenoh session is left to the OS: nothing waits
    if failure:
        raise failure[0]


def router(
    listen: Annotated[
        str, typer.Option(help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 for the lab.")
    ] = DEFAULT_ENDPOINT,
    zenoh_cfg: ZenohConfigOpt = None,
) -> None:
    """A Zenoh router: every `heli serve --connect` joins it, clients reach every rig through it.

    \b
    Examples:
      heli router --listen tcp/0.0.0.0:7447
      heli serve --connect tcp/lab-router:7447 --rig rigA
    """
    from heli_service.service.telemetry import open_session, zenoh_config

    stop = stop_on_signals()
    conf = zenoh_config(mode="router", listen=listen, config_file=zenoh_cfg)
    with open_session(conf, f"heli router on {listen}"):
        out.print(f"heli router: listening on {listen} (Ctrl-C to stop)")
        while not stop.wait(0.2):
            pass
    out.print("heli router: stopped")


def rigs(
    connect: ConnectOpt = DEFAULT_ENDPOINT,
    zenoh_cfg: ZenohConfigOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    timeout: Annotated[float, typer.Option(help="How long to collect answers [s].")] = 2.0,
) -> None:
    """List the rigs whose `heli serve` is alive behind an endpoint (a service or a router).

    \b
    Examples:
      heli rigs
      heli rigs --connect tcp/lab-router:7447
    """
    from heli_service.service.client import CommandError, alive_rigs

    found = alive_rigs(endpoint_of(connect, None, zenoh_cfg, user, password), timeout)
    if not found:
        raise CommandError(f"no heli service is alive behind {connect} (is `heli serve` running?)")
    for rig_id in found:
        out.print(rig_id)


def monitor(
    rig: RigOpt = None,
    connect: ConnectOpt = DEFAULT_ENDPOINT,
    zenoh_cfg: ZenohConfigOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Decoded samples as JSON lines.")] = False,
    count: Annotated[int | None, typer.Option(help="Stop after N samples.", min=1)] = None,
    runs: Annotated[
        int | None,
        typer.Option(help="Stop once N runs have ended (after their last samples).", min=1),
    ] = None,
    timeout: Annotated[
        float | None, typer.Option(help="Give up when no sample came for this long [s].")
    ] = None,
    view: Annotated[
        bool, typer.Option("--view", help="Live Rerun dashboard of the rig (native viewer).")
    ] = False,
    web: LiveWebOpt = False,
    view_port: LiveWebPortOpt = DEFAULT_WEB_PORT,
    view_grpc_port: LiveGrpcPortOpt = DEFAULT_GRPC_PORT,
    window: Annotated[
        float, typer.Option(help="With --view: the panels' rolling time window [s].", min=0.1)
    ] = LIVE_WINDOW_S,
    rrd: Annotated[
        Path | None,
        typer.Option(
            "--rrd",
            help="Write what the monitor receives to this recording (later runs beside it, "
            "<stem>-<run id>.rrd); readable by heli report and heli compare.",
        ),
    ] = None,
) -> None:
    """Watch a rig live: run state, angles, errors against the funnel, voltages, ‖Ŵ‖, gaps.

    Waits for a service that is not up yet (or went away). With --json, samples are JSON
    lines on stdout and run-state changes are lines on stderr. --view streams the rig's
    telemetry into the Rerun dashboard of a recording (--web: in a browser), --rrd into a file.

    \b
    Examples:
      heli monitor                           # the live table of rig1
      heli monitor --rrd watch.rrd           # and record what it sees
      heli monitor --json --count 1000
    """
    from heli_service.cli.monitor_view import LiveView
    from heli_service.service.client import monitor as run_monitor

    endpoint = endpoint_of(connect, rig, zenoh_cfg, user, password)
    if web and not view:
        raise ConfigError("--web goes with --view (heli monitor --view --web)")
    signal.signal(signal.SIGTERM, _interrupt)  # as Ctrl-C: files closed, the viewer stopped
    recorder, server = _live_outputs(view, web, view_port, view_grpc_port, window, rrd)
    try:
        if as_json:
            _monitor_json(endpoint, count, runs, timeout, recorder)
            return
        live = LiveView(endpoint.rig, console=out)
        hooks = _hooks(live, recorder)
        with live:
            try:
                stats = run_monitor(endpoint, count=count, runs=runs, timeout_s=timeout, **hooks)
            except KeyboardInterrupt:
                return
        if not out.is_terminal:
            out.print()  # the last frame ends its line only on a terminal
        out.print(
            f"{stats.received} samples received of {stats.expected} expected, "
            f"{stats.gaps} gaps ({stats.missing} missing)"
            + (f", {stats.malformed} malformed messages ignored" if stats.malformed else "")
        )
    finally:
        if recorder is not None:
            recorder.close()
        if server is not None:
            server.stop()


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _live_outputs(view: bool, web: bool, web_port: int, grpc_port: int, window: float, rrd):
    """The monitor's Rerun side (None without --view or --rrd) and the web viewer it serves."""
    from heli_service.record import viewer
    from heli_service.record.live import LiveRecorder

    if not view and rrd is None:
        return None, None
    server = None
    url = None
    if view:
        if web or not viewer.has_display():
            if not web:
                err.print("no display: serving the web viewer instead (--web)")
            server = viewer.serve_web([], web_port=web_port, grpc_port=grpc_port, live=True)
            print(f"web viewer: {server.url}", flush=True)
        else:
            viewer.spawn_native_live(grpc_port)
        url = viewer.live_url(grpc_port)

    def told(path: Path, whole: bool, with_config: bool) -> None:
        if not with_config:
            say_warning(
                f"{path} has no run config: heli/<rig>/run/info did not reach this monitor "
                "(may its access list read it?); heli report cannot read the file"
            )
        if whole:
            err.print(f"recording: {path}")
        else:
            say_note(f"{path} holds a run whose end this monitor did not see")

    try:
        return LiveRecorder(rrd=rrd, stream_url=url, window_s=window, on_file=told), server
    except BaseException:
        if server is not None:
            server.stop()
        raise


def _hooks(view, recorder) -> dict[str, Any]:
    """The monitor's callbacks: the terminal (or JSON) view, and the recorder beside it."""
    told = {"on_malformed": say_warning}  # one line, at most every few seconds
    if recorder is None:
        return {
            "on_sample": view.on_sample,
            "on_idle": view.on_idle,
            "on_state": view.on_state,
            **told,
        }

    def sample(values, stats) -> None:
        view.on_sample(values, stats)
        recorder.on_sample(values, stats)

    def idle(stats) -> None:
        view.on_idle(stats)
        recorder.on_idle(stats)

    return {
        "on_sample": sample,
        "on_idle": idle,
        "on_state": view.on_state,
        "on_event": lambda message: recorder.on_event(message.run_id, message.event),
        "on_run_info": recorder.on_run_info,
        **told,
    }


class _JsonView:
    """Samples as JSON lines on stdout, the run's state changes as lines on stderr."""

    def __init__(self, rig: str) -> None:
        self.rig = rig

    def on_sample(self, values, stats) -> None:
        strict = {
            k: v if not isinstance(v, float) or math.isfinite(v) else None
            for k, v in values.items()
        }  # JSON has no ∞: a funnel start's bound is null
        sys.stdout.write(json.dumps(strict) + "\n")

    def on_idle(self, stats) -> None:
        pass

    def on_state(self, stats) -> None:
        print(f"monitor: {stats.describe(self.rig)}", file=sys.stderr, flush=True)


def _monitor_json(endpoint, count: int | None, runs, timeout: float | None, recorder) -> None:
    """Samples as JSON lines on stdout, the run's state changes as lines on stderr."""
    from heli_service.service.client import monitor as run_monitor
    from heli_service.service.protocol import state_key

    def ready() -> None:
        print(f"monitor: subscribed to {state_key(endpoint.rig)}", file=sys.stderr, flush=True)

    hooks = _hooks(_JsonView(endpoint.rig), recorder)
    try:
        run_monitor(endpoint, count=count, runs=runs, timeout_s=timeout, on_ready=ready, **hooks)
    except KeyboardInterrupt:
        pass
    sys.stdout.flush()


def cmd(
    op: Annotated[str, typer.Argument(help=" | ".join(OPS))],
    body: Annotated[str | None, typer.Option(help="JSON request body.")] = None,
    duration: DurationOpt = None,
    variant: Annotated[
        str | None,
        typer.Option(
            help="start: a law the service allows (ppc, no_ppc, classic_ppc, lqr_i, pid, an installed plug-in: [service] laws)."
        ),
    ] = None,
    x0: X0Opt = None,
    rig: RigOpt = None,
    connect: ConnectOpt = DEFAULT_ENDPOINT,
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
    """Send an operator command to a running `heli serve` and print its reply.

    \b
    Examples:
      heli cmd start --variant ppc --duration 30
      heli cmd status
      heli cmd estop
    """
    from heli_service.service.client import command

    if op not in OPS:
        raise ConfigError(f"unknown command '{op}'; use one of: {', '.join(OPS)}")
    data = _request_body(body, duration, variant, x0)
    endpoint = endpoint_of(connect, rig, zenoh_cfg, user, password)
    if attach:
        if op != Op.START:
            raise ConfigError(f"--attach goes with `heli cmd {Op.START}` only")
        _attached(endpoint, data, timeout)
        return
    with_body = data or op in (Op.START, Op.REFERENCE)
    reply = command(endpoint, Op(op), data if with_body else None, timeout)
    out.print_json(json.dumps(reply.to_json()))


def _request_body(
    body: str | None, duration: float | None, variant: str | None, x0: str | None
) -> dict[str, Any]:
    """The JSON body of a command: --body, with --duration, --variant and --x0 on top."""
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
    return data


def _attached(endpoint, data: dict[str, Any], timeout: float) -> None:
    """``cmd start --attach``: stay with the run; exit non-zero unless it ended well."""
    from heli_service.service.client import attached_start

    def started(reply) -> None:
        out.print_json(json.dumps(reply.to_json()))
        err.print("attached: Ctrl-C stops the run; if this client dies, the run e-stops")

    last = attached_start(endpoint, data, timeout, on_started=started)
    out.print_json(json.dumps(last_run_body(last)))
    if last is None or last.status is None or not last.status.ok:
        outcome = "unknown" if last is None else last.ended()
        say_error(f"run ended: {outcome}")
        raise typer.Exit(EXIT_RUN_FAILED)
