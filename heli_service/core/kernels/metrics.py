"""The per-axis metrics of a run (:mod:`heli_service.core.metrics` names, documents and
returns them), computed in one compiled pass set: the one implementation behind ``heli run``'s
table, a recording's report and a sweep's rows, so a sweep that reduces its scenarios in the
kernel gives exactly the numbers a run of the same scenario gives.

Each metric follows :data:`heli_service.core.metrics.METRIC_TABLE`'s definition; the numpy
semantics it replaced are kept where they decide a value: a NaN propagates through sums and
maxima, a NaN error is outside every band and funnel, a NaN bound is the funnel at ∞.
"""

from __future__ import annotations

import math

import numpy as np

from heli_service.core.kernels.jit import jit
from heli_service.core.kernels.layout import METRIC_FIELDS, OUTCOME_WINDOW_S

#: the slots of :func:`axis_metrics_into`'s output (layout.METRIC_FIELDS' order)
_SLOT = {name: i for i, name in enumerate(METRIC_FIELDS)}
M_IAE, M_ISE, M_ITAE = _SLOT["iae"], _SLOT["ise"], _SLOT["itae"]
M_MAX_ABS_E, M_RMS_E = _SLOT["max_abs_e"], _SLOT["rms_e"]
M_IAE_SETTLED, M_ISE_SETTLED = _SLOT["iae_settled"], _SLOT["ise_settled"]
M_ITAE_SETTLED, M_MAX_ABS_E_SETTLED = _SLOT["itae_settled"], _SLOT["max_abs_e_settled"]
M_RMS_E_SETTLED, M_MAX_ABS_E_FINAL = _SLOT["rms_e_settled"], _SLOT["max_abs_e_final"]
M_SETTLING_TIME_S, M_OVERSHOOT = _SLOT["settling_time_s"], _SLOT["overshoot"]
M_TIME_IN_BOUND, M_VIOLATIONS = _SLOT["time_in_bound"], _SLOT["violations"]
M_TIME_IN_BOUND_ACTIVE = _SLOT["time_in_bound_active"]
M_VIOLATIONS_ACTIVE = _SLOT["violations_active"]
M_MAX_ABS_PSI, M_FUNNEL_EVENTS = _SLOT["max_abs_psi"], _SLOT["funnel_events"]
M_ENERGY, M_SATURATED_FRACTION = _SLOT["energy"], _SLOT["saturated_fraction"]
M_MAX_ABS_V, M_MAX_ABS_U = _SLOT["max_abs_v"], _SLOT["max_abs_u"]
M_MAX_ABS_V_CROSS = _SLOT["max_abs_v_cross"]
METRIC_SLOTS = len(METRIC_FIELDS)
_SATURATED_BY_V = 1e-9  #: U ≠ v by more than this [V]: a saturated sample
_BIGGEST = np.finfo(np.float64).max  #: what numpy's nan_to_num makes of +∞


@jit
def _nan_max(values: np.ndarray, first: int) -> float:
    """max of ``values[first:]`` (0 for none; NaN if any is NaN), as numpy's max."""
    best = 0.0
    for i in range(first, len(values)):
        x = values[i]
        if x != x:
            return math.nan
        if i == first or x > best:
            best = x
    return best


@jit
def _settling_time(t: np.ndarray, abs_e: np.ndarray, band: float) -> float:
    n = len(t)
    if n == 0:
        return math.nan
    last = -1
    for i in range(n):
        if not abs_e[i] <= band:  # a NaN error is outside
            last = i
    if last < 0:
        return 0.0
    if last == n - 1:
        return math.nan
    return t[last + 1] - t[0]


@jit
def _overshoot(e: np.ndarray) -> float:
    n = len(e)
    if n == 0:
        return 0.0
    side = 1.0 if e[0] > 0.0 else (-1.0 if e[0] < 0.0 else 0.0)
    if side == 0.0:  # 0, or NaN: no side to cross from
        return 0.0
    reached = -1
    for i in range(n):
        if -side * e[i] >= 0.0:
            reached = i
            break
    if reached < 0:
        return 0.0
    best = -side * e[reached]
    for i in range(reached, n):
        x = -side * e[i]
        if x != x:
            return 0.0  # max(0, NaN) is 0, as Python's max keeps its first argument
        if x > best:
            best = x
    return best if best > 0.0 else 0.0


