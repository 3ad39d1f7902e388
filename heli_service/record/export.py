"""A recorded run's samples as CSV, Parquet or MATLAB .mat (``heli export``).

Every format holds every signal of :data:`heli_service.schema.SIGNALS`, under its own
name and in its order, exactly as :func:`heli_service.record.readback.read_run` gives it back
(a bound of ``inf`` is ∞: a funnel start), and each signal's unit
(:data:`~heli_service.schema.UNITS`: s, rad, rad/s, rad·s, V; 1 dimensionless). CSV: a header
of the names, a second header line of the units (MATLAB: ``readtable(f, 'VariableUnitsLine',
2)``; pandas: ``read_csv(f, header=[0, 1])``), then one row per sample, each float written as
its ``repr`` (which reads back to the same float). Parquet: each field's unit in its metadata
(``unit``), and the events, the config and the recording properties as JSON text in the file's
metadata (``heli.events``, ``heli.config``, ``heli.properties``, ``heli.result``). A .mat file:
one column vector per signal, ``units`` a struct of the same names (``units.pitch`` is
``'rad'``), ``events`` a struct of columns (``step``, ``time_s``, ``kind``, ``message``,
``data_json``), and ``config_json`` / ``properties_json`` / ``result_json`` as strings
(MATLAB: ``jsondecode(config_json)``).

pyarrow comes with rerun-sdk; scipy is a dependency. Both are imported only when a file of
their format is written.
"""

from __future__ import annotations

import csv
import json
import os
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from heli_service.errors import ConfigError, RecordingError
from heli_service.run.result import json_safe

if TYPE_CHECKING:  # readback loads rerun (~0.35 s): not for `heli --help`
    from heli_service.record.readback import RecordedRun

#: The metadata keys of a Parquet export (JSON text each).
PARQUET_METADATA = ("heli.events", "heli.config", "heli.properties", "heli.result")


class ExportFormat(StrEnum):
    """What ``heli export`` writes; the value is also the default file suffix."""

    CSV = "csv"
    PARQUET = "parquet"
    MAT = "mat"


def export_format(given: ExportFormat | None, out: Path | None) -> ExportFormat:
    """The format ``--format`` gives, else the one ``--out``'s suffix names; a ConfigError
    when they contradict each other or neither says."""
    suffix = out.suffix.lower().lstrip(".") if out is not None else ""
    named = ExportFormat(suffix) if suffix in set(ExportFormat) else None
    if given is not None:
        if out is not None and suffix and named is not given:
            raise ConfigError(
                f"--out {out} has the suffix .{suffix} but --format is {given.value}; make"
                f" them agree (e.g. --out {out.with_suffix('.' + given.value)})"
            )
        return given
    if named is None:
        shown = f"--out {out} has no suffix it names" if out is not None else "no --out"
        raise ConfigError(
            f"which format? {shown}: give --format csv|parquet|mat, or an --out ending in"
            " .csv, .parquet or .mat"
        )
    return named


def default_path(recording: Path, fmt: ExportFormat) -> Path:
    """Next to the recording, with the format's suffix: ``runs/x.rrd`` → ``runs/x.csv``."""
    return recording.with_suffix(f".{fmt.value}")


def signals_of(run: RecordedRun) -> dict[str, np.ndarray]:
    """Each signal of the run by its schema name, a plug-in's own by the names it gives them
    (:attr:`RecordedRun.signals`; float64 columns, ``step`` as int64)."""
    columns = dict(run.signals)
    columns["step"] = columns["step"].astype(np.int64)
    return columns


def events_json(run: RecordedRun) -> str:
    """The run's events as a JSON list of ``{step, time_s, kind, message, data}``."""
    return json.dumps(
        json_safe(
            [
                {
                    "step": e.step,
                    "time_s": e.time_s,
                    "kind": str(e.kind),
                    "message": e.message,
                    "data": dict(e.data),
                }
                for e in run.events
            ]
        )
    )


def export_run(run: RecordedRun, fmt: ExportFormat, path: Path, force: bool = False) -> Path:
    """Write ``run`` to ``path`` in ``fmt``; an existing ``path`` is refused unless ``force``.

    The file is written beside the target and renamed over it once whole, so a failed export
    leaves no half file (and, with ``force``, the old one intact).
    """
    path = Path(path)
    if path.exists() and not force:
        raise RecordingError(f"{path} already exists; pass --force to replace it, or pick --out")
    if path.is_dir():
        raise RecordingError(f"{path} is a folder; pick a file name with --out")
    if not path.parent.is_dir():
        raise RecordingError(f"folder {path.parent} does not exist; create it or pick --out")
    writing = path.with_name(f".{path.name}.writing")
    try:
        WRITERS[fmt](run, writing)
        os.replace(writing, path)
    except OSError as exc:
        raise RecordingError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        writing.unlink(missing_ok=True)
    return path


def write_csv(run: RecordedRun, path: Path) -> None:
    """A header of the signal names, a line of their units, then one row per sample (floats as
    ``repr``)."""
    columns, units = signals_of(run), run.units
    rows = zip(*(column.tolist() for column in columns.values()), strict=True)
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        writer.writerow(units[name] for name in columns)
        writer.writerows([repr(v) for v in row] for row in rows)


def write_parquet(run: RecordedRun, path: Path) -> None:
    """One column per signal, its unit in the field's metadata; events, config and properties
    in the file's metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns, units = signals_of(run), run.units
    schema = pa.schema(
        [
            pa.field(name, pa.array(values[:0]).type, metadata={"unit": units[name]})
            for name, values in columns.items()
        ]
    )
    table = pa.table(columns, schema=schema)
    texts = (
        events_json(run),
        run.config.model_dump_json(),
        json.dumps(json_safe(run.properties)),
        json.dumps(None if run.result is None else run.result.to_json()),
    )
    table = table.replace_schema_metadata(dict(zip(PARQUET_METADATA, texts, strict=True)))
    pq.write_table(table, path)


def write_mat(run: RecordedRun, path: Path) -> None:
    """MATLAB 5 format: a column per signal, ``events`` a struct, the config as JSON text."""
    from scipy.io import savemat

    def cells(values: list[str]) -> np.ndarray:
        array = np.empty((len(values), 1), dtype=object)
        array[:, 0] = values
        return array

    events = {
        "step": np.array([e.step for e in run.events], dtype=np.int64),
        "time_s": np.array([e.time_s for e in run.events], dtype=float),
        "kind": cells([str(e.kind) for e in run.events]),
        "message": cells([e.message for e in run.events]),
        "data_json": cells([json.dumps(json_safe(dict(e.data))) for e in run.events]),
    }
    columns, units = signals_of(run), run.units
    variables = {
        **columns,
        "units": {name: units[name] for name in columns},
        "events": events,
        "config_json": run.config.model_dump_json(),
        "properties_json": json.dumps(json_safe(run.properties)),
        "result_json": json.dumps(None if run.result is None else run.result.to_json()),
    }
    with path.open("wb") as file:  # a file object: savemat would add ".mat" to a name
        savemat(file, variables, oned_as="column", do_compression=True)


WRITERS = {
    ExportFormat.CSV: write_csv,
    ExportFormat.PARQUET: write_parquet,
    ExportFormat.MAT: write_mat,
}
