"""Read a heli recording back into the loop's row table (rerun-sdk 0.41 ``RrdReader``).

The inverse of :mod:`heli_service.record.writer`: the entity contract is mapped back to the
signal columns of :mod:`heli_service.run.schema`, so metrics, reports and comparisons run on
exactly the numbers the loop produced.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heli_service.errors import RecordingError
from heli_service.record.contract import (
    ENTITIES,
    EVENTS_ENTITY,
    RUNS_ROOT,
    property_name,
)
from heli_service.run.result import Event
from heli_service.run.schema import COLUMN, WIDTH, EventKind

SCALARS = "Scalars:scalars"


@dataclass
class RecordedRun:
    """One run as read from a recording."""

    path: Path
    prefix: str
    properties: dict[str, Any]  #: the ``heli`` recording properties (run id, variant, …)
    result: dict[str, Any]  #: the ``result`` properties (status, metrics, …); {} if cut short
    samples: np.ndarray  #: (n, WIDTH) in the order of ``signals.NAMES``
    events: list[Event] = field(default_factory=list)

    @property
    def label(self) -> str:
        """The run's label in a comparison, else its variant (``ppc`` / ``no_ppc``)."""
        if self.prefix:
            return self.prefix.rsplit("/", 1)[-1]
        return str(self.properties.get("variant", self.path.stem))

    @property
    def config_data(self) -> dict[str, Any]:
        return json.loads(self.properties["config_json"])

    def column(self, name: str) -> np.ndarray:
        return self.samples[:, COLUMN[name]]


def _first(value: Any) -> Any:
    return value[0] if isinstance(value, list) and len(value) == 1 else value


def _open(path: Path):
    from rerun.chunk import RrdReader

    if not path.exists():
        raise RecordingError(f"{path} does not exist")
    if not path.is_file():
        raise RecordingError(f"{path} is not a file")
    try:
        with warnings.catch_warnings():  # a .partial file has no footer; it is still readable
            warnings.simplefilter("ignore")
            return list(RrdReader(str(path)).stream())
    except Exception as exc:  # the reader signals bad files with several exception types
        raise RecordingError(
            f"{path} cannot be read as a Rerun recording (truncated, damaged or not an .rrd: {exc})"
        ) from None


def read_runs(path: Path | str) -> list[RecordedRun]:
    """Every run in ``path``: the one run of a plain recording, or each run of a comparison."""
    path = Path(path)
    chunks = _open(path)
    head, tail = f"/__properties/{RUNS_ROOT}.", ".heli"
    labels = sorted(
        {
            str(c.entity_path)[len(head) : -len(tail)]
            for c in chunks
            if str(c.entity_path).startswith(head) and str(c.entity_path).endswith(tail)
        }
    )
    if not labels:
        return [run_from_chunks(path, chunks)]
    order = _comparison_order(chunks)
    labels.sort(key=lambda label: order.index(label) if label in order else len(order))
    return [run_from_chunks(path, chunks, f"{RUNS_ROOT}/{label}") for label in labels]


def _comparison_order(chunks: list) -> list[str]:
    for chunk in chunks:
        if str(chunk.entity_path) == "/__properties/comparison":
            row = chunk.to_record_batch().to_pylist()[0]
            return list(json.loads(_first(row.get("labels", "[]"))))
    return []


def read_run(path: Path | str, prefix: str = "") -> RecordedRun:
    """Read the run recorded in ``path`` (under ``/<prefix>`` for comparison recordings)."""
    path = Path(path)
    chunks = _open(path)
    return run_from_chunks(path, chunks, prefix)


def run_from_chunks(path: Path, chunks: list, prefix: str = "") -> RecordedRun:
    """Assemble one run from already loaded chunks."""
    root = f"/{prefix.strip('/')}" if prefix.strip("/") else ""
    props: dict[str, Any] = {}
    result: dict[str, Any] = {}
    prop_heli = "/__properties/" + property_name(root.strip("/"), "heli")
    prop_result = "/__properties/" + property_name(root.strip("/"), "result")
    per_entity: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    events: list[Event] = []
    wanted = {f"{root}/{name}": name for name in ENTITIES}
    events_path = f"{root}/{EVENTS_ENTITY}"
    for chunk in chunks:
        entity = str(chunk.entity_path)
        if entity in (prop_heli, prop_result):
            row = chunk.to_record_batch().to_pylist()[0]
            target = props if entity == prop_heli else result
            target.update({k: _first(v) for k, v in row.items() if not k.startswith("rerun.")})
        elif entity in wanted:
            batch = chunk.to_record_batch()
            if SCALARS not in batch.schema.names or "step" not in batch.schema.names:
                continue
            step = batch.column("step").to_numpy()
            time_s = batch.column("time").cast("int64").to_numpy() * 1e-9
            column = batch.column(SCALARS)
            values = column.flatten().to_numpy(zero_copy_only=False).reshape(len(step), -1)
            per_entity.setdefault(wanted[entity], []).append((step, time_s, values))
        elif entity == events_path:
            batch = chunk.to_record_batch()
            if {"time", "kind", "TextLog:text"} <= set(batch.schema.names):
                events.extend(_events(batch))
    if not props:
        raise RecordingError(
            f"{path} is not a heli run recording (no heli properties"
            + (f" under /{prefix}" if prefix else "")
            + ")"
        )
    samples = _assemble(path, per_entity)
    events.sort(key=lambda event: (event.step, event.time_s))
    return RecordedRun(path, prefix, props, result, samples, events)


def _events(batch) -> list[Event]:
    """The events of one chunk of ``/events`` (text, kind and data as the writer logged them)."""
    times = batch.column("time").cast("int64").to_numpy() * 1e-9
    columns = (batch.column(name).to_pylist() for name in ("step", "kind", "TextLog:text", "data"))
    return [
        Event(
            int(step),
            float(time_s),
            EventKind(_first(kind)),
            _first(text),
            json.loads(_first(data)),
        )
        for time_s, step, kind, text, data in zip(times.tolist(), *columns, strict=True)
    ]


def _assemble(path: Path, per_entity: dict) -> np.ndarray:
    if "tracking/pitch" not in per_entity:
        return np.empty((0, WIDTH))
    steps = np.unique(np.concatenate([s for s, _, _ in per_entity["tracking/pitch"]]))
    rows = np.full((len(steps), WIDTH), np.nan)
    rows[:, COLUMN["step"]] = steps
    for name, parts in per_entity.items():
        step = np.concatenate([s for s, _, _ in parts])
        time_s = np.concatenate([t for _, t, _ in parts])
        values = np.concatenate([v for _, _, v in parts])
        index = np.searchsorted(steps, step)
        ok = (index < len(steps)) & (steps[np.minimum(index, len(steps) - 1)] == step)
        index, values, time_s = index[ok], values[ok], time_s[ok]
        rows[index, COLUMN["time_s"]] = time_s
        columns = ENTITIES[name].columns
        if ENTITIES[name].funnel:  # e, +I, −I: NaN bound means ∞ (funnel start)
            rows[index, COLUMN[columns[0]]] = values[:, 0]
            rows[index, COLUMN[columns[1]]] = np.where(np.isnan(values[:, 1]), np.inf, values[:, 1])
        else:
            for j, column in enumerate(columns):
                rows[index, COLUMN[column]] = values[:, j]
    complete = ~np.isnan(rows[:, COLUMN["time_s"]])
    return rows[complete]
