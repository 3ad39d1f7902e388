"""The recorder process: ``python -m heli_service.record.process``, fed over its stdin.

In real time the recording is written here, off the control path (see
:class:`~heli_service.record.writer.Recorder`): :class:`RecorderProcess` is the control
process's end, and takes rows, events and the final properties as a
:class:`~heli_service.record.writer.StreamWriter` does; the process's own end hands them to one.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from heli_service.errors import RecordingError
from heli_service.record.writer import StreamWriter
from heli_service.run.result import Event, json_safe
from heli_service.run.schema import WIDTH

RECORDER_NICE = 10  #: niceness the recorder process adds to its own

#: Frame kinds on the pipe: a block of rows, an event, the final properties (then close).
ROWS, EVENT, CLOSE = b"R", b"E", b"C"


class RecorderProcess:
    """``python -m heli_service.record.process`` fed over its stdin by a thread of ours.

    Frames are one kind byte (:data:`ROWS`, :data:`EVENT`, :data:`CLOSE`), a 4-byte
    little-endian length and the payload.
    The feeder thread only waits on a queue and writes to a pipe (both release the GIL).
    """

    def __init__(self, run_id, partial: Path, stream_urls, flush_interval_s: float, props) -> None:
        args = {
            "run_id": run_id,
            "partial": str(partial),
            "stream_urls": list(stream_urls),
            "flush_interval_s": flush_interval_s,
            "props": props,
        }
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "heli_service.record.process", json.dumps(args)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            # Its own process group: a Ctrl-C at the terminal (or a signal to the run's group)
            # goes to the run, which decides how it ends and then closes the recording.
            process_group=0,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if line.strip() != b"ready":
            self.proc.kill()
            raise RecordingError(f"the recorder process for {partial} did not start")
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._feeder = threading.Thread(target=self._feed, name="heli-recorder-feed", daemon=True)
        self._feeder.start()

    def rows(self, rows: np.ndarray) -> None:
        """Hand a block of rows to the process."""
        self._send(ROWS, rows.tobytes())

    def event(self, event: Event) -> None:
        """Hand one event to the process."""
        self._send(EVENT, json.dumps(json_safe(event.to_json())).encode())

    def _send(self, kind: bytes, payload: bytes) -> None:
        self._queue.put(kind + len(payload).to_bytes(4, "little") + payload)

    def _feed(self) -> None:
        stdin = self.proc.stdin
        assert stdin is not None
        while True:
            frame = self._queue.get()
            if frame is None:
                break
            try:
                stdin.write(frame)
                stdin.flush()
            except (BrokenPipeError, ValueError):
                break

    def finish(self, props: dict) -> str | None:
        """Send the final properties, close the pipe and wait for the file to be closed."""
        self._send(CLOSE, json.dumps(props).encode())
        self._queue.put(None)
        self._feeder.join(60.0)
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except BrokenPipeError:
            pass
        try:
            code = self.proc.wait(120.0)
        except Exception:
            self.proc.kill()
            return "the recorder process did not finish"
        return None if code == 0 else f"the recorder process exited with code {code}"


def _serve_stdin(args: dict) -> int:
    """Body of the recorder process: write what stdin brings until "close" or end of file.

    SIGINT and SIGTERM are ignored: the control process ends the run and then closes the
    recording through stdin; if it dies, end of file closes the recording as it is.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # Below the control loop when both want a core: the recorder only has to keep up on
    # average (its input waits in a pipe and a queue), the loop has a deadline every sample.
    os.nice(RECORDER_NICE)
    writer = StreamWriter(
        args["run_id"], Path(args["partial"]), args["stream_urls"], args["flush_interval_s"]
    )
    writer.start(args["props"])
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    stdin = sys.stdin.buffer
    while True:
        head = stdin.read(5)
        if len(head) < 5:  # the control process is gone: keep what we have, no result
            writer.finish(None)
            return 3
        payload = stdin.read(int.from_bytes(head[1:], "little"))
        kind = head[:1]
        if kind == ROWS:
            writer.rows(np.frombuffer(payload).reshape(-1, WIDTH))
        elif kind == EVENT:
            writer.event(Event.from_json(json.loads(payload)))
        else:
            return 0 if writer.finish(json.loads(payload)) is None else 1


if __name__ == "__main__":
    sys.exit(_serve_stdin(json.loads(sys.argv[1])))
