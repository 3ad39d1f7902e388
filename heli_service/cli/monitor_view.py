"""The terminal view of ``heli monitor`` (rich): the latest sample and the link's health."""

from __future__ import annotations

import math
import time

from rich.console import Console
from rich.live import Live
from rich.markup import escape
from rich.table import Table

from heli_service.service.client import MonitorStats

REFRESH_S = 0.1


def _num(value: float, unit: str = "", digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value:+.{digits}f}{unit}"


class LiveView:
    """Redraws at most every 100 ms, whatever the sample rate."""

    def __init__(self, rig: str, console: Console) -> None:
        self.rig = rig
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
        self._latest = values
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

    def _render(self, v: dict | None, stats: MonitorStats | None) -> Table:
        title = stats.describe(self.rig) if stats is not None else self.rig
        table = Table(title=f"heli monitor — {escape(title)}", title_justify="left", min_width=76)
        table.add_column("")
        table.add_column("pitch", justify="right")
        table.add_column("yaw", justify="right")
        if v is None:
            table.add_row("waiting for samples…", "", "")
            return table
        inside = [abs(v["e_pitch"]) < v["bound_pitch"], abs(v["e_yaw"]) < v["bound_yaw"]]
        table.add_row(escape("angle [rad]"), _num(v["pitch"]), _num(v["yaw"]))
        table.add_row(escape("reference [rad]"), _num(v["pitch_ref"]), _num(v["yaw_ref"]))
        table.add_row(
            escape("error e [rad]"), _num(v["e_pitch"], digits=5), _num(v["e_yaw"], digits=5)
        )
        table.add_row(escape("funnel ±I [rad]"), _num(v["bound_pitch"]), _num(v["bound_yaw"]))
        table.add_row("inside funnel", *("yes" if ok else "[red]NO[/red]" for ok in inside))
        table.add_row(escape("v [V]"), _num(v["v_pitch"], digits=2), _num(v["v_yaw"], digits=2))
        table.add_row(escape("U [V]"), _num(v["u_pitch"], digits=2), _num(v["u_yaw"], digits=2))
        table.add_row("Ξ̂", _num(v["xi_hat_pitch"]), _num(v["xi_hat_yaw"]))
        table.add_section()
        table.add_row("‖Ŵ‖_F", _num(v["weight_norm"]), "")
        table.add_row(
            "run / step", str(v.get("run_id", "")), f"{int(v['step'])}  t={v['time_s']:.3f} s"
        )
        if stats is not None:
            table.add_row("received", f"{stats.received}", f"{stats.rate_hz:.0f} samples/s")
            table.add_row("gaps", f"{stats.gaps}", f"{stats.missing} missing")
        table.add_row(
            "loop lateness",
            f"{v['lateness_s'] * 1e6:.0f} µs",
            f"compute {v['compute_s'] * 1e6:.0f} µs",
        )
        return table
