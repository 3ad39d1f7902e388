"""The per-axis metrics as the numpy code computed them before the compiled pass
(heli_service.core.kernels.metrics) replaced it: masks, np.trapz-style sums, np.max. Kept
here, unchanged, as the independent implementation the compiled one is checked against
(tests/test_metrics.py)."""

from __future__ import annotations

import math

import numpy as np

from heli_service.core.kernels.layout import OUTCOME_WINDOW_S
from heli_service.core.metrics import DEFAULT_SETTLING_BAND_RAD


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


def numpy_axis_metrics(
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
    """heli_service.core.metrics.axis_metrics, as numpy computed it (same arguments)."""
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
