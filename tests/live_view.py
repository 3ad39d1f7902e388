"""Watching a service run in a browser: ``heli serve``, ``heli monitor --view --web``, and a
tab of the web viewer in a real headless Chromium, read each half second
(:mod:`viewer_state`) against the rig's own telemetry. Shared by ``tests/test_viewer.py``
(what the view shows) and ``benchmarks/bench_live_view.py`` (how far behind it is).
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import viewer_state
from conftest import free_ports, heli_exe, serving

from heli_service.record import viewer
from heli_service.service.protocol import decode_state, state_key

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--ignore-gpu-blocklist",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
READ_EVERY_S = 0.5


@dataclass(frozen=True)
class Reading:
    at_s: float  #: since the watched run started (host clock) [s]
    rig_s: float  #: the rig's newest sample, as its telemetry says [s of run time]
    active: str | None  #: the recording the tab shows
    cursor_s: float | None  #: where its time cursor is [s]
    newest_s: float | None  #: the newest sample the viewer holds of it [s]


@dataclass
class Watch:
    """What a tab showed of a run (``current``), opened after an earlier run (``earlier``)."""

    earlier: str
    current: str
    run_s: float
    readings: list[Reading] = field(default_factory=list)
    screenshot: bytes = b""
    monitor_code: int | None = None
    web_port: int = 0
    started_wall: float = 0.0  #: when the watched run started (``time.time()``) [s]

    def played(self) -> list[str]:
        """The recordings the tab showed samples of, in the order it showed them."""
        return [r.active for r in self.readings if r.active and r.newest_s is not None]

    def lags(self, budget_s: float) -> tuple[float | None, list[float]]:
        """When the view first came within ``budget_s`` of the rig (s into the run; None:
        never), and each lag [s] from then on (the rig's newest sample minus the cursor)."""
        caught_up, lags = None, []
        for r in self.readings:
            if r.active != self.current or r.cursor_s is None:
                continue
            lag = r.rig_s - r.cursor_s
            if caught_up is None and lag < budget_s:
                caught_up = r.at_s
            if caught_up is not None:
                lags.append(lag)
        return caught_up, lags


def _stop(proc: subprocess.Popen | None) -> int | None:
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def watch(
    page,
    recordings: Path,
    *,
    run_s: float,
    earlier_s: float = 2.0,
    tab_after_s: float = 5.0,
    then_s: float = 30.0,
) -> Watch:
    """Serve, monitor with ``--view --web``, make a run of ``earlier_s`` then one of ``run_s``
    (1 kHz), open ``page`` on the viewer ``tab_after_s`` into the second, and read the tab
    until the run ends and the viewer holds its last sample (at most ``then_s`` more)."""
    web, grpc = free_ports(2)
    monitor = None
    with serving(recordings) as (_, session, endpoint):
        try:
            monitor = subprocess.Popen(
                [heli_exe(), "monitor", "--connect", endpoint, "--json", "--view", "--web"]
                + ["--view-port", str(web), "--view-grpc-port", str(grpc)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            url = monitor.stdout.readline().strip().removeprefix("web viewer: ")
            assert url == viewer.viewer_url("127.0.0.1", web, grpc), url + monitor.stderr.read()
            assert "subscribed" in monitor.stderr.readline()
            threading.Thread(target=monitor.stdout.read, daemon=True).start()  # the JSON lines
            threading.Thread(target=monitor.stderr.read, daemon=True).start()
            newest = [-1.0]

            def on_state(sample) -> None:
                values = decode_state(sample.payload.to_bytes())
                if values is not None:
                    newest[0] = values["time_s"]

            subscriber = session.declare_subscriber(state_key("rig1"), on_state)

            def start(duration_s: float) -> str:
                body = json.dumps({"duration_s": duration_s})
                replies = list(session.get("heli/rig1/cmd/start", payload=body, timeout=20))
                assert replies and replies[0].ok is not None, replies
                return json.loads(replies[0].ok.payload.to_string())["started"]

            earlier = start(earlier_s)
            deadline = time.monotonic() + earlier_s + 30
            while newest[0] < earlier_s - 0.01 and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(1.0)  # the earlier run has ended; the server still holds it
            result = Watch(earlier, start(run_s), run_s, web_port=web)
            started = time.monotonic()
            result.started_wall = time.time()
            time.sleep(tab_after_s)
            page.goto(url, wait_until="load")
            end = started + run_s + then_s
            while time.monotonic() < end:
                time.sleep(READ_EVERY_S)
                state = viewer_state.read(page)
                rig_s = newest[0]
                if state is None or state.active is None:
                    continue
                shown = state.recordings.get(state.active, viewer_state.RecordingState(None, None))
                result.readings.append(
                    Reading(
                        time.monotonic() - started,
                        rig_s,
                        state.active,
                        shown.cursor_s,
                        shown.newest_s,
                    )
                )
                ended = time.monotonic() - started > run_s
                last = run_s - 0.02  # the live view keeps one sample per 10 ms
                if ended and state.active == result.current and (shown.newest_s or 0) >= last:
                    break
            result.screenshot = page.screenshot(timeout=30_000)
            subscriber.undeclare()
            result.monitor_code = _stop(monitor)
            return result
        finally:
            _stop(monitor)
