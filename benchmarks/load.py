"""What the real-time benchmarks share: the ``--hog`` and ``--priority`` options, the CPU hog."""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from heli_service.run.realtime import DEFAULT_REALTIME_PRIORITY


def add_load_options(parser: argparse.ArgumentParser) -> None:
    """``--hog`` (beside a busy-looping process) and ``--priority N`` (run.realtime_priority)."""
    parser.add_argument("--hog", action="store_true", help="beside a busy-looping process")
    parser.add_argument(
        "--priority",
        type=int,
        default=DEFAULT_REALTIME_PRIORITY,
        help=f"run.realtime_priority (default {DEFAULT_REALTIME_PRIORITY}, the config's; 0 = normal scheduling)",
    )


@contextmanager
def cpu_hog(enabled: bool) -> Iterator[bool]:
    """``python3 -c "while True: pass"`` for the duration of the block, when ``enabled``."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if enabled else None
    try:
        yield hog is not None
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
