"""The layouts the kernels share and the codes they speak, stated once (no numba here: a
reader of a run's outputs or events needs them without the compiled code).

* ``law`` — a law's frozen parameters: slot :data:`L_KIND` names the law (:data:`LAW_KIND`),
  the rest is that law's own (its module's ``L_*`` slots and ``parameters``).
* ``state`` — a law's state: the outputs of its last step first (:data:`OUT_WIDTH`: the floats
  of ControlOutput in :data:`OUT_FIELDS` order, the abort flag and one event per axis), then
  the law's own state (its module's ``S_*`` slots).
* ``model`` — :data:`MODEL_WIDTH` helicopter parameters in :data:`MODEL_FIELDS` order.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: the helicopter parameters in the order of a ``model`` array (HeliParams' field names)
MODEL_FIELDS = ("Jp", "Jy", "m", "lcm", "Kpp", "Kpy", "Kyp", "Kyy", "Dp", "Dy", "g")
MODEL_WIDTH = len(MODEL_FIELDS)

#: the first slot of an encoded reference (:mod:`heli_service.core.reference`): sine, hold,
#: steps
REF_SINE, REF_HOLD, REF_STEPS = 0, 1, 2

#: slot 0 of every ``law`` array: which law's step the loop calls
L_KIND = 0
#: the laws the kernels know, by the name a run's config gives them
LAW_KIND = {"ppc": 0, "no_ppc": 0, "classic_ppc": 0, "lqr_i": 1, "pid": 2}
SEED_LAW, LQR_I_LAW, PID_LAW = 0, 1, 2
#: a law from another package (:mod:`heli_service.plugin`), stepped by a loop of its own
PLUGIN_LAW = 3

#: funnel actions: 0 none, then the names the events carry; a policy is one of 1, 3, 4
ACTIONS = ("", "reanchor", "reanchor+clamp", "clamp", "abort")
POLICY_CODE = {"reanchor": 1, "clamp": 3, "abort": 4}
#: no funnel guard at all: the seed's eqs. 21-34 as printed, Ψ free to cross ±1 (no config
#: reaches it; tests show what the guard prevents)
UNGUARDED = 0
REANCHOR, REANCHOR_CLAMP, CLAMP, ABORT = 1, 2, 3, 4
#: the seed family's variants (one law, three funnels)
VARIANT_CODE = {"ppc": 0, "no_ppc": 1, "classic_ppc": 2}
PPC, NO_PPC, CLASSIC_PPC = 0, 1, 2
#: how v is solved from the two axes' demands (``controller.allocation``)
ALLOCATION_CODE = {"seed": 0, "saturation_aware": 1}
SEED_ALLOCATION, SATURATION_AWARE = 0, 1

#: the outputs, in the order of ControlOutput's floats, then abort and the events
OUT_FIELDS = (
    "v_pitch",
    "v_yaw",
    "u_pitch",
    "u_yaw",
    "e_pitch",
    "e_yaw",
    "bound_pitch",
    "bound_yaw",
    "omega_pitch",
    "omega_yaw",
    "funnel_clock_pitch",
    "funnel_clock_yaw",
    "psi_pitch",
    "psi_yaw",
    "weight_norm",
    "xi_hat_pitch",
    "xi_hat_yaw",
    "v_cross_pitch",
    "v_cross_yaw",
    "integral_pitch",
    "integral_yaw",
)
O_ABORT = len(OUT_FIELDS)  # 1.0 when the abort policy asks for a safe stop
assert O_ABORT == 21  # loop._returned boxes out[0:21], one by one
#: where the seed family's own outputs are (bound … v_cross), and the baselines' integrators
O_SEED_FIRST, O_SEED_END = OUT_FIELDS.index("bound_pitch"), OUT_FIELDS.index("v_cross_yaw") + 1
O_INTEGRAL = OUT_FIELDS.index("integral_pitch")
#: per axis (pitch, yaw): action code (0: no event), Ψ (classic: ẽ) reached, error [rad]
O_EVENT = O_ABORT + 1
OUT_WIDTH = O_EVENT + 6

#: how a block of :func:`~.loop.closed_loop` ended
LOOP_DONE, LOOP_MEASUREMENT, LOOP_NOT_FINITE, LOOP_ABORT = 0, 1, 2, 3
#: one funnel event of :func:`~.loop.closed_loop`: step, axis (0 pitch, 1 yaw), action code, Ψ, e
EVENT_WIDTH = 5
#: the row slots :func:`~.loop.closed_loop` fills from the loop itself, in this order (signal
#: names of :data:`heli_service.schema.SIGNALS`, which the caller maps to columns); U is the
#: loop's, clamped to the plant's limits
LOOP_ROW_FIELDS = (
    "step",
    "time_s",
    "pitch",
    "yaw",
    "pitch_rate",
    "yaw_rate",
    "pitch_ref",
    "yaw_ref",
    "u_pitch",
    "u_yaw",
)
#: ... then every law output but U, in :data:`OUT_FIELDS`' order (each one a signal)
LAW_ROW_FIELDS = tuple(name for name in OUT_FIELDS if name not in ("u_pitch", "u_yaw"))
#: ... then a plug-in law's own signals: the first floats of its own state, as many as its
#: ``signals`` names (NaN beyond them, and for every built-in law)
OWN_SIGNALS = ("law_0", "law_1", "law_2", "law_3")
ROW_FIELDS = LOOP_ROW_FIELDS + LAW_ROW_FIELDS + OWN_SIGNALS
#: where each of :data:`LAW_ROW_FIELDS` is in the law's output slots
LAW_ROW_SLOTS = np.array([OUT_FIELDS.index(name) for name in LAW_ROW_FIELDS], dtype=np.int64)


# -- what the funnel kernels return (heli_service.core.ppc names and documents them) ----------
class Transform(NamedTuple):
    """The error transformation of one axis at one instant."""

    xi: float  #: ξ, normalised error
    psi: float  #: Ψ = φ ξ; inside the funnel iff |Ψ| < 1
    eta: float  #: η = Ψ/(1 − Ψ²), the barrier (z1)
    rho1: float  #: ∂η/∂e [1/rad]
    rho2: float  #: ∂η/∂t at fixed e [1/s]


class ClassicTransform(NamedTuple):
    """The conventional error transformation of one axis at one instant."""

    ratio: float  #: ẽ = e/ρ, the normalised error; inside the funnel iff |ẽ| < 1
    z1: float  #: atanh ẽ = ½ ln((1 + ẽ)/(1 − ẽ)), the transformed error
    rho1: float  #: ∂z1/∂e = 1/(ρ(1 − ẽ²)) [1/rad]
    rho2: float  #: ∂z1/∂t at fixed e = −ẽ ρ̇/(ρ(1 − ẽ²)) [1/s]


# -- what the metrics kernel writes (heli_service.core.metrics names and documents them) -------
#: the order of the per-axis metrics in the kernel's output (core.metrics.METRIC_TABLE's, which
#: checks it at import)
METRIC_FIELDS = (
    "iae", "ise", "itae", "max_abs_e", "rms_e",
    "iae_settled", "ise_settled", "itae_settled", "max_abs_e_settled", "rms_e_settled",
    "max_abs_e_final", "settling_time_s", "overshoot",
    "time_in_bound", "violations", "time_in_bound_active", "violations_active",
    "max_abs_psi", "funnel_events", "energy", "saturated_fraction",
    "max_abs_v", "max_abs_u", "max_abs_v_cross",
)  # fmt: skip
OUTCOME_WINDOW_S = 5.0  #: ``max_abs_e_final`` looks at the run's last this many seconds [s]
