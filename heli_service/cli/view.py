"""``heli view``: open recordings in the Rerun viewer (native, or served to a browser).

The command body only; ``heli_service.cli.app`` registers it with ``app.command("view")(view)``.
Errors are :class:`HeliError` (one line, exit 2, printed by ``cli.main``); a web server that
dies while serving is reported here as one ``error:`` line with exit code 1.
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer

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
