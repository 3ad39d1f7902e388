"""Adaptive RBF-NN dynamic-surface controller with global prescribed performance (seed §3).

Pure computation, no I/O: :meth:`AdaptiveController.step` takes one measurement and one
reference sample and returns the control and the signals worth recording. The adaptive state
(Ŵ, Ξ̂, τ, previous v, funnel clocks) lives in the controller object and is updated once per
sample (explicit Euler for Ŵ and Ξ̂, exact discretisation for the τ filter).

Choices the seed leaves open (DESIGN §2), each a field of :class:`ControllerParams`:

* ``H = h_v∞`` is taken as the secant slope h(v⁻)/v⁻ at the previous sample's v, floored at
  ``gain_floor`` so P·H stays invertible (:func:`secant_slope`).
* v inside the NN input Z is the previous sample's v, divided by ``u_max`` to be O(1).
* RBF centres are uniform in ``[−rbf_centre_range, rbf_centre_range]^10`` from ``rbf_seed``;
  the width is ``ζ² = rbf_variance`` in ``S_j = exp(−‖Z − c_j‖²/ζ²)``.
* Funnel violation (|Ψ| ≥ 1 − ``funnel_margin``): ``reanchor`` restarts the funnel clock of that
  axis (and resets its τ filter to the new α), ``clamp`` saturates Ψ, ``abort`` asks for a safe
  stop. Re-anchoring falls back to clamping if even φ = 1 cannot bring |Ψ| under the margin
  (|e| ≳ 30 rad).

Three variants of the law (:class:`Variant`, DESIGN §2): ``ppc`` the global law above,
``no_ppc`` the seed's ablation (z1 = e, ρ1 = 1, ρ2 = 0; the global bound still computed for
comparison), ``classic_ppc`` conventional PPC (:func:`~heli_service.core.ppc.classic_transform`
in the funnel ρ(t) of :class:`ClassicFunnel`, its own breach policy, ``abort`` by default, and
no start from |e(0)| ≥ ρ0: :meth:`AdaptiveController.start_violations`). Everything else (α,
the DSC filter, the NN, adaptation, saturation) is the same for the three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal, NamedTuple

import numpy as np

from heli_service.core import ppc
from heli_service.core.model import AXES, HeliParams, drift_and_gain
from heli_service.core.reference import RefSample

FunnelPolicy = Literal["reanchor", "clamp", "abort"]
NN_INPUTS = 10


class Variant(StrEnum):
    """The control law: global PPC (the seed), its ablation, or conventional PPC.

    Re-exported by :mod:`heli_service.run.schema`, the vocabulary of a run.
    """

    PPC = "ppc"  #: global prescribed performance (seed §2.3)
    NO_PPC = "no_ppc"  #: the seed's ablation: z1 = e, ρ1 = 1, ρ2 = 0
    CLASSIC_PPC = "classic_ppc"  #: conventional (semi-global) PPC, Bechlioulis & Rovithakis


@dataclass(frozen=True, slots=True)
class ClassicFunnel:
    """The conventional-PPC funnel ρ(t) = (ρ0 − ρ∞)e^(−l t) + ρ∞ and what a breach does.

    The defaults match the global funnel's end and speed (DESIGN §2): unset ``rho_inf`` is
    I(k_m) = √ϑ k_m/√(1 − k_m²) and unset ``decay`` is λ, from :class:`ControllerParams`.
    """

    rho0: float = 0.5  #: ρ(0) [rad]; a start with |e(0)| ≥ ρ0 is infeasible
    rho_inf: float | None = None  #: ρ(∞) [rad]; None: I(k_m), the global funnel's end
    decay: float | None = None  #: l [1/s]; None: the global law's λ
    #: |ẽ| ≥ 1 − funnel_margin later on: this law has no global property to fall back on
    funnel_policy: FunnelPolicy = "abort"


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Gains and design choices; defaults are the seed's §4 values."""

    k1: tuple[float, float] = (18.0, 18.0)  #: virtual-control gain per axis [1/s]
    k2: tuple[float, float] = (18.0, 18.0)  #: surface gain per axis [1/s]
    gamma_w: float = 15.0  #: NN learning rate Γ_w
    psi_xi: float = 2.0  #: Ξ̂ adaptation rate ψ
    sigma_w: float = 0.01  #: σ-modification of Ŵ
    sigma_xi: float = 0.01  #: σ-modification of Ξ̂
    k_m: float = 0.03  #: φ(∞) = 1/k_m
    decay: float = 1.5  #: λ in φ(t) [1/s]
    vartheta: float = 2.0  #: ϑ [rad²]
    beta: float = 0.01  #: DSC filter time constant [s]
    epsilon: float = 0.45  #: tanh smoothing width ε [rad/s]
    nodes: int = 32  #: RBF node count
    rbf_variance: float = 16.0  #: ζ² of the Gaussian nodes
    rbf_centre_range: float = 1.0  #: centres uniform in ±range per (scaled) input
    rbf_seed: int = 0  #: seed of the centre draw
    u_max: tuple[float, float] = (24.0, 24.0)  #: saturation the controller designs for [V]
    gain_floor: float = 0.05  #: lower bound of the secant slope H
    variant: Variant = Variant.PPC  #: which law (see :class:`Variant`)
    funnel_policy: FunnelPolicy = "reanchor"  #: the global law's (``classic`` has its own)
    funnel_margin: float = 1e-3  #: |Ψ| (or |ẽ|) ≥ 1 − margin counts as reaching the funnel
    model: HeliParams = field(default_factory=HeliParams)  #: the controller's nominal model
    classic: ClassicFunnel = field(default_factory=ClassicFunnel)  #: the ``classic_ppc`` funnel

    def classic_funnel(self) -> tuple[float, float, float]:
        """The conventional funnel's (ρ0 [rad], ρ∞ [rad], l [1/s]), unset values derived."""
        c = self.classic
        rho_inf = (
            c.rho_inf if c.rho_inf is not None else ppc.bound_from_omega(self.k_m, self.vartheta)
        )
        return c.rho0, rho_inf, c.decay if c.decay is not None else self.decay

    @property
    def active_funnel_policy(self) -> FunnelPolicy:
        """The funnel policy of this variant's law."""
        return (
            self.classic.funnel_policy
            if self.variant is Variant.CLASSIC_PPC
            else self.funnel_policy
        )


