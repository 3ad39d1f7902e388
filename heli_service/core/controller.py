"""Adaptive RBF-NN dynamic-surface controller with global prescribed performance (seed §3).

Pure computation, no I/O. The law itself is one compiled kernel,
:func:`heli_service.core.kernels.seed.step` (its only copy); this module holds its typed
parameters and outputs, and :class:`heli_service.run.law.Controller` steps it once
per sample (one measurement and one reference sample in, the control and the signals worth
recording out). The adaptive state (Ŵ, Ξ̂, τ,
previous v, funnel clocks) is one float64 array the kernel updates once per sample (explicit
Euler for Ŵ and Ξ̂, exact discretisation for the τ filter).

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
no start from |e(0)| ≥ ρ0: ``Controller.start_violations``). Everything else (α,
the DSC filter, the NN, adaptation, saturation) is the same for the three.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, NamedTuple

import numpy as np

from heli_service.core import ppc
from heli_service.core.baselines import LqrIParams, PidParams, feedforward_terms, lqr_i_gains
from heli_service.core.model import SEED_U_MAX_V, HeliParams

FunnelPolicy = Literal["reanchor", "clamp", "abort"]
Allocation = Literal["seed", "saturation_aware"]
NN_INPUTS = 10


class Variant(StrEnum):
    """The control law: global PPC (the seed), its ablation, or conventional PPC.

    Re-exported by :mod:`heli_service.schema`, the vocabulary of a run.
    """

    PPC = "ppc"  #: global prescribed performance (seed §2.3)
    NO_PPC = "no_ppc"  #: the seed's ablation: z1 = e, ρ1 = 1, ρ2 = 0
    CLASSIC_PPC = "classic_ppc"  #: conventional (semi-global) PPC, Bechlioulis & Rovithakis
    LQR_I = "lqr_i"  #: LQR with integral action, Quanser's courseware (core.baselines)
    PID = "pid"  #: a PID per axis with gravity feed-forward (core.baselines)

    @property
    def seed_family(self) -> bool:
        """One of the seed's three: the adaptive law with a funnel (or its ablation)."""
        return self in SEED_VARIANTS


def seed_family(variant: Variant | str) -> bool:
    """``variant`` is one of the seed's three (a plug-in's name is not)."""
    return isinstance(variant, Variant) and variant.seed_family


#: the seed's law and its two funnels' variants: the paper's comparison, ``heli compare``'s
#: default
SEED_VARIANTS = (Variant.PPC, Variant.NO_PPC, Variant.CLASSIC_PPC)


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
    u_max: tuple[float, float] = (SEED_U_MAX_V, SEED_U_MAX_V)  #: saturation designed for [V]
    gain_floor: float = 0.05  #: lower bound of the secant slope H
    #: which law (see :class:`Variant`), or a plug-in's name (then ``plugin`` is that law)
    variant: Variant | str = Variant.PPC
    funnel_policy: FunnelPolicy = "reanchor"  #: the global law's (``classic`` has its own)
    funnel_margin: float = 1e-3  #: |Ψ| (or |ẽ|) ≥ 1 − margin counts as reaching the funnel
    #: how v is solved from both axes' demands: ``seed`` (v = (P H)⁻¹ rhs, the paper's) or
    #: ``saturation_aware`` (an axis over its limit counts at its limit in the other's row)
    allocation: Allocation = "seed"
    model: HeliParams = field(default_factory=HeliParams)  #: the controller's nominal model
    classic: ClassicFunnel = field(default_factory=ClassicFunnel)  #: the ``classic_ppc`` funnel
    lqr_i: LqrIParams = field(default_factory=LqrIParams)  #: the ``lqr_i`` baseline
    pid: PidParams = field(default_factory=PidParams)  #: the ``pid`` baseline
    #: a plug-in law (heli_service.plugin.PluginLaw) when ``variant`` names one, and its
    #: parameters (an instance of its ``params``)
    plugin: Any = None
    plugin_params: Any = None

    def classic_funnel(self) -> tuple[float, float, float]:
        """The conventional funnel's (ρ0 [rad], ρ∞ [rad], l [1/s]), unset values derived."""
        c = self.classic
        rho_inf = c.rho_inf if c.rho_inf is not None else ppc.final_bound(self.k_m, self.vartheta)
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


