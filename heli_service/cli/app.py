"""``heli``: the command line (Typer). A thin layer over functions that can be called directly.

The commands live in the modules of this package, grouped by what they work on; this one
wires them into one app and turns every known error into one line (``main``).
"""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer

from heli_service.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    EXIT_RUN_FAILED,
    out,
    say_error,
)
from heli_service.errors import HeliError

app = typer.Typer(
    help="Run, record and compare adaptive controllers on the Quanser 2-DOF helicopter.",
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[s]" is a unit, not a markup tag
)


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


def _register() -> None:
    from heli_service.cli import (
        catalog,
        config_keys,
        devices,
        laws,
        rig,
        run,
        service,
        sweep,
        view,
    )

    for command in (
        run.run,
        view.compare,
        sweep.sweep,
        view.report,
        view.export,
        catalog.ls,
        catalog.tag,
        catalog.note,
        catalog.rm,
        catalog.prune,
        service.serve,
        service.router,
        service.rigs,
        service.monitor,
        service.cmd,
        devices.emulator,
        view.view,
        laws.laws,
    ):
        app.command()(command)
    app.add_typer(rig.rig_app, name="rig")
    app.add_typer(config_keys.config_app, name="config")


_register()

#: how a value of each option is written, where its type alone says too little
METAVARS = {
    "--set": "KEY=VALUE",
    "--vary": "KEY=SPEC",
    "--x0": "θ,φ,θ̇,φ̇",
    "--variant": "LAW",
    "--variants": "LAW,LAW,…",
    "--labels": "LABEL,LABEL,…",
    "--plant": "sim|serial|quanser",
    "--port": "DEVICE",
    "--connect": "ENDPOINT",
    "--listen": "ENDPOINT",
    "--scheduler": "tcp://HOST:PORT",
    "--body": "JSON",
    "--config": "FILE.toml",
    "--zenoh-config": "FILE.json5",
    "--rig": "RIG",
    "--run": "RUN_ID",
    "--user": "NAME",
    "--password": "TEXT",
}
#: ... and by its type otherwise (Typer's own reads ``<float range>``, ``<list[str]>``)
TYPE_METAVARS = {"float": "NUMBER", "int": "N", "path": "PATH", "str": "TEXT"}


def readable(command) -> None:
    """Give every option of ``command`` (and its subcommands) a metavar as a user writes the
    value: ``--set KEY=VALUE``, ``--duration NUMBER``, not ``<list[str]>``, ``<float>``."""
    from typer.core import TyperOption

    for sub in getattr(command, "commands", {}).values():
        readable(sub)
    for param in command.params:
        if not isinstance(param, TyperOption) or param.is_flag or param.metavar is not None:
            continue
        name = next((o for o in param.opts if o.startswith("--")), "")
        shown = param.display_type(typer.Context(command)).strip("<>")
        kind = shown.split()[0].removeprefix("list[").removesuffix("]")
        if name.endswith("port") and kind == "int":  # a TCP port, not a serial device
            param.metavar = "PORT"
        elif name in METAVARS:
            param.metavar = METAVARS[name]
        elif kind in TYPE_METAVARS:
            param.metavar = TYPE_METAVARS[kind]


def main() -> None:
    """Console-script entry point: run the app, turn every known error into one line."""
    try:
        args = sys.argv[1:] or ["--help"]  # `heli` alone: the help, and nothing failed
        command = typer.main.get_command(app)
        readable(command)
        code = command(args=args, standalone_mode=False)  # a typer.Exit comes back as its code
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