def rbf_centres(params: ControllerParams) -> np.ndarray:
    """The (nodes, 10) centre matrix drawn deterministically from ``params.rbf_seed``."""
    rng = np.random.default_rng(params.rbf_seed)
    r = params.rbf_centre_range
    return rng.uniform(-r, r, size=(params.nodes, NN_INPUTS))


class FunnelEvent(NamedTuple):
    """|Ψ| reached the funnel on one axis; ``action`` is the policy that was applied."""

    axis: str
    time_s: float
    psi: float
    error_rad: float
    action: str


class ControlOutput(NamedTuple):
    """One sample of control and of the signals the loop records."""

    v_pitch: float  #: controller output before saturation [V]
    v_yaw: float
    u_pitch: float  #: saturated command U = sat(v) [V]
    u_yaw: float
    e_pitch: float  #: tracking error x1 − x_d [rad]
    e_yaw: float
    bound_pitch: float  #: funnel half-width I(ω) [rad] (∞ at a funnel start); classic: ρ(t)
    bound_yaw: float
    omega_pitch: float  #: ω = 1/φ of the funnel in force, in (k_m, 1]: finite where I is ∞
    omega_yaw: float  #: (classic: the ω with I(ω) = ρ(t), ``ppc.omega_from_bound``)
    funnel_clock_pitch: float  #: time since the funnel in force started [s] (0 at a re-anchor)
    funnel_clock_yaw: float
    psi_pitch: float  #: Ψ (|Ψ| < 1 inside the funnel); classic: ẽ = e/ρ
    psi_yaw: float
    weight_norm: float  #: ‖Ŵ‖_F after this sample's update
    xi_hat_pitch: float  #: Ξ̂ after this sample's update
    xi_hat_yaw: float
    events: tuple[FunnelEvent, ...]  #: funnel events of this sample (usually empty)
    abort: bool  #: the ``abort`` policy asks the loop for a safe stop


