"""What goes into a recording stream, per the entity contract of DESIGN §6: one
``send_columns`` per entity for a block of loop rows, the events, the properties, the series'
names and colours. :class:`~heli_service.record.stream_writer.StreamWriter` owns one run's
stream with these; a monitor's live view
(:class:`~heli_service.record.live_stream.LiveStream`) sends with them too.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from heli_service.errors import RecordingError
from heli_service.record.contract import (
    APPLICATION_ID,
    ENTITY_TABLE,
    EVENT_DATA_FIELD,
    EVENT_KIND_FIELD,
    EVENT_LEVELS,
    EVENTS_ENTITY,
    STEP_TIMELINE,
    TIME_TIMELINE,
    Entity,
    entity_path,
    property_name,
    run_colors,
)
from heli_service.record.rrd_file import disk_cause, keep_whole
from heli_service.run.result import Event, RunInfo, RunResult, json_safe
from heli_service.schema import COLUMN

if TYPE_CHECKING:  # rerun loads only where a stream is opened (~0.35 s)
    import rerun as rr


def entity_block(entity: Entity, rows: np.ndarray) -> np.ndarray:
    """The (n, k) block of one entity's series from loop rows (∞ bounds become NaN gaps)."""
    block = rows[:, [COLUMN[c] for c in entity.columns]]
    if entity.funnel:  # e, +I, −I
        bound = np.where(np.isfinite(block[:, 1]), block[:, 1], np.nan)
        block = np.column_stack((block[:, 0], bound, -bound))
    return block


def send_styles(
    rec: rr.RecordingStream,
    root: str = "",
    label: str = "",
    index: int = 0,
    entities: Sequence[Entity] = ENTITY_TABLE,
) -> None:
    """Name and colour every series of ``entities`` (the run's law's:
    :func:`~heli_service.record.contract.entities_of`) once (static); in a comparison, names
    carry the label."""
    import rerun as rr

    for entity in entities:
        shown = [f"{n} ({label})" for n in entity.series] if label else list(entity.series)
        rec.log(
            entity_path(root, entity.path),
            rr.SeriesLines(
                names=shown,
                colors=np.array(run_colors(entity, index, bool(label)), dtype=np.uint32),
            ),
            static=True,
        )


def time_indexes(rows: np.ndarray) -> list:
    """The ``time`` and ``step`` index columns of a block of loop rows."""
    import rerun as rr

    return [
        rr.TimeColumn(TIME_TIMELINE, duration=rows[:, COLUMN["time_s"]]),
        rr.TimeColumn(STEP_TIMELINE, sequence=rows[:, COLUMN["step"]].astype(np.int64)),
    ]


def send_rows(
    rec: rr.RecordingStream,
    rows: np.ndarray,
    root: str = "",
    entities: Sequence[Entity] = ENTITY_TABLE,
) -> None:
    """One ``send_columns`` per entity of ``entities`` (the run's law's) for a block of loop
    rows."""
    import rerun as rr

    n = len(rows)
    if n == 0:
        return
    indexes = time_indexes(rows)
    for entity in entities:
        block = entity_block(entity, rows)
        rec.send_columns(
            entity_path(root, entity.path),
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=block.reshape(-1)).partition([block.shape[1]] * n),
        )


def send_event(rec: rr.RecordingStream, event: Event, root: str = "") -> None:
    """One line of the event log at the event's own time; kind and data ride along typed."""
    import rerun as rr

    rec.set_time(TIME_TIMELINE, duration=event.time_s)
    rec.set_time(STEP_TIMELINE, sequence=event.step)
    typed: dict[str, Any] = {
        EVENT_KIND_FIELD: str(event.kind),
        EVENT_DATA_FIELD: json.dumps(json_safe(dict(event.data))),
    }
    rec.log(
        entity_path(root, EVENTS_ENTITY),
        rr.TextLog(event.message, level=EVENT_LEVELS.get(event.kind, "INFO")),
        rr.AnyValues(**typed),
    )


def send_properties(rec: rr.RecordingStream, name: str, values: Mapping, root: str = "") -> None:
    """Recording properties ``name`` (of the run under ``root`` inside a comparison)."""
    import rerun as rr

    rec.send_property(property_name(root, name), rr.AnyValues(**dict(values)))


def run_properties(info: RunInfo) -> dict:
    """The ``heli`` properties of a run: identity, provenance and the full config."""
    return info.to_json()


def result_properties(result: RunResult) -> dict:
    """The ``result`` properties: how the run ended and its metrics
    (:meth:`~heli_service.run.result.RunSummary.to_properties`)."""
    return result.summary().to_properties()


def open_stream(
    recording_id: str, path: Path, blueprint=None, extra_sinks=()
) -> rr.RecordingStream:
    """A recording stream writing to ``path`` (and any extra sinks), as a RecordingError on failure."""
    import rerun as rr  # ~0.35 s: not for a control process whose recorder is a child

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    try:
        rec.set_sinks(rr.FileSink(str(path)), *extra_sinks, default_blueprint=blueprint)
    except Exception as exc:  # rerun reports I/O problems as assorted exception types
        keep_whole(path)  # no empty file left behind
        cause = disk_cause(path) or str(exc)
        raise RecordingError(f"cannot write recording {path}: {cause}") from None
    return rec


def close_stream(rec: rr.RecordingStream, timeout_s: float = 30.0) -> None:
    """Flush everything to the sinks and close them (the file gets its footer)."""
    try:
        rec.flush(timeout_sec=timeout_s)
    finally:
        rec.disconnect()