@jit
def axis_metrics_into(
    out: np.ndarray,
    t: np.ndarray,
    e: np.ndarray,
    bound: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    funnel_events: int,
    settle_s: float,
    original: np.ndarray,
    psi: np.ndarray,
    period_s: float,
    band: float,
    law_uses_psi: bool,
    v_cross: np.ndarray,
    has_v_cross: bool,
) -> None:
    """Write one axis's metrics (slots ``M_*``) into ``out`` from its samples' times [s], e
    [rad], the funnel in force I [rad] (∞ or NaN at a funnel start), v and U [V], its funnel
    event count, the settling window's start ``settle_s`` [s], the original funnel's I(ω(t))
    [rad], Ψ, the period Ts [s], the settling band [rad], whether the law works on Ψ, and
    v's decoupling share [V] (``has_v_cross`` False: none)."""
    n = len(t)
    abs_e = np.abs(e)
    t0 = t[0] if n else 0.0
    end = t[n - 1] if n else 0.0
    iae = ise = itae = 0.0
    iae_s = ise_s = itae_s = 0.0
    sum_sq = sum_sq_s = 0.0
    settled = final = 0
    inside = inside_active = violations = violations_active = saturated = 0
    was_out = was_out_active = False
    approach = 0.0
    approach_nan = False
    energy = 0.0
    for i in range(n):
        ti, ei = t[i], e[i]
        abs_ei = abs(ei)
        sum_sq += ei * ei
        # t only grows: the settled samples, and the final window within them, are a tail
        in_settle = ti >= t0 + settle_s
        if in_settle:
            settled += 1
            sum_sq_s += ei * ei
            if ti >= end - OUTCOME_WINDOW_S:
                final += 1
        if i > 0:  # the trapezoid from sample i − 1 to i
            dt = ti - t[i - 1]
            a_prev = abs(e[i - 1])
            trapezoid_iae = 0.5 * (abs_ei + a_prev) * dt
            trapezoid_ise = 0.5 * (ei * ei + e[i - 1] * e[i - 1]) * dt
            trapezoid_itae = 0.5 * ((ti - t0) * abs_ei + (t[i - 1] - t0) * a_prev) * dt
            iae += trapezoid_iae
            ise += trapezoid_ise
            itae += trapezoid_itae
            if settled > 1:  # both ends settled
                iae_s += trapezoid_iae
                ise_s += trapezoid_ise
                itae_s += trapezoid_itae
        outside = not abs_ei < original[i]  # a NaN error is outside
        if not outside:
            inside += 1
        elif not was_out:
            violations += 1
        was_out = outside
        active = bound[i]  # as numpy's nan_to_num(nan=∞): NaN → ∞, ±∞ → ± the largest float
        if active != active:
            active = math.inf
        elif active == math.inf:
            active = _BIGGEST
        elif active == -math.inf:
            active = -_BIGGEST
        outside_active = not abs_ei < active
        if not outside_active:
            inside_active += 1
        elif not was_out_active:
            violations_active += 1
        was_out_active = outside_active
        closeness = abs(psi[i]) if law_uses_psi else abs_ei / active
        if closeness != closeness:
            approach_nan = True
        elif closeness > approach:
            approach = closeness
        # U_k is held until the next sample; the last one for a period (as t + Ts − t)
        held = (t[i + 1] if i + 1 < n else ti + period_s) - ti
        energy += u[i] * u[i] * held
        if abs(v[i] - u[i]) > _SATURATED_BY_V:
            saturated += 1
    out[M_IAE] = iae
    out[M_ISE] = ise
    out[M_ITAE] = itae
    out[M_MAX_ABS_E] = _nan_max(abs_e, 0)
    out[M_RMS_E] = math.sqrt(sum_sq / n) if n else 0.0
    if settled:
        out[M_IAE_SETTLED] = iae_s
        out[M_ISE_SETTLED] = ise_s
        out[M_ITAE_SETTLED] = itae_s
        out[M_MAX_ABS_E_SETTLED] = _nan_max(abs_e, n - settled)
        out[M_RMS_E_SETTLED] = math.sqrt(sum_sq_s / settled)
    else:
        for slot in (M_IAE_SETTLED, M_ISE_SETTLED, M_ITAE_SETTLED, M_MAX_ABS_E_SETTLED):
            out[slot] = math.nan
        out[M_RMS_E_SETTLED] = math.nan
    if final:
        out[M_MAX_ABS_E_FINAL] = _nan_max(abs_e, n - final)
    else:
        out[M_MAX_ABS_E_FINAL] = math.nan
    out[M_SETTLING_TIME_S] = _settling_time(t, abs_e, band)
    out[M_OVERSHOOT] = _overshoot(e)
    out[M_TIME_IN_BOUND] = inside / n if n else 1.0
    out[M_VIOLATIONS] = violations
    out[M_TIME_IN_BOUND_ACTIVE] = inside_active / n if n else 1.0
    out[M_VIOLATIONS_ACTIVE] = violations_active
    out[M_MAX_ABS_PSI] = math.nan if approach_nan else approach
    out[M_FUNNEL_EVENTS] = funnel_events
    out[M_ENERGY] = energy
    out[M_SATURATED_FRACTION] = saturated / n if n else 0.0
    out[M_MAX_ABS_V] = _nan_max(np.abs(v), 0)
    out[M_MAX_ABS_U] = _nan_max(np.abs(u), 0)
    out[M_MAX_ABS_V_CROSS] = _nan_max(np.abs(v_cross), 0) if has_v_cross and n else math.nan
