"""``heli emulator``: the serial DAQ emulated on a pseudo-terminal."""

from __future__ import annotations

from typing import Annotated

import typer

from heli_service import config as config_mod
from heli_service.cli.common import (
    ConfigOpt,
    SeedOpt,
    say_note,
    stop_on_signals,
)
from heli_service.schema import DEFAULT_REALTIME_PRIORITY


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
        float | None,
        typer.Option(help="Stop answering at this time [s after the host configured it].", min=0),
    ] = None,
    freeze_for: Annotated[float, typer.Option(help="... for this long [s].", min=0)] = 0.05,
    vanish_at: Annotated[
        float | None,
        typer.Option(help="Close the device at this time [s after the host configured it].", min=0),
    ] = None,
    duration: Annotated[float | None, typer.Option(help="Exit after this long [s].", min=0)] = None,
    seed: SeedOpt = None,
    config_file: ConfigOpt = None,
    priority: Annotated[
        int,
        typer.Option(
            help="SCHED_FIFO priority 1-99 of the device loop where allowed, as "
            "run.realtime_priority (0: normal scheduling).",
            min=0,
            max=99,
        ),
    ] = DEFAULT_REALTIME_PRIORITY,
    rehearse: Annotated[
        bool,
        typer.Option(
            "--rehearse",
            help="Move the body as an operator's hand does in `heli rig check` (lift to level,"
            " back, a quarter turn of yaw, back), to rehearse the check without a rig.",
        ),
    ] = False,
) -> None:
    """Emulate the serial DAQ on a pseudo-terminal (its path is the first line on stdout).

    The plant behind it is ``[plant.params]`` of the config (Quanser defaults), resting at
    −40.5° pitch; the log of applied outputs, watchdog and faults goes to stderr.

    \b
    Examples:
      heli emulator                       # prints the pseudo-terminal to give --port
      heli emulator --latency-ms 2 --drop 0.01   # a slow, lossy link
      heli run --plant serial --port /dev/pts/3 --yes
    """
    from drivers.emulator import DeviceEmulator, Faults, rehearsal_hand

    cfg = config_mod.load(config_file)
    device = DeviceEmulator(
        cfg.plant.true_params(),
        faults=Faults(corrupt, drop, latency_ms * 1e-3, freeze_at, freeze_for, vanish_at),
        calibration=cfg.plant.calibration.build(),
        seed=seed or 0,
        hand=rehearsal_hand if rehearse else None,
    )
    from heli_service.run.realtime import realtime_thread

    print(device.open(), flush=True)
    stop = stop_on_signals()
    with realtime_thread(priority) as note:
        if note:
            say_note(note.replace("run.realtime_priority", "--priority"))
        code = device.serve(duration, stop=stop)
    raise typer.Exit(code)
