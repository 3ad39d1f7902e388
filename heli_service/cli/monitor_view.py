"""The terminal view of ``heli monitor`` (rich): the latest sample per axis, the adaptive
quantities, the loop's timing over the last second, the run's state and the link's health."""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from heli_service.core.model import AXES
from heli_service.record.contract import AXIS_SYMBOLS
from heli_service.service.client import MonitorStats

REFRESH_S = 0.1
#: The span of the timing line: lateness percentiles and deadline misses over it [s].
TIMING_WINDOW_S = 1.0


def _num(value: float | None, unit: str = "", digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value:+.{digits}f}{unit}"


class LoopTiming:
    """The loop's lateness and compute time [s] of the samples received in the last
    :data:`TIMING_WINDOW_S`, by arrival time."""

    def __init__(self) -> None:
        self._samples: deque[tuple[float, float, float]] = deque()

    def add(self, lateness_s: float, compute_s: float, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self._samples.append((now, lateness_s, compute_s))
        self._trim(now)

    def clear(self) -> None:
        self._samples.clear()

    def _trim(self, now: float) -> None:
        cutoff = now - TIMING_WINDOW_S
        while self._samples and self._samples[0][0] < cutoff:
            self._samples.popleft()

    def summary(self, period_s: float | None, now: float | None = None) -> tuple:
        """(lateness p50 [s], p99 [s], misses) over the window; misses are samples whose
        lateness plus compute passed the period (the loop's deadline rule), None without a
        known period; (None, None, None) with no sample."""
        self._trim(time.monotonic() if now is None else now)
        if not self._samples:
            return None, None, None
        values = np.array([(lat, comp) for _, lat, comp in self._samples])
        p50, p99 = np.percentile(values[:, 0], [50, 99])
        misses = None if not period_s else int(np.sum(values.sum(axis=1) > period_s))
        return float(p50), float(p99), misses


class LiveView:
    """Redraws at most every 100 ms, whatever the sample rate."""

    def __init__(self, rig: str, console: Console) -> None:
        self.rig = rig
        self.timing = LoopTiming()
        self._run_id = ""
        self.live = Live(
            self._render(None, None), console=console, auto_refresh=False, transient=False
        )
        self._last_draw = 0.0
        self._latest: dict | None = None

    def __enter__(self) -> LiveView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.live.__exit__(*exc)

    def on_sample(self, values: dict, stats: MonitorStats) -> None:
        if stats.run_id != self._run_id:
            self._run_id = stats.run_id
            self.timing.clear()
        self._latest = values
        self.timing.add(values["lateness_s"], values["compute_s"])
        self._draw(stats)

    def on_idle(self, stats: MonitorStats) -> None:
        self._draw(stats)

    def on_state(self, stats: MonitorStats) -> None:
        """A run began or ended, or the service came or went: shown at once."""
        self._draw(stats, now=True)

    def _draw(self, stats: MonitorStats, now: bool = False) -> None:
        clock = time.monotonic()
        if now or clock - self._last_draw >= REFRESH_S:
            self._last_draw = clock
            self.live.update(self._render(self._latest, stats), refresh=True)

    def _render(self, v: dict | None, stats: MonitorStats | None) -> Group:
        title = stats.describe(self.rig) if stats is not None else self.rig
        head = Text(f"heli monitor — {title}", style="bold")
        if v is None:
            return Group(head, Text("waiting for samples…"))
        return Group(head, self._axes(v), *self._lines(v, stats))

    def _axes(self, v: dict) -> Table:
        """One row per axis: angle, reference, error, funnel bound (inside?), v and U."""
        table = Table(min_width=76)
        table.add_column("axis")
        for name in ("angle [rad]", "reference [rad]", "error e [rad]", "bound ±I [rad]"):
            table.add_column(escape(name), justify="right")
        table.add_column("inside")
        table.add_column(escape("v [V]"), justify="right")
        table.add_column(escape("U [V]"), justify="right")
        for axis in AXES:
            inside = abs(v[f"e_{axis}"]) < v[f"bound_{axis}"]
            table.add_row(
                f"{axis} {AXIS_SYMBOLS[axis]}",
                _num(v[axis]),
                _num(v[f"{axis}_ref"]),
                _num(v[f"e_{axis}"], digits=5),
                _num(v[f"bound_{axis}"]),
                "yes" if inside else "[red]NO[/red]",
                _num(v[f"v_{axis}"], digits=2),
                _num(v[f"u_{axis}"], digits=2),
            )
        return table

    def _lines(self, v: dict, stats: MonitorStats | None) -> list[Text]:
        """‖Ŵ‖, Ξ̂, Ψ; the loop's timing over the last second; the run and the link."""
        pair = lambda name: "/".join(_num(v[f"{name}_{axis}"]) for axis in AXES)  # noqa: E731
        lines = [
            Text(f"‖Ŵ‖_F {v['weight_norm']:.4f}   Ξ̂ θ/φ {pair('xi_hat')}   Ψ θ/φ {pair('psi')}")
        ]
        period = 1.0 / stats.rate_hz if stats is not None and stats.rate_hz else None
        p50, p99, misses = self.timing.summary(period)
        timing = "loop (last 1 s): "
        if p50 is None or p99 is None:
            timing += "no samples"
        else:
            timing += f"lateness p50 {p50 * 1e6:.0f} µs, p99 {p99 * 1e6:.0f} µs, "
            timing += "misses ?" if misses is None else f"misses {misses}"
        timing += f"; compute {v['compute_s'] * 1e6:.0f} µs"
        lines.append(Text(timing))
        run = f"run {v.get('run_id', '')}  step {int(v['step'])}  t = {v['time_s']:.3f} s"
        lines.append(Text(run))
        if stats is not None:
            lines.append(
                Text(
                    f"received {stats.received} of {stats.expected} expected "
                    f"({stats.gaps} gaps, {stats.missing} missing), "
                    f"{stats.received_per_s:.0f} samples/s"
                )
            )
        return lines
