"""One run's recording stream, owned: :class:`StreamWriter` opens the file (and any live views),
sends blocks of rows and events as they come, keeps the first failure, and closes the file
whole. Used inline by :class:`~heli_service.record.writer.Recorder` and inside the recorder
process (:mod:`~heli_service.record.process`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from heli_service.core.model import SEED_U_MAX_V
from heli_service.record.contract import (
    ENTITY_TABLE,
    HELI_PROPERTIES,
    RESULT_PROPERTIES,
    Entity,
    recorded_entities,
)
from heli_service.record.rrd_file import disk_cause, write_cause
from heli_service.record.stream import (
    close_stream,
    open_stream,
    send_event,
    send_properties,
    send_rows,
    send_styles,
)
from heli_service.run.result import Event

if TYPE_CHECKING:  # rerun loads only where a stream is opened (~0.35 s): not in a run's
    # process whose recorder is a child
    import rerun as rr

    from heli_service.record.live_stream import LiveStream


class StreamWriter:
    """Owns the recording stream; used inline or inside the recorder process."""

    def __init__(
        self,
        run_id: str,
        partial: Path,
        stream_urls: Sequence[str],
        flush_interval_s: float,
        volts_v: float = SEED_U_MAX_V,
    ) -> None:
        self.run_id = run_id
        self.volts_v = volts_v  #: the plant's largest voltage limit [V]: the panels' scale
        self.partial = partial
        self.stream_urls = tuple(stream_urls)
        self.flush_interval_s = flush_interval_s
        self.error: str | None = None
        self._last_flush = time.monotonic()
        self.rec: rr.RecordingStream | None = None
        self.live: LiveStream | None = None
        self.live_error: str | None = None  #: why the live view was dropped, if it was
        #: the entities of the run's law (known at :meth:`start`, from its properties)
        self.entities: tuple[Entity, ...] = ENTITY_TABLE

    def start(self, props: dict) -> None:
        """Open the file with the dashboard, name and ``heli`` properties, and any live views
        (:class:`~heli_service.record.live_stream.LiveStream`, one stream to every URL)."""
        from dashboards import single_run

        self.entities = recorded_entities(props)
        dashboard = single_run(volts_v=self.volts_v, entities=self.entities)
        self.rec = open_stream(self.run_id, self.partial, dashboard)
        self.rec.send_recording_name(self.run_id)
        send_properties(self.rec, HELI_PROPERTIES, props)
        send_styles(self.rec, entities=self.entities)
        # On disk before any row: a partial file cut short by a full disk is still a heli run
        # (a fast offline run may otherwise reach its end before the first periodic flush).
        self._flush()
        if self.stream_urls:
            from heli_service.record.live_stream import LiveStream

            self.live = LiveStream(
                self.run_id, self.stream_urls, volts_v=self.volts_v, entities=self.entities
            )
            self.live.properties(HELI_PROPERTIES, props)

    def rows(self, rows: np.ndarray) -> None:
        """Send a block of rows (a failure is kept and reported by :meth:`finish`)."""
        entities = self.entities
        self._guarded(lambda rec, block: send_rows(rec, block, entities=entities), rows)
        self._to_live(lambda live: live.rows(rows))

    def event(self, event: Event) -> None:
        """Send one event (a failure is kept and reported by :meth:`finish`)."""
        self._guarded(send_event, event)
        self._to_live(lambda live: live.event(event))

    def _to_live(self, send: Callable[[LiveStream], None]) -> None:
        """Hand the live view its part; a view that fails is dropped, said once on stderr
        (the recording and the run go on without it)."""
        live = self.live
        if live is None:
            return
        try:
            send(live)
        except Exception as exc:
            self.live = None
            self.live_error = f"{type(exc).__name__}: {exc}"
            print(
                f"warning: the live view failed and is dropped ({self.live_error});"
                " the recording goes on",
                file=sys.stderr,
                flush=True,
            )

    def _guarded(self, send: Callable[[rr.RecordingStream, Any], None], item: Any) -> None:
        rec = self.rec
        assert rec is not None
        if self.error is not None:
            return  # the file cannot be written: each try would wait on rerun's flush
        try:
            send(rec, item)
        except Exception as exc:  # reported at close (and by the recorder process at once)
            self.error = write_cause(self.partial, exc)
            return
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush()

    def _flush(self) -> None:
        """Flush to the file; a failure is kept as the error (reported as :meth:`_guarded`'s)."""
        assert self.rec is not None
        try:
            self.rec.flush(timeout_sec=5.0)
            self._last_flush = time.monotonic()
            # rerun's file sink may give up on a full disk without the flush saying so
            self.error = disk_cause(self.partial, nearly_full_bytes=1)
        except Exception as exc:
            self.error = write_cause(self.partial, exc)

    def finish(self, props: dict | None) -> str | None:
        """Final properties (None: the run vanished), then flush and close the file (and the
        live views)."""
        assert self.rec is not None
        timeout_s = 1.0 if self.error is not None else 10.0
        self._to_live(lambda live: live.close(timeout_s=timeout_s))
        if self.error is not None:  # close what can be closed, briefly; the error stands
            try:
                close_stream(self.rec, timeout_s=1.0)
            except Exception:
                pass
            return self.error
        try:
            if props is not None:
                send_properties(self.rec, RESULT_PROPERTIES, props)
        finally:
            close_stream(self.rec)
        return self.error
