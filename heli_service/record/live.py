"""What a monitor sees of a rig, logged into Rerun as a recording is (``heli monitor --view``,
``--rrd``).

The samples come from the rig's telemetry (``heli/<rig>/state``), the events from its event
keys and each run's identity and config from ``heli/<rig>/run/info``. They are logged with the
recording's own functions (:func:`~heli_service.record.stream.send_rows`, ``send_event``,
``send_styles``, ``send_properties``), so the entity contract, the series styles and the
dashboard are those of a recording: one source, :mod:`heli_service.record.contract`. Each run
is its own Rerun recording (recording id = the run id), sent in blocks of
:data:`BLOCK_S` (one ``send_columns`` per entity). A file is written as ``.partial`` and named
once the run's end was seen; it reads back like the service's own recording (``heli report``,
``heli compare``). The telemetry has no ``period_s`` (a subscriber measures its own arrival
times), so that series is NaN in a monitor's recording; everything else is the loop's numbers.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from heli_service.core.model import SEED_U_MAX_V
from heli_service.record.contract import (
    ENTITY_TABLE,
    HELI_PROPERTIES,
    LIVE_WINDOW_S,
    PARTIAL_SUFFIX,
    RESULT_PROPERTIES,
    Entity,
    recorded_entities,
)
from heli_service.record.live_stream import LiveStream
from heli_service.record.rrd_file import check_writable, final_path
from heli_service.record.stream import (
    close_stream,
    open_stream,
    send_event,
    send_properties,
    send_rows,
    send_styles,
)
from heli_service.run.result import Event, RunSummary
from heli_service.schema import NAMES, EventKind, Status

#: How often a block of samples is sent [s]: ~100 rows at 1 kHz, one call per entity (the
#: live view sends every other block, :data:`~heli_service.record.live_stream.LIVE_BLOCK_S`).
BLOCK_S = 0.1
#: How often the file is flushed [s]: a killed monitor loses at most about this much.
FLUSH_S = 1.0
#: the most rows a monitor holds for the file while the run's properties (its law) have not
#: come: 10 s at 1 kHz (~3 MB); past it they are written with every entity
HOLD_ROWS = 10_000
#: How long a run's streams stay open after its ``run_stopped`` event [s].
LINGER_S = 0.3


def telemetry_row(values: Mapping[str, float]) -> list[float]:
    """A loop row (columns of :data:`~heli_service.schema.NAMES`) from a decoded sample;
    the signals the telemetry does not carry (``period_s``) are NaN."""
    nan = float("nan")
    return [values.get(name, nan) for name in NAMES]


class LiveRun:
    """One run as a monitor saw it: a file (``path``, every sample) and/or a live view
    (``stream_url``, a :class:`~heli_service.record.live_stream.LiveStream`)."""

    def __init__(
        self,
        run_id: str,
        *,
        path: Path | None,
        stream_url: str | None,
        window_s: float = LIVE_WINDOW_S,
    ) -> None:
        from dashboards import single_run

        self.run_id = run_id
        self.path = path
        self.partial = None if path is None else path.with_name(path.name + PARTIAL_SUFFIX)
        self.file: rr.RecordingStream | None = None
        self.live: LiveStream | None = None
        self.rows: list[list[float]] = []
        self.info: dict[str, Any] | None = None
        self.ended: Event | None = None
        self.ended_at = 0.0  #: when its ``run_stopped`` came (monotonic [s])
        #: the entities of the run's law: every one until its properties say which law
        self.entities: tuple[Entity, ...] = ENTITY_TABLE
        #: the file's blocks that came before the run's properties (its law): held, then
        #: written with the law's entities (or all of them, past HOLD_ROWS or at the close)
        self._held: list[np.ndarray] = []
        self._last_flush = time.monotonic()
        if self.partial is not None:
            self.file = open_stream(run_id, self.partial, single_run())
            self.file.send_recording_name(run_id)
            send_styles(self.file)
        if stream_url is not None:
            self.live = LiveStream(run_id, [stream_url], window_s=window_s)

    def properties(self, info: Mapping[str, Any]) -> None:
        """The run's ``heli`` properties (identity, full config), once."""
        if self.info is None:
            self.info = dict(info)
            volts_v = _largest_limit_v(self.info)
            entities = recorded_entities(self.info)
            # opened before the run's limits and law were known
            redraw = volts_v != SEED_U_MAX_V or entities != self.entities
            self.entities = entities
            if self.file is not None:
                send_properties(self.file, HELI_PROPERTIES, self.info)
                if redraw:
                    from dashboards import single_run

                    dashboard = single_run(volts_v=volts_v, entities=entities)
                    self.file.send_blueprint(dashboard, make_default=True)
            if self.live is not None:
                self.live.properties(HELI_PROPERTIES, self.info)
                if redraw:
                    self.live.redraw(volts_v, entities)
            self._write_held()

    def send(self) -> None:
        """The samples gathered since the last block: the file's, one ``send_columns`` per
        entity; the live view's, thinned (sent when its block is due)."""
        if self.rows:
            block = np.array(self.rows, dtype=np.float64)
            self.rows = []
            if self.file is not None:
                self._held.append(block)
                if self.info is not None or sum(len(b) for b in self._held) > HOLD_ROWS:
                    self._write_held()
            if self.live is not None:
                self.live.rows(block)
        if self.file is not None and time.monotonic() - self._last_flush >= FLUSH_S:
            self.file.flush(timeout_sec=5.0)
            self._last_flush = time.monotonic()

    def _write_held(self) -> None:
        """The held blocks into the file, with the entities known now."""
        if self.file is not None:
            for block in self._held:
                send_rows(self.file, block, entities=self.entities)
        self._held = []

    def event(self, event: Event) -> None:
        """One line of the events panel (the samples before it are sent first). A
        ``run_stopped`` whose outcome cannot be read (anyone may put on the rig's keys) is a
        ValueError, and does not end the run."""
        if event.kind is EventKind.RUN_STOPPED:
            data = event.data
            Status(str(data.get("status", Status.STOPPED)))  # ValueError: not a status
            for count in ("samples", "deadline_misses"):
                int(data.get(count, 0))
        self.send()
        if self.file is not None:
            send_event(self.file, event)
        if self.live is not None:
            self.live.event(event)
        if event.kind is EventKind.RUN_STOPPED:
            self.ended = event
            self.ended_at = time.monotonic()

    def close(self, received: int, expected: int) -> Path | None:
        """Close the streams; the file gets the outcome the run's ``run_stopped`` told, what
        the monitor received, and its name (kept ``.partial`` if the end was not seen).
        Returns the file's path (None without a file)."""
        self.send()
        self._write_held()  # the law never said: every entity
        if self.file is not None:
            told = {} if self.ended is None else dict(self.ended.data)  # checked in event()
            result = RunSummary.from_json({"status": None, **told, "run_id": self.run_id})
            result = replace(result, received=received, expected=expected)
            send_properties(self.file, RESULT_PROPERTIES, result.to_properties())
            close_stream(self.file, timeout_s=10.0)
        if self.live is not None:
            self.live.close(timeout_s=10.0)
        if self.partial is None or self.path is None:
            return None
        if self.ended is None:
            return self.partial
        target = final_path(self.path, Status(str(self.ended.data.get("status", Status.STOPPED))))
        self.partial.replace(target)
        return target


