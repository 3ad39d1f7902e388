"""What the commands share: their options, option parsing into a config, output lines and tables.

Every user-facing error is one line on stderr, ``error: <what is wrong and how to fix it>``,
with exit code 2 for bad input and 1 for a run that ended in a fault; never a traceback.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import tomllib
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from heli_service import config as config_mod
from heli_service.core.metrics import METRIC_NAMES, METRIC_UNITS
from heli_service.errors import ConfigError
from heli_service.schema import PlantKind, Variant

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


def say_warning(message: str) -> None:
    """One line about something doubtful the command goes on with (``warning: …``)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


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


def fmt(value: float | None) -> str:
    """A number as a table shows it: 4 significant digits, "–" for none or NaN."""
    if value is None:
        return "–"
    if isinstance(value, int):
        return str(value)
    if value != value:
        return "–"
    return f"{value:.4g}"


def metrics_table(metrics: dict[str, dict[str, float]], title: str) -> Table:
    """Rows = metrics (with their units), columns = axes."""
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    table.add_column("unit")
    for axis in metrics:
        table.add_column(axis, justify="right")
    for name in METRIC_NAMES:
        if not any(name in metrics[axis] for axis in metrics):
            continue  # a metric the run's law has not (a funnel's)
        values = (fmt(metrics[axis].get(name, math.nan)) for axis in metrics)
        table.add_row(name, METRIC_UNITS[name], *values)
    return table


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
#: a live view's options (``heli run --view``, ``heli monitor --view``); the ports default to
#: record.viewer's DEFAULT_WEB_PORT / DEFAULT_GRPC_PORT
LiveWebOpt = Annotated[
    bool, typer.Option("--web", help="With --view: serve the web viewer on 127.0.0.1.")
]
LiveWebPortOpt = Annotated[int, typer.Option(help="With --view --web: HTTP port.")]
LiveGrpcPortOpt = Annotated[int, typer.Option(help="With --view: the viewer's gRPC port.")]


VariantOpt = Annotated[
    str | None,
    typer.Option(
        "--variant",
        help="Control law: ppc (global PPC, the seed; default), no_ppc (the seed's ablation), "
        "classic_ppc (conventional PPC), lqr_i (LQR with integral action, Quanser's "
        "courseware), pid (a PID per axis), or an installed plug-in's name (heli laws).",
    ),
]

LawOpt = Annotated[
    str | None,
    typer.Option(
        "--law",
        metavar="MODULE:ATTRIBUTE",
        help="A law of your own, not installed: a heli_service.plugin.PluginLaw importable "
        "as MODULE:ATTRIBUTE (e.g. my_laws:SMC, with my_laws on PYTHONPATH); the run takes it.",
    ),
]


def law_overrides(variant: str | None, ppc: bool | None, law: str | None) -> dict[str, Any]:
    """The ``run.*`` overrides ``--variant``, ``--ppc/--no-ppc`` and ``--law`` stand for
    (``--law`` loads the law now: a one-line ConfigError for what is wrong with it)."""
    chosen = chosen_variant(variant, ppc)
    if law is None:
        return {} if chosen is None else {"run.variant": str(chosen)}
    from heli_service import plugin

    loaded = plugin.load(law)
    if chosen is not None and str(chosen) != loaded.name:
        raise ConfigError(f"--law {law} is the law {loaded.name!r}, not --variant {chosen}")
    return {"run.variant": loaded.name, "run.law_from": law}


PpcOpt = Annotated[
    bool | None,
    typer.Option("--ppc/--no-ppc", help="Aliases of --variant ppc / --variant no_ppc."),
]


def laws_with(variants: str | None, law: str | None) -> tuple[str | None, dict[str, Any]]:
    """``--variants`` and ``--law`` of a compare or a sweep: the law loaded now (a one-line
    ConfigError for what is wrong with it), the variants (default: ppc and that law) and
    the override that lets every run's process find it."""
    if law is None:
        return variants, {}
    from heli_service import plugin

    loaded = plugin.load(law)
    return variants or f"ppc,{loaded.name}", {"run.law_from": law}


def chosen_variant(variant: str | None, ppc: bool | None) -> str | None:
    """The variant ``--variant`` or its alias ``--ppc/--no-ppc`` names (None: the config's);
    a ConfigError when the two disagree."""
    if ppc is None:
        return variant
    alias = Variant.PPC if ppc else Variant.NO_PPC
    if variant is not None and variant != alias:
        flag = "--ppc" if ppc else "--no-ppc"
        raise ConfigError(f"{flag} contradicts --variant {variant}; give one of them")
    return alias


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
        if plant not in set(PlantKind):
            kinds = ", ".join(PlantKind)
            raise ConfigError(f"unknown plant '{plant}'; use one of: {kinds}")
        overrides["plant.kind"] = plant
    if port is not None:
        overrides["plant.serial.port"] = port
    try:
        return config_mod.load(config_file, overrides)
    except ConfigError as exc:
        if exc.key is None or not set_:
            raise
        from heli_service.config_docs import set_hint

        hint = set_hint(exc.key)
        raise ConfigError(f"{exc}; {hint}" if hint else str(exc)) from None


def confirm_hardware(cfg: config_mod.Config, yes: bool) -> None:
    """Real hardware is energised only with --yes or an interactive yes."""
    if not cfg.plant.kind.hardware or yes:
        return
    where = (
        cfg.plant.serial.port if cfg.plant.kind is PlantKind.SERIAL else cfg.plant.quanser.card_type
    )
    if sys.stdin.isatty():
        if typer.confirm(f"Energise the {cfg.plant.kind} rig ({where}) now?", default=False):
            return
        raise typer.Exit(EXIT_INTERRUPTED)
    raise ConfigError(f"refusing to energise the {cfg.plant.kind} rig ({where}) without --yes")


def stop_on_signals() -> threading.Event:
    """An event that Ctrl-C (SIGINT) or SIGTERM sets, for commands that run until told."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
