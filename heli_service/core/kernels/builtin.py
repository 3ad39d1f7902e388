"""The built-in laws' one sample: the law a ``law`` array names (slot :data:`~.layout.L_KIND`),
the seed family's or a baseline's. :mod:`.loop` steps it.

The laws are called as module globals, not passed as arguments: numba caches a function that
calls a global (``../shared/notes/numba-dask.md``).
"""

from __future__ import annotations

import math

import numpy as np

from heli_service.core.kernels import lqr_i, pid, seed
from heli_service.core.kernels.jit import jit
from heli_service.core.kernels.layout import L_KIND, LQR_I_LAW, PID_LAW, SEED_LAW


@jit
def law_step(
    law: np.ndarray,
    state: np.ndarray,
    t: float,
    pitch: float,
    yaw: float,
    pitch_rate: float,
    yaw_rate: float,
    ref_pitch: float,
    ref_yaw: float,
    ref_pitch_rate: float,
    ref_yaw_rate: float,
    ref_pitch_acc: float,
    ref_yaw_acc: float,
) -> None:
    """One sample at ``t`` [s since run start] of the law ``law`` names (slot
    :data:`~.layout.L_KIND`) for the measurement (rad, rad/s) and the reference (rad, rad/s):
    its state is updated in place and its outputs written into the state's output slots."""
    kind = int(law[L_KIND])
    if kind == SEED_LAW:
        seed.step(
            law, state, t, pitch, yaw, pitch_rate, yaw_rate,
            ref_pitch, ref_yaw, ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc,
        )  # fmt: skip
    elif kind == LQR_I_LAW:
        lqr_i.step(
            law, state, t, pitch, yaw, pitch_rate, yaw_rate,
            ref_pitch, ref_yaw, ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc,
        )  # fmt: skip
    elif kind == PID_LAW:
        pid.step(
            law, state, t, pitch, yaw, pitch_rate, yaw_rate,
            ref_pitch, ref_yaw, ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc,
        )  # fmt: skip
    else:  # not a built-in law (a plug-in's array in the built-in loop): v is not finite
        state[0] = math.nan
        state[1] = math.nan


def initial_state(law: np.ndarray) -> np.ndarray:
    """The ``state`` array a run of the built-in law ``law`` starts from."""
    kind = int(law[L_KIND])
    if kind == SEED_LAW:
        return seed.initial_state(int(law[seed.L_NODES]))
    return lqr_i.initial_state() if kind == LQR_I_LAW else pid.initial_state()
