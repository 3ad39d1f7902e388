"""What the loop adds around a plug-in law's step (:mod:`heli_service.plugin`): the law gives
v per axis; U = sat(v) at the saturation designed for, e, and NaN where the built-in laws
have their own signals, are written here.

``law``: slot :data:`~.layout.L_KIND`, the saturation designed for per axis [V], the size of
the plug-in's own state, how many of its first floats are signals, then its own parameter floats (its step sees ``law[L_OWN:]``). ``state``: the outputs, then
the plug-in's own state (its step sees ``state[OUT_WIDTH:]``, zeros at the start).
"""

from __future__ import annotations

import math

import numpy as np

from heli_service.core.kernels.baseline import write_outputs
from heli_service.core.kernels.jit import jit
from heli_service.core.kernels.layout import L_KIND, OUT_WIDTH, PLUGIN_LAW

L_UMAXP, L_UMAXY, L_STATE_SIZE = L_KIND + 1, L_KIND + 2, L_KIND + 3
L_SIGNALS = L_KIND + 4  #: how many of its state's first floats are its own signals
L_OWN = L_KIND + 5  #: the first of the plug-in's own parameter slots


@jit
def outputs(law: np.ndarray, state: np.ndarray, v_p: float, v_y: float, e_p: float, e_y: float):
    """A plug-in's sample into the output slots: v [V], U = sat(v) [V], e [rad]; no
    integrators, no funnel, no abort."""
    write_outputs(state, v_p, v_y, law[L_UMAXP], law[L_UMAXY], e_p, e_y, math.nan, math.nan)


@jit
def signal_count(law: np.ndarray) -> int:
    """How many own signals the law ``law`` records (its state's first floats): a plug-in's
    ``signals``, none for a built-in law."""
    if int(law[L_KIND]) != PLUGIN_LAW:
        return 0
    return int(law[L_SIGNALS])


def parameters(
    u_max: tuple[float, float], state_size: int, own: np.ndarray, signals: int = 0
) -> np.ndarray:
    """The ``law`` array of a plug-in: the saturation designed for [V], the size of its own
    state, how many of its first floats are signals, and its own floats."""
    head = np.array(
        (float(PLUGIN_LAW), float(u_max[0]), float(u_max[1]), float(state_size), float(signals))
    )
    return np.concatenate((head, np.asarray(own, dtype=np.float64).reshape(-1)))


def initial_state(law: np.ndarray) -> np.ndarray:
    """The outputs (NaN until the first step) and zeros of the plug-in's own state."""
    state = np.zeros(OUT_WIDTH + int(law[L_STATE_SIZE]))
    state[:OUT_WIDTH] = math.nan
    return state