def _sat(v: float, limit: float) -> float:
    return limit if v > limit else (-limit if v < -limit else v)


def secant_slope(v: float, u_max: float, floor: float) -> float:
    """The controller's H: the secant slope h(v)/v of the saturation h(v) = u_max tanh(v/u_max).

    Parameters
    ----------
    v:
        The controller output the slope is taken at [V] (the previous sample's v).
    u_max:
        The saturation level [V].
    floor:
        Lower bound of the result, so that P·H stays invertible for large |v|.

    Returns
    -------
    float
        h(v)/v in (0, 1], 1 at v = 0, never below ``floor``.
    """
    x = v / u_max
    slope = 1.0 if abs(x) < 1e-8 else math.tanh(x) / x
    return slope if slope > floor else floor


class AdaptiveController:
    """Stateful wrapper of the control law; one instance per run.

    Parameters
    ----------
    params:
        Gains, design choices and the nominal model.
    period_s:
        Sample period Ts [s] used to integrate Ŵ, Ξ̂ and τ.
    """

    def __init__(self, params: ControllerParams, period_s: float) -> None:
        if period_s <= 0.0:
            raise ValueError("period_s must be > 0")
        self.params = params
        self.period_s = period_s
        centres = rbf_centres(params)
        inv_width = 1.0 / params.rbf_variance
        # ‖Z − c‖²/ζ² = ‖Z‖²/ζ² − 2 c·Z/ζ² + ‖c‖²/ζ²: one mat-vec per sample.
        self._centres_x2 = 2.0 * inv_width * centres
        self._centre_sq = inv_width * np.einsum("ij,ij->i", centres, centres)
        self._inv_width = inv_width
        self._basis = np.empty(params.nodes)
        self._basis_column = self._basis[:, None]  # a view, for the rank-1 weight update
        self._tau_decay = math.exp(-period_s / params.beta)
        self._w_shrink = 1.0 - period_s * params.gamma_w * params.sigma_w
        self._w_gain = period_s * params.gamma_w
        self._xi_shrink = 1.0 - period_s * params.psi_xi * params.sigma_xi
        self._xi_gain = period_s * params.psi_xi
        self._classic = params.classic_funnel()
        self._policy = params.active_funnel_policy
        self.reset()

    def reset(self) -> None:
        """Return to the initial adaptive state: Ŵ = 0, Ξ̂ = 0, τ unset, funnels at t = 0."""
        self.weights = np.zeros((self.params.nodes, 2))
        self._weights_flat = self.weights.reshape(-1)  # a view, for the norm
        self.xi_hat = [0.0, 0.0]
        self.tau: list[float] | None = None
        self.v_prev = [0.0, 0.0]
        self.funnel_start_s = [0.0, 0.0]

    def start_violations(self, e_pitch: float, e_yaw: float) -> tuple[tuple[str, float], ...]:
        """The axes whose initial error [rad] this law cannot start from, with |e(0)| [rad].

        Conventional PPC needs |e(0)| < ρ0 (the funnel at t = 0) on both axes; the global law
        and the ablation start from anywhere (empty). Called before the first control.
        """
        if self.params.variant is not Variant.CLASSIC_PPC:
            return ()
        rho0 = self._classic[0]
        return tuple(
            (axis, abs(e)) for axis, e in zip(AXES, (e_pitch, e_yaw), strict=True) if abs(e) >= rho0
        )

    # -- one axis of the error transformation ---------------------------------------------
    def _surface(
        self, axis: int, t: float, e: float
    ) -> tuple[float, float, float, float, float, FunnelEvent | None]:
        """z1, ρ1, ρ2, Ψ, I(ω) for one axis, applying the funnel policy when needed.

        For ``classic_ppc`` the last two are ẽ and ρ(t) (:meth:`_classic_surface`).
        """
        p = self.params
        if p.variant is Variant.CLASSIC_PPC:
            return self._classic_surface(axis, t, e)
        phi, phi_dot = ppc.scale(t - self.funnel_start_s[axis], p.k_m, p.decay)
        tr = ppc.transform(e, phi, phi_dot, p.vartheta)
        if p.variant is Variant.NO_PPC:
            return e, 1.0, 0.0, tr.psi, ppc.bound_from_omega(1.0 / phi, p.vartheta), None
        event = None
        limit = 1.0 - p.funnel_margin
        if abs(tr.psi) >= limit:
            action: str = p.funnel_policy
            psi_reached = tr.psi
            if action == "reanchor":
                self.funnel_start_s[axis] = t
                phi, phi_dot = ppc.scale(0.0, p.k_m, p.decay)
                tr = ppc.transform(e, phi, phi_dot, p.vartheta)
                if self.tau is not None:
                    self.tau[axis] = math.nan  # re-seeded from the new α below
                if abs(tr.psi) >= limit:
                    action = "reanchor+clamp"
            event = FunnelEvent(AXES[axis], t, psi_reached, e, action)
            if abs(tr.psi) >= limit:
                psi = math.copysign(limit, tr.psi)
                gap = 1.0 - psi * psi
                common = (1.0 + psi * psi) / (gap * gap)
                r2 = e * e + p.vartheta
                tr = ppc.Transform(
                    tr.xi,
                    psi,
                    psi / gap,
                    common * phi * p.vartheta / (r2 * math.sqrt(r2)),
                    common * phi_dot * tr.xi,
                )
        return tr.eta, tr.rho1, tr.rho2, tr.psi, ppc.bound_from_omega(1.0 / phi, p.vartheta), event

    def _classic_surface(
        self, axis: int, t: float, e: float
    ) -> tuple[float, float, float, float, float, FunnelEvent | None]:
        """z1, ρ1, ρ2, ẽ, ρ(t) of conventional PPC for one axis, with its breach policy.

        A re-anchor restarts ρ at ρ0, which holds the error only if |e| < ρ0: otherwise it
        falls back to clamping, as the global law does.
        """
        rho0, rho_inf, decay = self._classic
        rho, rho_dot = ppc.classic_funnel(t - self.funnel_start_s[axis], rho0, rho_inf, decay)
        tr = ppc.classic_transform(e, rho, rho_dot)
        limit = 1.0 - self.params.funnel_margin
        if abs(tr.ratio) < limit:
            return tr.z1, tr.rho1, tr.rho2, tr.ratio, rho, None
        action: str = self._policy
        ratio_reached = tr.ratio
        if action == "reanchor":
            self.funnel_start_s[axis] = t
            rho, rho_dot = ppc.classic_funnel(0.0, rho0, rho_inf, decay)
            tr = ppc.classic_transform(e, rho, rho_dot)
            if self.tau is not None:
                self.tau[axis] = math.nan  # re-seeded from the new α in step
            if abs(tr.ratio) >= limit:
                action = "reanchor+clamp"
        if abs(tr.ratio) >= limit:  # clamp ẽ at ±limit
            tr = ppc.classic_at_ratio(math.copysign(limit, tr.ratio), rho, rho_dot)
        event = FunnelEvent(AXES[axis], t, ratio_reached, e, action)
        return tr.z1, tr.rho1, tr.rho2, tr.ratio, rho, event

    def step(
        self,
        t: float,
        pitch: float,
        yaw: float,
        pitch_rate: float,
        yaw_rate: float,
        ref: RefSample,
    ) -> ControlOutput:
        """Compute v and U for the measurement at time ``t`` [s since run start]."""
        p = self.params
        e_p = pitch - ref.pitch
        e_y = yaw - ref.yaw
        z1_p, rho1_p, rho2_p, psi_p, bound_p, ev_p = self._surface(0, t, e_p)
        z1_y, rho1_y, rho2_y, psi_y, bound_y, ev_y = self._surface(1, t, e_y)

        # Virtual control and the first-order DSC filter; τ̇ stands in for α̇.
        alpha_p = -(p.k1[0] * z1_p + rho2_p) / rho1_p + ref.pitch_rate
        alpha_y = -(p.k1[1] * z1_y + rho2_y) / rho1_y + ref.yaw_rate
        if self.tau is None:
            self.tau = [alpha_p, alpha_y]
        tau = self.tau
        if tau[0] != tau[0]:  # NaN: re-seeded after a re-anchor
            tau[0] = alpha_p
        if tau[1] != tau[1]:
            tau[1] = alpha_y
        beta = p.beta
        tau_dot_p = (alpha_p - tau[0]) / beta
        tau_dot_y = (alpha_y - tau[1]) / beta
        decay = self._tau_decay
        tau[0] = alpha_p + (tau[0] - alpha_p) * decay
        tau[1] = alpha_y + (tau[1] - alpha_y) * decay

        z2_p = pitch_rate - alpha_p
        z2_y = yaw_rate - alpha_y

        # RBF layer on Z = [x1, x2, x_d, ẋ_d, v⁻/u_max].
        v_prev = self.v_prev
        u_max_p, u_max_y = p.u_max
        z_in = (
            pitch,
            yaw,
            pitch_rate,
            yaw_rate,
            ref.pitch,
            ref.yaw,
            ref.pitch_rate,
            ref.yaw_rate,
            v_prev[0] / u_max_p,
            v_prev[1] / u_max_y,
        )
        z_sq = 0.0
        for value in z_in:
            z_sq += value * value
        basis = self._basis
        np.dot(self._centres_x2, z_in, out=basis)
        basis -= self._centre_sq
        basis -= self._inv_width * z_sq
        np.exp(basis, out=basis)
        nn_p, nn_y = (basis @ self.weights).tolist()

        q_p, q_y, p11, p12, p21, p22 = drift_and_gain(p.model, pitch, pitch_rate, yaw_rate)
        eps = p.epsilon
        tanh_p = math.tanh(z2_p / eps)
        tanh_y = math.tanh(z2_y / eps)
        xi_p, xi_y = self.xi_hat
        rhs_p = -q_p - nn_p - rho1_p * z1_p - p.k2[0] * z2_p - tanh_p * xi_p + tau_dot_p
        rhs_y = -q_y - nn_y - rho1_y * z1_y - p.k2[1] * z2_y - tanh_y * xi_y + tau_dot_y

        # v = (P H)⁻¹ rhs with H = diag(h_p, h_y): solve the 2×2 system in closed form.
        h_p = secant_slope(v_prev[0], u_max_p, p.gain_floor)
        h_y = secant_slope(v_prev[1], u_max_y, p.gain_floor)
        det = p11 * p22 - p12 * p21
        v_p = (p22 * rhs_p - p12 * rhs_y) / (det * h_p)
        v_y = (p11 * rhs_y - p21 * rhs_p) / (det * h_y)
        v_prev[0] = v_p
        v_prev[1] = v_y

        # Adaptation laws (51)-(52), one Euler step.
        w = self.weights
        w *= self._w_shrink
        g = self._w_gain
        w += self._basis_column * np.array((g * z2_p, g * z2_y))
        self.xi_hat[0] = xi_p * self._xi_shrink + self._xi_gain * z2_p * tanh_p
        self.xi_hat[1] = xi_y * self._xi_shrink + self._xi_gain * z2_y * tanh_y
        flat = self._weights_flat
        weight_norm = math.sqrt(float(flat @ flat))

        events: tuple[FunnelEvent, ...] = ()
        if ev_p is not None or ev_y is not None:
            events = tuple(ev for ev in (ev_p, ev_y) if ev is not None)
        abort = self._policy == "abort" and bool(events)
        return ControlOutput(
            v_p,
            v_y,
            _sat(v_p, u_max_p),
            _sat(v_y, u_max_y),
            e_p,
            e_y,
            bound_p,
            bound_y,
            ppc.omega_from_bound(bound_p, p.vartheta),
            ppc.omega_from_bound(bound_y, p.vartheta),
            t - self.funnel_start_s[0],  # after _surface: a re-anchor at t reads 0
            t - self.funnel_start_s[1],
            psi_p,
            psi_y,
            weight_norm,
            self.xi_hat[0],
            self.xi_hat[1],
            events,
            abort,
        )
