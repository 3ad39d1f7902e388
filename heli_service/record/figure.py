"""A figure in the manner of the seed's Figures 3/4, for several runs (matplotlib, no display).

Panels, one row each with pitch on the left and yaw on the right: (a) angle against its
reference, (b) tracking error with each run's funnel (±I(ω), or ±ρ(t) for conventional PPC),
(c) the controller output v, (d) the applied U(v). Each run has its own line style; axes carry
units.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from heli_service.errors import RecordingError

STYLES = ("-", "--", ":", "-.")
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple")


def _limits(
    values: list[np.ndarray], pad: float = 0.08, cap: float | None = None
) -> tuple[float, float]:
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.zeros(1)
    lo, hi = float(np.min(finite)), float(np.max(finite))
    if cap is not None:
        lo, hi = max(lo, -cap), min(hi, cap)
    span = hi - lo or 1.0
    return lo - pad * span, hi + pad * span


def write_figure(
    path: Path, runs: Sequence, title: str | None = None, settle_s: float = 2.0
) -> Path:
    """Write the figure for ``runs`` (objects with ``label`` and ``column(name)``) as PNG.

    ``settle_s`` [s] is where the inset zooming on the steady-state error starts.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 2, figsize=(12, 12), sharex=True, constrained_layout=True)
    for col, names in enumerate((("pitch", "θ", "p"), ("yaw", "φ", "y"))):
        _plot_axis(axes[:, col], runs, names, settle_s)
    if title:
        fig.suptitle(title)
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise RecordingError(f"cannot write figure {path}: {exc.strerror}") from None
    finally:
        plt.close(fig)
    return path


def _plot_axis(column, runs: Sequence, names: tuple[str, str, str], settle_s: float) -> None:
    """One column of panels (a)-(d) for one axis (``pitch``, its symbol, its short suffix)."""
    axis, sym, short = names
    ax_track, ax_err, ax_v, ax_u = column
    errors = []
    for i, run in enumerate(runs):
        t = run.column("time_s")
        style, color = STYLES[i % len(STYLES)], COLORS[i % len(COLORS)]
        ax_track.plot(t, run.column(axis), style, color=color, lw=1.3, label=f"{sym} ({run.label})")
        e = run.column(f"e_{axis}")
        errors.append(e)
        ax_err.plot(t, e, style, color=color, lw=1.3, label=f"e_{sym} ({run.label})")
        ax_v.plot(t, run.column(f"v_{axis}"), style, color=color, lw=1.1, label=f"v ({run.label})")
        ax_u.plot(
            t, run.column(f"u_{axis}"), style, color=color, lw=1.1, label=f"U(v) ({run.label})"
        )
    reference = runs[0]
    ax_track.plot(
        reference.column("time_s"),
        reference.column(f"{axis}_ref"),
        color="black",
        lw=1.0,
        alpha=0.7,
        label=f"{sym}_d",
    )
    for i, run in enumerate(runs):  # each run's own funnel (re-anchoring moves it)
        bound = run.column(f"bound_{axis}")
        shown = np.where(np.isfinite(bound), bound, np.nan)
        style = STYLES[i % len(STYLES)]
        t = run.column("time_s")
        ax_err.plot(
            t, shown, style, color="gray", lw=0.9, label=f"{_bound_name(run)} ({run.label})"
        )
        ax_err.plot(t, -shown, style, color="gray", lw=0.9)
    # The funnel starts at infinity: show the errors, not the whole funnel.
    lo, hi = _limits([np.abs(e) for e in errors])
    ax_err.set_ylim(-max(hi, 0.05), max(hi, 0.05))
    if np.count_nonzero(reference.column("time_s") >= settle_s) > 10:
        _settled_inset(ax_err, runs, errors, settle_s)
    ax_v.set_ylim(*_limits([run.column(f"v_{axis}") for run in runs], cap=200.0))
    ax_track.set_ylabel(f"(a) {axis} {sym} [rad]")
    ax_err.set_ylabel(f"(b) error e_{sym} [rad]")
    ax_v.set_ylabel(f"(c) v_{short} [V]")
    ax_u.set_ylabel(f"(d) U(v_{short}) [V]")
    ax_u.set_xlabel("time [s]")
    for ax in (ax_track, ax_err, ax_v, ax_u):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=2, framealpha=0.85)


def _bound_name(run) -> str:
    """The funnel a run's bound column holds: ±ρ(t) for conventional PPC, else ±I(ω)."""
    config = getattr(run, "config", None)
    classic = config is not None and config.run.variant == "classic_ppc"
    return "±ρ(t)" if classic else "±I(ω)"


def _settled_inset(ax_err, runs: Sequence, errors: list[np.ndarray], settle_s: float) -> None:
    """The steady state is orders of magnitude below the transient: zoom on it in an inset."""
    inset = ax_err.inset_axes([0.35, 0.12, 0.62, 0.4])
    peak = 0.0
    for i, (run, e) in enumerate(zip(runs, errors, strict=True)):
        t = run.column("time_s")
        keep = t >= settle_s
        inset.plot(t[keep], e[keep], STYLES[i % len(STYLES)], color=COLORS[i % len(COLORS)], lw=1.0)
        peak = max(peak, float(np.max(np.abs(e[keep]))))
    inset.set_ylim(-1.3 * peak, 1.3 * peak)
    inset.set_title(f"t ≥ {settle_s:g} s", fontsize=8)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)