def law_parameters(params: ControllerParams, period_s: float) -> np.ndarray:
    """The kernel's ``law`` array of ``params.variant``'s law at the sample period
    ``period_s`` [s]: a plug-in's (its ``pack``), the seed's (:func:`heli_service.core.kernels.seed.parameters`, the
    centres drawn here) or a baseline's (its gains designed here: LQR-I's by
    python-control from the nominal model, :func:`~heli_service.core.baselines.lqr_i_gains`)."""
    from heli_service.core.kernels import baseline, lqr_i, pid, plugin, seed

    if params.plugin is not None:
        law = params.plugin
        own = law.law_floats(params.plugin_params, params.model, period_s)
        return plugin.parameters(params.u_max, law.state_size, own, len(law.signals))
    if params.variant is Variant.LQR_I or params.variant is Variant.PID:
        chosen = params.lqr_i if params.variant is Variant.LQR_I else params.pid
        block = baseline.feedforward_block(
            *feedforward_terms(
                params.model, chosen.gravity_feedforward, chosen.reference_feedforward
            )
        )
        limit = chosen.integral_limit_v
        if params.variant is Variant.LQR_I:
            gains = lqr_i_gains(params.lqr_i, params.model)
            return lqr_i.parameters(gains, params.u_max, limit, period_s, block)
        p = params.pid
        return pid.parameters(p.kp, p.ki, p.kd, params.u_max, limit, period_s, block)
    return seed.parameters(params, period_s, rbf_centres(params))


#: the state LQR-I's gains multiply, in K's column order
LQR_I_STATE = ("e_pitch", "e_yaw", "e_pitch_rate", "e_yaw_rate", "integral_pitch", "integral_yaw")


def law_design(params: ControllerParams) -> dict[str, object]:
    """What a baseline's start computed from its config, for the recording: LQR-I's K [V per
    unit of :data:`LQR_I_STATE`] and the PID's gains, each with the feed-forward's gravity
    voltage [V]; the seed's law designs nothing at its start (empty)."""
    if params.variant is Variant.LQR_I:
        gains = lqr_i_gains(params.lqr_i, params.model)
        return {"K": gains.tolist(), "state": list(LQR_I_STATE), **_feedforward(params.lqr_i)}
    if params.variant is Variant.PID:
        p = params.pid
        return {"kp": list(p.kp), "ki": list(p.ki), "kd": list(p.kd), **_feedforward(p)}
    if params.plugin is not None and params.plugin.signals:
        # a plug-in's own signals, named for the recorder and every reader of the recording
        # (which may not have the plug-in installed)
        return {"signals": [list(label) for label in params.plugin.signals]}
    return {}


def _feedforward(law: LqrIParams | PidParams) -> dict[str, object]:
    return {
        "gravity_feedforward": law.gravity_feedforward,
        "reference_feedforward": law.reference_feedforward,
    }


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
    #: half-width I(ω) [rad] of the funnel ``e`` was measured against (∞ at the run's start; on a
    #: re-anchoring sample the old funnel's, breached or nearly); classic: ρ(t)
    bound_pitch: float
    bound_yaw: float
    omega_pitch: float  #: ω = 1/φ of the funnel in force, in (k_m, 1]: finite where I is ∞
    omega_yaw: float  #: (classic: the ω with I(ω) = ρ(t), ``ppc.omega_from_bound``)
    #: time since the funnel ``e`` was measured against started [s] (a re-anchor's new funnel
    #: shows from the next sample on, as in ``bound`` and ``omega``)
    funnel_clock_pitch: float
    funnel_clock_yaw: float
    psi_pitch: float  #: Ψ (|Ψ| < 1 inside the funnel); classic: ẽ = e/ρ
    psi_yaw: float
    weight_norm: float  #: ‖Ŵ‖_F after this sample's update
    xi_hat_pitch: float  #: Ξ̂ after this sample's update
    xi_hat_yaw: float
    #: the decoupling share of v [V]: the part of v_pitch that cancels the yaw input's coupling
    #: through P (−P12 h_y v_y / (P11 h_p), v_y as the allocation counts it), and vice versa
    v_cross_pitch: float
    v_cross_yaw: float
    #: the integrator of e [rad s] (lqr_i, pid; NaN for the seed's law, which has none)
    integral_pitch: float
    integral_yaw: float
    events: tuple[FunnelEvent, ...]  #: funnel events of this sample (usually empty)
    abort: bool  #: the ``abort`` policy asks the loop for a safe stop


def __getattr__(name: str):
    # secant_slope is a kernel; importing it here would import numba with this module
    if name == "secant_slope":
        from heli_service.core.kernels import seed

        return seed.secant_slope
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
