"""``heli rig check``: commission a rig (signs, rest angle, motors, watchdog, a closed-loop
hold) before any run."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from heli_service.cli.common import (
    EXIT_RUN_FAILED,
    ConfigOpt,
    SetOpt,
    YesOpt,
    confirm_hardware,
    experiment_config,
    out,
    say_error,
    say_note,
)
from heli_service.errors import ConfigError
from heli_service.run.rig_check import CheckSettings

DEFAULT = CheckSettings()

rig_app = typer.Typer(help="Commission a rig before controller runs.", no_args_is_help=True)


class StdinOperator:
    """The operator at a terminal: instructions on stdout, live angles, answers from stdin."""

    def __init__(self) -> None:
        self._live = sys.stdout.isatty()

    def say(self, line: str) -> None:
        if self._live:
            print("\r\033[K", end="")
        print(line, flush=True)

    def show(self, pitch_deg: float, yaw_deg: float) -> None:
        if self._live:  # a pipe (a scripted session) gets the instructions, not 10 lines/s
            print(f"\r\033[K  pitch {pitch_deg:+7.2f}°   yaw {yaw_deg:+8.2f}°", end="", flush=True)

    def ask(self, question: str) -> bool:
        self.say(f"{question} [y/N]")
        line = sys.stdin.readline()
        return line.strip().lower() in ("y", "yes")


@rig_app.command("check")
def check(
    config_file: ConfigOpt = None,
    set_: SetOpt = None,
    yes: YesOpt = False,
    pitch_pulse_v: Annotated[
        float,
        typer.Option(
            help="Pitch pulse [V]; must exceed the ~9.4 V that holds the body on its rest.",
            min=0,
            max=24,
        ),
    ] = DEFAULT.pitch_pulse_v,
    yaw_pulse_v: Annotated[
        float, typer.Option(help="Yaw pulse [V].", min=0, max=15)
    ] = DEFAULT.yaw_pulse_v,
    pulse_s: Annotated[
        float, typer.Option(help="Length of each pulse [s].", min=0.01, max=1)
    ] = DEFAULT.pulse_s,
    plant: Annotated[
        str | None,
        typer.Option(
            help="quanser (a Quanser card), or serial (a serial DAQ, or `heli emulator"
            " --rehearse` to rehearse the check without a rig); default the config's"
            " plant.kind if it is one of them, else quanser."
        ),
    ] = None,
    port: Annotated[
        str | None, typer.Option(help="With --plant serial: the device's path.")
    ] = None,
    loop_s: Annotated[
        float,
        typer.Option(
            help="Length of the closed-loop hold [s], the last step (soft start included).",
            min=2,
            max=60,
        ),
    ] = DEFAULT.loop_s,
) -> None:
    """Check a rig by hand, with short motor pulses, its watchdog and a closed-loop hold;
    remember the result.

    Start with the body resting on its stop (the encoders are zeroed there, and again before
    the hold). The result goes
    to <config>.rig-check.json next to the config (rig-check.json without one); quanser runs
    whose rig and config match no passed check say so.

    \b
    Examples:
      heli rig check --plant serial --port /dev/pts/3 --yes
      heli rig check --plant quanser --config rig.toml --yes
    """
    from heli_service.cli.run import recorder_taps
    from heli_service.run.loop import run_experiment
    from heli_service.run.plant import open_plant
    from heli_service.run.prepare import prepare_run
    from heli_service.run.rig_check import check_path, remember, run_check

    if plant not in (None, "quanser", "serial"):
        raise ConfigError(f"heli rig check runs on --plant quanser or serial, not {plant!r}")
    cfg = experiment_config(config_file, set_, plant=plant, port=port)
    if not cfg.plant.kind.hardware:  # the config names no rig: a Quanser card's check
        cfg = experiment_config(config_file, set_, plant="quanser", port=port)
    confirm_hardware(cfg, yes)
    settings = CheckSettings(
        pitch_pulse_v=pitch_pulse_v, yaw_pulse_v=yaw_pulse_v, pulse_s=pulse_s, loop_s=loop_s
    )

    def recorded_hold(loop_cfg, driver):
        # the hold is the check itself: it starts without "this rig has no passed check"
        prepared = prepare_run(loop_cfg)
        taps = recorder_taps(prepared)
        return run_experiment(
            loop_cfg, driver=driver, taps=taps, info=prepared.info, notice=say_note
        )

    result = run_check(lambda: open_plant(cfg), cfg, StdinOperator(), settings, recorded_hold)
    path = check_path(config_file)
    remember(path, cfg, result)
    if result.recording is not None:
        out.print(f"closed-loop hold recorded: {result.recording}")
    if not result.passed:
        say_error(f"rig check failed: {result.reason}")
        raise typer.Exit(EXIT_RUN_FAILED)
    out.print(f"rig check passed: {result.reason}; remembered in {path}")
