"""The law as the loop calls it: :class:`Controller`, the seed's compiled law
(:mod:`heli_service.core.kernels.seed`) with its state, one instance per run.

Here, not in the core, because it is where the compiled code is made ready
(:mod:`heli_service.compiled`) and held; the core keeps the maths and the typed parameters
and outputs (:mod:`heli_service.core.controller`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from heli_service.core.controller import (
    ControllerParams,
    ControlOutput,
    FunnelEvent,
    Variant,
    law_parameters,
    seed_family,
)
from heli_service.core.kernels.layout import OUT_WIDTH, OWN_SIGNALS
from heli_service.core.model import AXES
from heli_service.core.reference import RefSample

#: the own signals of a law that records none
_NO_OWN = (math.nan,) * len(OWN_SIGNALS)


class Controller:
    """Typed wrapper of the compiled law ``params.variant`` names (the seed's
    :func:`heli_service.core.kernels.seed.step`, a baseline's or a plug-in's, through its
    loop's ``law_step``: :func:`heli_service.compiled.kernels`); one instance per run. The law's state
    lives in one float64 array the kernel updates.

    Parameters
    ----------
    params:
        Gains, design choices and the nominal model.
    period_s:
        Sample period Ts [s] the law integrates its states over (Ŵ, Ξ̂, τ; ∫e).
    """

    def __init__(self, params: ControllerParams, period_s: float) -> None:
        if period_s <= 0.0:
            raise ValueError("period_s must be > 0")
        self.params = params
        self.period_s = period_s
        self.law = law_parameters(params, period_s)
        self._classic = params.classic_funnel()
        self._step_at: Callable[..., tuple] | None = None
        self._step: Callable[..., tuple] | None = (
            None  # compiled (or loaded) at the first step: a check needs no kernel
        )
        self.reset()

    def reset(self) -> None:
        """Return to the law's initial state (the seed's: Ŵ = 0, Ξ̂ = 0, τ unset, funnels at
        t = 0; a baseline's: ∫e = 0)."""
        from heli_service.core.kernels import loop, seed

        self.state = loop.initial_state(self.law)
        #: Ŵ (nodes, 2), a view of the state (the seed family's; (0, 2) for a baseline)
        self.weights = (
            seed.weights_of(self.state, self.params.nodes)
            if seed_family(self.params.variant)
            else np.empty((0, 2))
        )
        self._out = loop.outputs_of(self.state)
        plugin = self.params.plugin
        #: how many of the law's state floats are its own signals (a plug-in's ``signals``)
        self._own = len(plugin.signals) if plugin is not None else 0

    def own_signals(self) -> tuple[float, ...]:
        """The law's own signals after its last step, one float per
        :data:`~heli_service.core.kernels.layout.OWN_SIGNALS` column: a plug-in's ``signals``
        (the first floats of its state), NaN beyond them and for every built-in law."""
        if not self._own:
            return _NO_OWN
        first = OUT_WIDTH
        values = self.state[first : first + self._own].tolist()
        return (*values, *_NO_OWN[self._own :])

    @property
    def xi_hat(self) -> tuple[float, float]:
        """Ξ̂ per axis (pitch, yaw); NaN for a baseline, which has none."""
        from heli_service.core.kernels.seed import S_XI_P, S_XI_Y

        if not seed_family(self.params.variant):
            return math.nan, math.nan
        return float(self.state[S_XI_P]), float(self.state[S_XI_Y])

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
        step = self._step
        if step is None:
            from heli_service.compiled import compiled_law_step

            step = self._step = compiled_law_step(self.params.plugin)
        control, event = step(
            self.law,
            self.state,
            t,
            pitch,
            yaw,
            pitch_rate,
            yaw_rate,
            ref.pitch,
            ref.yaw,
            ref.pitch_rate,
            ref.yaw_rate,
            ref.pitch_acc,
            ref.yaw_acc,
        )
        if event:  # rare: a funnel event
            return self._with_events(control, t)
        return _new(ControlOutput, control)

    def step_at(
        self,
        t: float,
        pitch: float,
        yaw: float,
        pitch_rate: float,
        yaw_rate: float,
        reference: np.ndarray,
    ) -> tuple[ControlOutput, RefSample]:
        """:meth:`step` at the reference encoded in ``reference`` (``Reference.encoded()``),
        evaluated at ``t`` [s] in the same kernel call; returns the output and that sample."""
        step = self._step_at
        if step is None:
            from heli_service.compiled import compiled_law_step_at

            step = self._step_at = compiled_law_step_at(self.params.plugin)
        control, event, ref = step(
            self.law, self.state, reference, t, pitch, yaw, pitch_rate, yaw_rate
        )
        if event:  # rare: a funnel event
            return self._with_events(control, t), _new(RefSample, ref)
        return _new(ControlOutput, control), _new(RefSample, ref)

    def _with_events(self, control: tuple, t: float) -> ControlOutput:
        """The output of a step whose slots hold a funnel event, with its events and abort."""
        events, abort = control_events(self._out.tolist(), t)
        return _new(ControlOutput, (*control[:-2], events, abort))


#: ControlOutput._make without its length check: the kernel returns exactly its fields
_new = tuple.__new__


def control_events(values: list[float], t: float) -> tuple[tuple[FunnelEvent, ...], bool]:
    """The funnel events and the abort flag in a step's ``values`` (the kernel's output slots
    as a list) at ``t`` [s]."""
    from heli_service.core.kernels.layout import ACTIONS, O_ABORT, O_EVENT

    first, second = values[O_EVENT], values[O_EVENT + 3]
    if not (first or second):
        return (), False
    events = []
    for axis in (0, 1):
        code = int(values[O_EVENT + 3 * axis])
        if code:
            base = O_EVENT + 3 * axis
            events.append(
                FunnelEvent(AXES[axis], t, values[base + 1], values[base + 2], ACTIONS[code])
            )
    return tuple(events), bool(values[O_ABORT])
