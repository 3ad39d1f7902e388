"""Global prescribed performance (seed §2.3, eqs. 21-34, typos corrected as in DESIGN §2).

Scalar functions of one axis; times in s, errors in rad. The funnel is ``−I(ω) < e < I(ω)``
with ``I = ∞`` at the funnel's start, so any initial error is inside: that is the "global"
property. ``vartheta`` (ϑ) has units of rad².
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def scale(t: float, k_m: float, decay: float) -> tuple[float, float]:
    """Scaling function φ(t) = 1/((1−k_m)e^(−λt) + k_m) and its derivative φ̇ [1/s].

    φ(0) = 1 and φ → 1/k_m as t → ∞; ``decay`` is λ [1/s].
    """
    a = (1.0 - k_m) * math.exp(-decay * t)
    denom = a + k_m
    phi = 1.0 / denom
    return phi, decay * a / (denom * denom)


def bound_from_omega(omega: float, vartheta: float) -> float:
    """The funnel half-width I(ω) = √ϑ ω / √(1 − ω²) [rad]; ∞ at ω = 1."""
    gap = 1.0 - omega * omega
    if gap <= 0.0:
        return math.inf
    return math.sqrt(vartheta) * omega / math.sqrt(gap)


def bound(t: float, k_m: float, decay: float, vartheta: float) -> float:
    """The funnel half-width I(ω(t)) [rad] at time ``t`` [s] since the funnel started."""
    phi, _ = scale(t, k_m, decay)
    return bound_from_omega(1.0 / phi, vartheta)


def normalise(e: float, vartheta: float) -> float:
    """ξ(e) = e/√(e² + ϑ), in (−1, 1) for every finite e."""
    return e / math.sqrt(e * e + vartheta)


class Transform(NamedTuple):
    """The error transformation of one axis at one instant."""

    xi: float  #: ξ, normalised error
    psi: float  #: Ψ = φ ξ; inside the funnel iff |Ψ| < 1
    eta: float  #: η = Ψ/(1 − Ψ²), the barrier (z1)
    rho1: float  #: ∂η/∂e [1/rad]
    rho2: float  #: ∂η/∂t at fixed e [1/s]


def transform(e: float, phi: float, phi_dot: float, vartheta: float) -> Transform:
    """Error transformation (eqs. 23-34) so that η̇ = ρ1 ė + ρ2.

    Valid for |Ψ| < 1; at |Ψ| ≥ 1 the barrier terms are ±∞ and the caller decides what to do
    when the funnel is reached.
    """
    r2 = e * e + vartheta
    r = math.sqrt(r2)
    xi = e / r
    psi = phi * xi
    gap = 1.0 - psi * psi
    if gap <= 0.0:  # on or past the funnel: the barrier is infinite; the caller's policy decides
        inf = math.copysign(math.inf, psi)
        return Transform(xi=xi, psi=psi, eta=inf, rho1=math.inf, rho2=math.copysign(math.inf, psi))
    common = (1.0 + psi * psi) / (gap * gap)
    return Transform(
        xi=xi,
        psi=psi,
        eta=psi / gap,
        rho1=common * phi * vartheta / (r2 * r),
        rho2=common * phi_dot * xi,
    )


def omega_from_bound(bound_rad: float, vartheta: float) -> float:
    """ω from the half-width I = √ϑ ω/√(1 − ω²): ω = I/√(ϑ + I²), in (0, 1]; 1 at I = ∞.

    The inverse of :func:`bound_from_omega`: finite where the bound is not, so a recording can
    tell an infinite bound (ω = 1, a funnel start) from a missing sample.
    """
    if bound_rad == math.inf:
        return 1.0
    return bound_rad / math.sqrt(vartheta + bound_rad * bound_rad)


def original_bound(time_s: np.ndarray, k_m: float, decay: float, vartheta: float) -> np.ndarray:
    """I(ω(t)) [rad] of the run's original funnel, clock from t = 0, for every sample time
    ``time_s`` [s]: the funnel a claim is judged against, which no re-anchor moves (∞ at t = 0).

    Closed form, vectorised: ω(t) = (1 − k_m) e^(−λt) + k_m, I = √ϑ ω/√(1 − ω²).
    """
    t = np.asarray(time_s, dtype=float)
    omega = (1.0 - k_m) * np.exp(-decay * t) + k_m
    gap = 1.0 - omega * omega
    with np.errstate(divide="ignore", invalid="ignore"):
        half_width = math.sqrt(vartheta) * omega / np.sqrt(gap)
    return np.where(gap > 0.0, half_width, np.inf)
