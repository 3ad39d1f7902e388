"""Tracking metrics of one run (DESIGN §9): pure functions over sampled signals.

Integrals use the trapezoidal rule over the samples' own times, t counted from the first
sample. Per axis, the :data:`METRIC_NAMES`:

``iae``, ``ise``, ``itae`` (∫|e| dt [rad s], ∫e² dt [rad² s], ∫t|e| dt [rad s²]),
``max_abs_e``, ``rms_e`` [rad]; ``iae_settled``, ``max_abs_e_settled``, ``rms_e_settled``: the
same three over t ≥ ``settle_s`` (NaN for the last two when no sample is that late);
``time_in_bound`` (fraction of samples with |e| < I(ω)), ``violations`` (episodes of
|e| ≥ I(ω)), ``funnel_events`` (as counted by the caller), ``energy`` (∫U² dt [V² s]),
``saturated_fraction`` (fraction of samples where U ≠ v).
"""

from __future__ import annotations

import numpy as np

from heli_service.core.model import AXES

METRIC_NAMES = (
    "iae",
    "ise",
    "itae",
    "max_abs_e",
    "rms_e",
    "iae_settled",
    "max_abs_e_settled",
    "rms_e_settled",
    "time_in_bound",
    "violations",
    "funnel_events",
    "energy",
    "saturated_fraction",
)


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def axis_metrics(
    time_s: np.ndarray,
    error: np.ndarray,
    bound: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    funnel_events: int,
    settle_s: float,
) -> dict[str, float]:
    """Metrics of one axis; ``bound`` may hold inf or NaN where the funnel is unbounded."""
    t = np.asarray(time_s, dtype=float)
    e = np.asarray(error, dtype=float)
    abs_e = np.abs(e)
    b = np.nan_to_num(np.asarray(bound, dtype=float), nan=np.inf)
    outside = abs_e >= b
    entering = int(outside[0]) + int(np.count_nonzero(outside[1:] & ~outside[:-1])) if len(e) else 0
    settled = t >= t[0] + settle_s if len(t) else t.astype(bool)
    ts, es = t[settled], abs_e[settled]
    u = np.asarray(u, dtype=float)
    return {
        "iae": _trapz(abs_e, t),
        "ise": _trapz(e * e, t),
        "itae": _trapz((t - t[0]) * abs_e, t) if len(t) else 0.0,
        "max_abs_e": float(abs_e.max()) if len(e) else 0.0,
        "rms_e": float(np.sqrt(np.mean(e * e))) if len(e) else 0.0,
        "iae_settled": _trapz(es, ts),
        "max_abs_e_settled": float(es.max()) if len(es) else float("nan"),
        "rms_e_settled": float(np.sqrt(np.mean(es * es))) if len(es) else float("nan"),
        "time_in_bound": float(np.mean(~outside)) if len(e) else 1.0,
        "violations": entering,
        "funnel_events": int(funnel_events),
        "energy": _trapz(u * u, t),
        "saturated_fraction": float(np.mean(np.abs(np.asarray(v) - u) > 1e-9)) if len(e) else 0.0,
    }


def run_metrics(
    time_s: np.ndarray,
    errors: np.ndarray,
    bounds: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    funnel_events: tuple[int, int],
    settle_s: float,
) -> dict[str, dict[str, float]]:
    """``{"pitch": {...}, "yaw": {...}}`` from (n, 2) arrays of e, I(ω), v and U."""
    return {
        axis: axis_metrics(
            time_s, errors[:, i], bounds[:, i], v[:, i], u[:, i], funnel_events[i], settle_s
        )
        for i, axis in enumerate(AXES)
    }
