"""heli_service: adaptive NN control with global prescribed performance for the 2-DOF helicopter.

In a notebook, :func:`load` reads a recording back::

    import heli_service

    run = heli_service.load("recordings/x.rrd")  # a comparison: load(path, run="no_ppc")
    run.signals["e_yaw"]  # every signal of schema.py SIGNALS by name: numpy arrays
    run.events  # run started/stopped, funnel, saturation, …: kind, step, time_s, data
    run.config  # the validated config the run was made with (run.config.run.rate_hz)
    run.metrics  # {"pitch": {...}, "yaw": {...}}, recomputed from the samples
    run.result  # how it ended: status, reason, outcome, metrics (typed: RunSummary)
    run.to_dataframe()  # the signals as a pandas DataFrame (pip install 'heli-service[pandas]')
    table = heli_service.load_many("recordings/")  # a folder, or a list of paths
    table.to_dataframe()  # one row per run: id, law, plant, status, outcome, metrics

Importing the package stays cheap: Rerun's reader loads on the first :func:`load`.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Iterable

    from heli_service.record.readback import RecordedRun, RunTable

try:
    __version__ = version("heli-service")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"


def load(path: str | Path, run: str | None = None) -> RecordedRun:
    """The run recorded in ``path`` (a ``heli run`` or ``heli compare`` .rrd) for a notebook.

    Returns a :class:`~heli_service.record.readback.RecordedRun`: ``signals`` (name → numpy
    array; s, rad, rad/s, V as in ``schema.py``), ``events``, ``config`` (a validated
    :class:`~heli_service.config.Config`), ``metrics`` (per axis) and ``result`` (status,
    reason). A comparison recording holds several runs: ``run`` names one by its label.
    An unfinished recording is read as far as it goes (``result`` is then empty).
    Raises :class:`~heli_service.errors.RecordingError` for a file that is not a heli run.
    """
    from heli_service.record.readback import pick_run, read_runs

    return pick_run(read_runs(path), run, path)


def load_many(paths: str | Path | Iterable[str | Path]) -> RunTable:
    """Many runs as one table (:class:`~heli_service.record.readback.RunTable`: a row per run,
    each comparison's runs each a row): ``paths`` a folder (its ``*.rrd``, newest name last)
    or recordings. Each file is read whole (seconds for hundreds of 20 s runs); a file that
    is not a heli recording raises :class:`~heli_service.errors.RecordingError` naming it."""
    from heli_service.errors import RecordingError
    from heli_service.record.readback import RunTable, read_runs, run_row

    if isinstance(paths, str | Path):
        folder = Path(paths)
        if not folder.is_dir():
            raise RecordingError(f"{folder} is not a folder; give a folder or a list of paths")
        files = sorted(folder.glob("*.rrd"))
    else:
        files = [Path(p) for p in paths]
    return RunTable([run_row(run) for path in files for run in read_runs(path)])
