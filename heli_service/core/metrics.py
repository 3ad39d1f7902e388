"""Tracking metrics of one run (DESIGN §9): pure functions over sampled signals.

:data:`METRIC_TABLE` is the one list of the per-axis metrics: name, unit, meaning;
:data:`METRIC_NAMES` and :data:`METRIC_UNITS` derive from it, and every table and JSON
document shows them in its order. Integrals of the error use the trapezoidal rule over the
samples' own times, t counted from the first sample; the control energy uses the rectangle
rule, because U is held between samples (zero-order hold).

Two funnels are judged: the **original** one of the run (clock from t = 0, I(ω(t)) from the
controller's k_m, λ, ϑ; no re-anchor moves it: :func:`heli_service.core.ppc.original_bound`)
gives ``time_in_bound`` and ``violations``; the funnel **in force** (the recorded bound, which
restarts at ∞ after a re-anchor) gives ``time_in_bound_active`` and ``violations_active``.
A re-anchor keeps the law feasible; it does not excuse the breach of the original funnel.

Overshoot of a tracking error: the error starts on one side of zero, e(0); once it has
reached zero (the first sample with e·sign e(0) ≤ 0), any excursion to the other side is
overshoot. ``overshoot`` is the largest such excursion, max over t ≥ t_cross of −sign(e(0))·e(t)
[rad]; 0 when e never reaches zero, or e(0) = 0.

The outcome of a run (:func:`tracking_outcome`) looks at ``max_abs_e_final`` on both axes.

A sweep's compiled chunk computes the same metrics inside its kernel
(:mod:`heli_service.core.kernels.metrics`, the twin of :func:`axis_metrics`, checked against it in
tests/test_metrics.py: exactly, but for the sums, which it adds in sample order where numpy adds
pairwise: to 1e-12). Here they stay numpy: a report of a recording loads no numba (~1 s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from enum import StrEnum

import numpy as np

from heli_service.core.kernels.layout import METRIC_FIELDS, OUTCOME_WINDOW_S
from heli_service.core.model import AXES

#: Per-axis metrics: (name, unit, meaning). The one list; names, units, README follow it.
METRIC_TABLE: tuple[tuple[str, str, str], ...] = (
    ("iae", "rad·s", "∫|e| dt over the run"),
    ("ise", "rad²·s", "∫e² dt over the run"),
    ("itae", "rad·s²", "∫t|e| dt over the run, t from the run's start"),
    ("max_abs_e", "rad", "max |e| over the run"),
    ("rms_e", "rad", "root mean square of e over the samples"),
    ("iae_settled", "rad·s", "∫|e| dt over t ≥ settle_s"),
    ("ise_settled", "rad²·s", "∫e² dt over t ≥ settle_s"),
    ("itae_settled", "rad·s²", "∫t|e| dt over t ≥ settle_s, t from the run's start"),
    ("max_abs_e_settled", "rad", "max |e| over t ≥ settle_s (NaN: no sample that late)"),
    ("rms_e_settled", "rad", "RMS of e over t ≥ settle_s (NaN: no sample that late)"),
    (
        "max_abs_e_final",
        "rad",
        "max |e| over the last 5 s, not before settle_s: what the outcome is judged on",
    ),
    (
        "settling_time_s",
        "s",
        "last entry into |e| ≤ settling band, staying there to the end (NaN: never settled)",
    ),
    ("overshoot", "rad", "largest excursion past zero to the side opposite e(0)"),
    ("time_in_bound", "1", "fraction of samples with |e| < I(ω(t)) of the original funnel"),
    ("violations", "1", "episodes of |e| ≥ I(ω(t)) of the original funnel (clock from t = 0)"),
    ("time_in_bound_active", "1", "fraction of samples with |e| < the funnel in force"),
    ("violations_active", "1", "episodes of |e| ≥ the funnel in force (the recorded bound)"),
    (
        "max_abs_psi",
        "1",
        "closest approach to the funnel in force: max |Ψ|; without PPC, max |e|/I",
    ),
    ("funnel_events", "1", "funnel events logged on the axis (re-anchor, clamp, abort)"),
    ("energy", "V²·s", "∫U² dt, rectangle rule: Σ U_k² × the time U_k was held"),
    ("saturated_fraction", "1", "fraction of samples where U ≠ v"),
    ("max_abs_v", "V", "max |v|, the control before saturation"),
    ("max_abs_u", "V", "max |U|, the control applied"),
    (
        "max_abs_v_cross",
        "V",
        "max |decoupling share of v|: what v spent cancelling the other axis's input",
    ),
)

METRIC_NAMES: tuple[str, ...] = tuple(name for name, _, _ in METRIC_TABLE)
if METRIC_NAMES != METRIC_FIELDS:  # the compiled pass writes them in its layout's order
    raise ImportError("core.metrics.METRIC_TABLE and kernels.layout.METRIC_FIELDS disagree")
#: the metrics of a funnel and of the seed's decoupling: a law without them has none of these
#: (not NaN that would read as a measurement)
FUNNEL_METRICS = frozenset(
    {
        "time_in_bound",
        "violations",
        "time_in_bound_active",
        "violations_active",
        "max_abs_psi",
        "funnel_events",
        "max_abs_v_cross",
    }
)
METRIC_UNITS: dict[str, str] = {name: unit for name, unit, _ in METRIC_TABLE}

DEFAULT_SETTLING_BAND_RAD = 1e-3  #: the band of ``settling_time_s`` [rad]
TRACKED_BELOW_RAD = 1e-2  #: ``tracked``: max_abs_e_final below this on both axes
DEGRADED_BELOW_RAD = 0.05  #: ``degraded``: below this (else ``lost``)


class Outcome(StrEnum):
    """What a run achieved (DESIGN §9), for sweeps and comparison tables."""

    TRACKED = "tracked"  #: max |e| over the last 5 s below 1e-2 rad on both axes
    DEGRADED = "degraded"  #: below 0.05 rad
    LOST = "lost"  #: otherwise, or a non-finite signal, or a safety trip
    #: the law cannot start from x0 (conventional PPC, or a plug-in law's start check)
    INFEASIBLE = "infeasible"
    #: too short to judge: no sample at or after ``run.settle_s``, where the rule looks
    UNJUDGED = "unjudged"


#: Worst first: how outcomes rank runs ("worst scenarios", a robustness map's cell with many
#: runs). A run that lost, degraded or tracked has a trajectory to look at; an unjudged one a
#: shorter one; an infeasible one never started, so it ranks last.
OUTCOME_RANK = {
    Outcome.LOST: 0,
    Outcome.DEGRADED: 1,
    Outcome.TRACKED: 2,
    Outcome.UNJUDGED: 3,
    Outcome.INFEASIBLE: 4,
}


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _episodes(outside: np.ndarray) -> int:
    """How many times the samples go outside (a run that starts outside counts once)."""
    if len(outside) == 0:
        return 0
    return int(outside[0]) + int(np.count_nonzero(outside[1:] & ~outside[:-1]))


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(float(value))


def _max(values: np.ndarray) -> float:
    """max of ``values`` (0 for none; NaN if any is NaN)."""
    return float(np.max(values)) if len(values) else 0.0


def settling_time(time_s: np.ndarray, abs_error: np.ndarray, band: float) -> float:
    """Time [s from the first sample] of the last entry into ``|e| ≤ band`` for good.

    0 if every sample is inside; NaN if the last sample is outside (never settled) or there is
    no sample. A non-finite error is outside.
    """
    if len(time_s) == 0:
        return math.nan
    outside = ~(abs_error <= band)
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    if last == len(time_s) - 1:
        return math.nan
    return float(time_s[last + 1] - time_s[0])


def overshoot(error: np.ndarray) -> float:
    """The largest excursion of e to the side opposite e(0), once e has reached zero [rad].

    0 when e never reaches zero or e(0) = 0 (see the module's docstring).
    """
    if len(error) == 0:
        return 0.0
    side = float(np.sign(error[0]))
    if side == 0.0 or not math.isfinite(side):
        return 0.0
    across = -side * error  # > 0 on the far side
    reached = np.flatnonzero(across >= 0.0)
    if len(reached) == 0:
        return 0.0
    return max(0.0, float(np.max(across[reached[0] :])))


def held_energy(time_s: np.ndarray, u: np.ndarray, period_s: float) -> float:
    """∫U² dt [V² s] by the rectangle rule: U_k is held from t_k to t_(k+1), the last for one
    period ``period_s`` [s] (so Σ U_k² Ts at a steady rate)."""
    if len(time_s) == 0:
        return 0.0
    held = np.diff(time_s, append=time_s[-1] + period_s)
    return float(np.sum(u * u * held))


def axis_metrics(
    time_s: np.ndarray,
    error: np.ndarray,
    bound: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    funnel_events: int,
    settle_s: float,
    *,
    original_bound: np.ndarray,
    psi: np.ndarray,
    period_s: float,
    settling_band_rad: float = DEFAULT_SETTLING_BAND_RAD,
    law_uses_psi: bool = True,
    v_cross: np.ndarray | None = None,
) -> dict[str, float]:
    """The :data:`METRIC_NAMES` of one axis, in that order.

    Parameters
    ----------
    time_s, error:
        The samples' times [s] (the run's clock, from 0) and e [rad].
    bound:
        The funnel in force I [rad], as recorded: ∞ (or NaN) at a funnel start.
    v, u:
        The control before saturation and the control applied [V].
    funnel_events:
        Funnel events of the axis, as counted by the caller.
    settle_s:
        The ``*_settled`` metrics look at t ≥ t0 + settle_s [s].
    original_bound:
        I(ω(t)) of the run's original funnel [rad] at each sample (∞ at t = 0).
    psi:
        Ψ as the law computed it (|Ψ| < 1 inside the funnel in force).
    period_s:
        The sample period Ts [s]: how long the last sample's U is held.
    settling_band_rad:
        The band of ``settling_time_s`` [rad].
    law_uses_psi:
        The law works on Ψ (global PPC; conventional PPC records e/ρ there); False for the
        ablation, whose closest approach to the funnel is max |e|/I.
    v_cross:
        The decoupling share of v [V] (None, or NaN: a recording from before it was recorded).
    """
    t = np.asarray(time_s, dtype=float)
    e = np.asarray(error, dtype=float)
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    abs_e = np.abs(e)
    n = len(e)
    active = np.nan_to_num(np.asarray(bound, dtype=float), nan=np.inf)
    original = np.asarray(original_bound, dtype=float)
    outside = ~(abs_e < original)  # a non-finite error is outside
    outside_active = ~(abs_e < active)
    t0 = t[0] if n else 0.0
    since = t - t0
    settled = t >= t0 + settle_s
    ts, es, ss = t[settled], abs_e[settled], since[settled]
    end = t[-1] if n else 0.0
    final = (t >= end - OUTCOME_WINDOW_S) & settled  # none: too short to judge (NaN)
    if law_uses_psi:
        approach = np.abs(np.asarray(psi, dtype=float))
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            approach = abs_e / active  # ∞ bound: 0
    return {
        "iae": _trapz(abs_e, t),
        "ise": _trapz(e * e, t),
        "itae": _trapz(since * abs_e, t),
        "max_abs_e": _max(abs_e),
        "rms_e": float(np.sqrt(np.mean(e * e))) if n else 0.0,
        # no sample that late: no integral either (NaN, as max_abs_e_settled), not 0
        "iae_settled": _trapz(es, ts) if len(es) else math.nan,
        "ise_settled": _trapz(es * es, ts) if len(es) else math.nan,
        "itae_settled": _trapz(ss * es, ts) if len(es) else math.nan,
        "max_abs_e_settled": float(es.max()) if len(es) else math.nan,
        "rms_e_settled": float(np.sqrt(np.mean(es * es))) if len(es) else math.nan,
        "max_abs_e_final": float(abs_e[final].max()) if final.any() else math.nan,
        "settling_time_s": settling_time(t, abs_e, settling_band_rad),
        "overshoot": overshoot(e),
        "time_in_bound": float(np.mean(~outside)) if n else 1.0,
        "violations": _episodes(outside),
        "time_in_bound_active": float(np.mean(~outside_active)) if n else 1.0,
        "violations_active": _episodes(outside_active),
        "max_abs_psi": _max(approach),
        "funnel_events": int(funnel_events),
        "energy": held_energy(t, u, period_s),
        "saturated_fraction": float(np.mean(np.abs(v - u) > 1e-9)) if n else 0.0,
        "max_abs_v": _max(np.abs(v)),
        "max_abs_u": _max(np.abs(u)),
        "max_abs_v_cross": (
            math.nan if v_cross is None or n == 0 else _max(np.abs(np.asarray(v_cross, float)))
        ),
    }


def run_metrics(
    time_s: np.ndarray,
    errors: np.ndarray,
    bounds: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    funnel_events: tuple[int, int],
    settle_s: float,
    *,
    original_bounds: np.ndarray,
    psi: np.ndarray,
    period_s: float,
    settling_band_rad: float = DEFAULT_SETTLING_BAND_RAD,
    law_uses_psi: bool = True,
    v_cross: np.ndarray | None = None,
) -> dict[str, dict[str, float]]:
    """``{"pitch": {...}, "yaw": {...}}`` from (n, 2) arrays of e, I, v, U, the original
    funnel's I, Ψ and (optionally) v's decoupling share (see :func:`axis_metrics`);
    ``original_bounds`` may be (n,) for both axes.
    """
    original = np.asarray(original_bounds, dtype=float)
    if original.ndim == 1:
        original = np.column_stack((original, original))
    return {
        axis: axis_metrics(
            time_s,
            errors[:, i],
            bounds[:, i],
            v[:, i],
            u[:, i],
            funnel_events[i],
            settle_s,
            original_bound=original[:, i],
            psi=psi[:, i],
            period_s=period_s,
            settling_band_rad=settling_band_rad,
            law_uses_psi=law_uses_psi,
            v_cross=None if v_cross is None else v_cross[:, i],
        )
        for i, axis in enumerate(AXES)
    }


def tracking_outcome(metrics: Mapping[str, Mapping[str, float]]) -> Outcome:
    """``tracked`` / ``degraded`` / ``lost`` from the per-axis metrics of a run: the worst
    axis's ``max_abs_e_final`` against :data:`TRACKED_BELOW_RAD` and
    :data:`DEGRADED_BELOW_RAD`; ``lost`` when any error, v or U was not finite (or no sample);
    ``unjudged`` when the run has no sample at or after ``settle_s`` (``max_abs_e_final`` is
    NaN: too short for the rule). How the run *ended* (a trip, infeasible) is the caller's to
    add (``run.result``).
    """
    watched = ("max_abs_e", "max_abs_v", "max_abs_u")
    if not metrics or not all(
        _finite(axis.get(name)) for axis in metrics.values() for name in watched
    ):
        return Outcome.LOST
    finals = [axis.get("max_abs_e_final") for axis in metrics.values()]
    if any(final is not None and math.isnan(float(final)) for final in finals):
        return Outcome.UNJUDGED
    if not all(_finite(final) for final in finals):
        return Outcome.LOST
    worst = max(float(axis["max_abs_e_final"]) for axis in metrics.values())
    if worst < TRACKED_BELOW_RAD:
        return Outcome.TRACKED
    if worst < DEGRADED_BELOW_RAD:
        return Outcome.DEGRADED
    return Outcome.LOST