def _largest_limit_v(info: Mapping[str, Any]) -> float:
    """The largest voltage limit [V] of the run whose ``heli`` properties are ``info`` (the
    seed's when its config cannot be read: the panels' scale, nothing more)."""
    from heli_service.config import Config

    try:
        config = Config.model_validate_json(str(info.get("config_json", "")))
    except ValueError:
        return SEED_U_MAX_V
    return config.plant.voltage_limits().largest()


class LiveRecorder:
    """The monitor's Rerun side: every run it sees becomes a :class:`LiveRun`.

    ``rrd``: the first run is written to this path, each later one beside it as
    ``<stem>-<run id>.rrd`` (checked writable at once). ``stream_url``: a viewer's gRPC
    proxy (:func:`~heli_service.record.viewer.live_url`). ``on_file(path, whole, with_config)``:
    told each file closed (whole: the run's end was seen; with_config: its run info came).
    """

    def __init__(
        self,
        *,
        rrd: Path | None = None,
        stream_url: str | None = None,
        window_s: float = LIVE_WINDOW_S,
        block_s: float = BLOCK_S,
        on_file=None,
    ) -> None:
        if rrd is not None:
            check_writable(rrd, "--rrd")
        self.rrd = rrd
        self.stream_url = stream_url
        self.window_s = window_s
        self.block_s = block_s
        self.on_file = on_file
        self.files: list[Path] = []
        self.run: LiveRun | None = None
        self._infos: dict[str, dict[str, Any]] = {}
        self._closed: set[str] = set()
        self._last_send = time.monotonic()
        self._received = self._expected = 0

    def _open(self, run_id: str) -> LiveRun | None:
        """The run ``run_id``'s streams (the previous run closed first); None for a run that
        already ended here (a late sample)."""
        if self.run is not None and self.run.run_id == run_id:
            return self.run
        if run_id in self._closed:
            return None
        self._close_run()
        path = None
        if self.rrd is not None:
            first = not self.files and not self._closed
            path = self.rrd if first else self.rrd.with_name(f"{self.rrd.stem}-{run_id}.rrd")
        self.run = LiveRun(run_id, path=path, stream_url=self.stream_url, window_s=self.window_s)
        if run_id in self._infos:
            self.run.properties(self._infos.pop(run_id))
        return self.run

    def on_run_info(self, info: dict[str, Any]) -> None:
        """A run's identity and config (it may come before or after its first sample)."""
        run_id = str(info["run_id"])
        if self.run is not None and self.run.run_id == run_id:
            self.run.properties(info)
        elif run_id not in self._closed:
            self._infos[run_id] = info

    def on_sample(self, values: dict, stats) -> None:
        """One decoded sample (``values["run_id"]`` names its run); sent in blocks."""
        run = self._open(str(values.get("run_id", "")))
        if run is None:
            return
        run.rows.append(telemetry_row(values))
        self._received, self._expected = stats.received, stats.expected
        self.on_idle(stats)

    def on_idle(self, stats) -> None:
        """Send the gathered block when it is due; close a run :data:`LINGER_S` after its end
        (samples may still be on their way when its ``run_stopped`` comes)."""
        now = time.monotonic()
        run = self.run
        if run is None:
            return
        if now - self._last_send >= self.block_s:
            self._last_send = now
            run.send()
        if run.ended is not None and now - run.ended_at >= LINGER_S:
            self._close_run()

    def on_event(self, run_id: str, event: Event) -> None:
        """Run ``run_id``'s event into the events panel of its run (a ``run_started`` opens
        the run)."""
        if run_id in self._closed or not run_id:
            return
        run = self._open(run_id)
        if run is not None:
            run.event(event)

    def _close_run(self) -> None:
        run, self.run = self.run, None
        if run is None:
            return
        self._closed.add(run.run_id)
        path = run.close(self._received, self._expected)
        if path is not None:
            self.files.append(path)
            if self.on_file is not None:
                self.on_file(path, run.ended is not None, run.info is not None)

    def close(self) -> None:
        """Close the run in progress (its file named if its end was seen)."""
        self._close_run()
