"""One sample of a law for a caller in Python, and whole blocks of an offline closed loop (the
law and the ideal simulated plant) in one kernel call.

The law is called as a module global (:data:`law_step`), not passed as an argument: numba
caches a function that calls a global, and recompiles one that takes a function argument in
every new process (``../shared/notes/numba-dask.md``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from heli_service.core.kernels import builtin, plugin
from heli_service.core.kernels.jit import jit, jit_parallel
from heli_service.core.kernels.layout import (
    EVENT_WIDTH,
    L_KIND,
    LAW_ROW_SLOTS,
    LOOP_ABORT,
    LOOP_DONE,
    LOOP_MEASUREMENT,
    LOOP_NOT_FINITE,
    O_ABORT,
    O_EVENT,
    OUT_WIDTH,
    OWN_SIGNALS,
    PLUGIN_LAW,
    ROW_FIELDS,
)
from heli_service.core.kernels.metrics import axis_metrics_into
from heli_service.core.kernels.model import rk4_step
from heli_service.core.kernels.reference import reference_at

# The one sample every function below steps. A plug-in law's loop is this module's source with
# this line replaced by its own step (heli_service.compiled.plugin_loop): numba then caches it
# against the plug-in's source too. Keep it one line, spelled exactly so.
law_step = builtin.law_step


@jit
def _returned(state: np.ndarray):
    """The last step's outputs as a step called from Python returns them: ControlOutput's
    fields with no events and no abort (a tuple numba boxes in one go, ~0.4 µs less than
    ``out.tolist()`` and rebuilding it), and whether the slots hold a funnel event (then the
    caller reads them). The closed loop reads the slots instead."""
    out = state[:OUT_WIDTH]
    control = (
        out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], out[9],
        out[10], out[11], out[12], out[13], out[14], out[15], out[16], out[17], out[18],
        out[19], out[20], (), False,
    )  # fmt: skip
    return control, out[O_EVENT] != 0.0 or out[O_EVENT + 3] != 0.0


@jit
def law_sample(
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
) -> tuple:
    """:func:`law_step` for a caller in Python (Controller.step): the same sample,
    returning its outputs as :func:`_returned` does."""
    law_step(
        law, state, t, pitch, yaw, pitch_rate, yaw_rate,
        ref_pitch, ref_yaw, ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc,
    )  # fmt: skip
    return _returned(state)


@jit
def law_step_at(
    law: np.ndarray,
    state: np.ndarray,
    ref: np.ndarray,
    t: float,
    pitch: float,
    yaw: float,
    pitch_rate: float,
    yaw_rate: float,
) -> tuple:
    """:func:`law_step` at the reference encoded in ``ref`` (:func:`reference_at`) at ``t``
    [s]: the per-sample loop's one kernel call per sample. Returns :func:`law_sample`'s two
    values and that reference sample (pitch, yaw [rad], rates [rad/s], accelerations
    [rad/s²])."""
    sample = reference_at(ref, t)
    rp, ry, rpr, ryr, rpa, rya = sample
    control, event = law_sample(
        law, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya
    )
    return control, event, sample


# -- the whole closed loop: the law and the ideal simulated plant ------------------------------


@jit
def closed_loop(
    law: np.ndarray,
    state: np.ndarray,
    plant_model: np.ndarray,
    plant: np.ndarray,
    ref: np.ndarray,
    period_s: float,
    substeps: int,
    limits: np.ndarray,
    envelope: np.ndarray,
    first: int,
    count: int,
    rows: np.ndarray,
    columns: np.ndarray,
    events: np.ndarray,
) -> tuple[int, int, int]:
    """Samples ``first`` … ``first + count − 1`` of an offline run of the law on the ideal
    simulated plant (RK4, ``substeps`` per period ``period_s`` [s], zero-order hold), as the
    per-sample loop takes them: read, check the envelope, reference, law, clamp, step.

    ``plant`` is the plant's state (pitch, yaw [rad], rates [rad/s]), updated in place;
    ``limits`` the driver's clamp (pitch min, max, yaw min, max [V]); ``envelope`` the
    safety limits |pitch|, |yaw| [rad]. Row k − first of ``rows`` gets sample k in the
    columns ``columns`` gives for :data:`~.layout.ROW_FIELDS`; ``events`` (2·count, EVENT_WIDTH)
    the funnel events. Returns (samples done, events written, LOOP_* status): it stops
    before storing a sample whose measurement leaves the envelope or is not finite or whose
    control is not finite, and after storing (at 0 V) one whose funnel event asks to abort:
    the sample that reached the funnel is in the run.
    """
    out = state[:OUT_WIDTH]
    own_signals = plugin.signal_count(law)
    h = period_s / substeps
    n_events = 0
    for i in range(count):
        k = first + i
        pitch, yaw, pitch_rate, yaw_rate = plant[0], plant[1], plant[2], plant[3]
        t = k * period_s
        if (
            not (
                math.isfinite(pitch)
                and math.isfinite(yaw)
                and math.isfinite(pitch_rate)
                and math.isfinite(yaw_rate)
            )
            or abs(pitch) > envelope[0]
            or abs(yaw) > envelope[1]
        ):
            return i, n_events, LOOP_MEASUREMENT
        rp, ry, rpr, ryr, rpa, rya = reference_at(ref, t)
        law_step(law, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya)
        for axis in range(2):
            code = out[O_EVENT + 3 * axis]
            if code != 0.0:
                events[n_events, 0] = k
                events[n_events, 1] = axis
                events[n_events, 2] = code
                events[n_events, 3] = out[O_EVENT + 3 * axis + 1]
                events[n_events, 4] = out[O_EVENT + 3 * axis + 2]
                n_events += 1
        abort = out[O_ABORT] != 0.0
        if not abort and not (math.isfinite(out[0]) and math.isfinite(out[1])):
            return i, n_events, LOOP_NOT_FINITE
        if abort:  # a safe stop: the sample that reached the funnel is stored, at 0 V
            u_p, u_y = 0.0, 0.0
        else:
            u_p, u_y = out[2], out[3]
            if u_p != u_p:
                u_p = 0.0
            if u_y != u_y:
                u_y = 0.0
            u_p = min(max(u_p, limits[0]), limits[1])
            u_y = min(max(u_y, limits[2]), limits[3])
        row = rows[i]
        values = (float(k), t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, u_p, u_y)
        for c in range(len(values)):
            row[columns[c]] = values[c]
        first_law = len(values)
        for j in range(len(LAW_ROW_SLOTS)):
            row[columns[first_law + j]] = out[LAW_ROW_SLOTS[j]]
        first_own = first_law + len(LAW_ROW_SLOTS)
        for j in range(len(OWN_SIGNALS)):
            row[columns[first_own + j]] = state[OUT_WIDTH + j] if j < own_signals else math.nan
        if abort:
            return i + 1, n_events, LOOP_ABORT
        for _ in range(substeps):
            pitch, yaw, pitch_rate, yaw_rate = rk4_step(
                plant_model, pitch, yaw, pitch_rate, yaw_rate, u_p, u_y, h
            )
        plant[0], plant[1], plant[2], plant[3] = pitch, yaw, pitch_rate, yaw_rate
    return count, n_events, LOOP_DONE


# -- many scenarios at once: a sweep's chunk, reduced to its metrics in the kernel -------------

BATCH_BLOCK = 1000  #: samples per closed_loop call within a scenario (as an offline run's)
#: the columns a scenario's metrics read, in its buffer: closed_loop writes every other field
#: of ROW_FIELDS to column 0, which nothing reads (a scenario's buffer stays small)
_KEPT = (
    "time_s", "e_pitch", "e_yaw", "bound_pitch", "bound_yaw", "v_pitch", "v_yaw",
    "u_pitch", "u_yaw", "psi_pitch", "psi_yaw", "v_cross_pitch", "v_cross_yaw",
)  # fmt: skip
_BUFFER_COLUMNS = np.array(
    [1 + _KEPT.index(name) if name in _KEPT else 0 for name in ROW_FIELDS], dtype=np.int64
)
_BUFFER_WIDTH = 1 + len(_KEPT)
_T = 1 + _KEPT.index("time_s")
_E = (1 + _KEPT.index("e_pitch"), 1 + _KEPT.index("e_yaw"))
_BOUND = (1 + _KEPT.index("bound_pitch"), 1 + _KEPT.index("bound_yaw"))
_V = (1 + _KEPT.index("v_pitch"), 1 + _KEPT.index("v_yaw"))
_U = (1 + _KEPT.index("u_pitch"), 1 + _KEPT.index("u_yaw"))
_PSI = (1 + _KEPT.index("psi_pitch"), 1 + _KEPT.index("psi_yaw"))
_V_CROSS = (1 + _KEPT.index("v_cross_pitch"), 1 + _KEPT.index("v_cross_yaw"))


@jit_parallel
def closed_loop_many(
    laws: np.ndarray,
    states: np.ndarray,
    plant_models: np.ndarray,
    plants: np.ndarray,
    refs: np.ndarray,
    periods_s: np.ndarray,
    substeps: np.ndarray,
    limits: np.ndarray,
    envelopes: np.ndarray,
    counts: np.ndarray,
    originals: np.ndarray,
    settle_s: np.ndarray,
    bands_rad: np.ndarray,
    funnel: np.ndarray,
    uses_psi: np.ndarray,
    workers: int,
    metrics: np.ndarray,
    done: np.ndarray,
    status: np.ndarray,
) -> None:
    """Scenario i of each array (row i: its law, its law's initial state, its plant model and
    x0, its encoded reference, period [s], RK4 substeps, clamp [V], envelope [rad], samples)
    run as :func:`closed_loop` runs it in an offline run, on ``workers`` of numba's threads
    (each its share of the scenarios, in one buffer it reuses), and reduced in the kernel:
    ``metrics[i, axis]`` gets the axis's metrics over the samples it ran
    (:func:`~.metrics.axis_metrics_into`, against the original funnel ``originals[i]``,
    settling from ``settle_s[i]`` [s] within ``bands_rad[i]``), ``done[i]`` those samples,
    ``status[i]`` how the run ended (LOOP_*). A law without a ``funnel`` is measured as a
    run's metrics measure it: no bound, no Ψ, its funnel metrics the caller's to drop.
    Nothing of the trajectories comes back."""
    m = laws.shape[0]
    longest = 0
    for i in range(m):
        longest = max(longest, counts[i])
    for worker in prange(workers):
        rows = np.empty((longest, _BUFFER_WIDTH))
        events = np.empty((2 * BATCH_BLOCK, EVENT_WIDTH))
        funnel_events = np.zeros(2, dtype=np.int64)
        for i in range(worker, m, workers):
            count = counts[i]
            state = states[i].copy()
            plant = plants[i].copy()
            funnel_events[:] = 0
            first = 0
            ended = LOOP_DONE
            while first < count:
                block = min(BATCH_BLOCK, count - first)
                k, n_events, ended = closed_loop(
                    laws[i], state, plant_models[i], plant, refs[i], periods_s[i],
                    substeps[i], limits[i], envelopes[i], first, block,
                    rows[first : first + block], _BUFFER_COLUMNS, events,
                )  # fmt: skip
                for j in range(n_events):
                    funnel_events[int(events[j, 1])] += 1
                first += k
                if ended != LOOP_DONE:
                    break
            done[i] = first
            status[i] = ended
            ran = rows[:first]
            t = ran[:, _T].copy()
            nothing = np.full(first, math.nan)
            for axis in range(2):
                e = ran[:, _E[axis]].copy()
                v = ran[:, _V[axis]].copy()
                u = ran[:, _U[axis]].copy()
                if funnel[i]:
                    axis_metrics_into(
                        metrics[i, axis], t, e, ran[:, _BOUND[axis]].copy(), v, u,
                        funnel_events[axis], settle_s[i], originals[i, :first].copy(),
                        ran[:, _PSI[axis]].copy(), periods_s[i], bands_rad[i], uses_psi[i],
                        ran[:, _V_CROSS[axis]].copy(), True,
                    )  # fmt: skip
                else:
                    axis_metrics_into(
                        metrics[i, axis], t, e, nothing, v, u, 0, settle_s[i],
                        np.full(first, math.inf), nothing, periods_s[i], bands_rad[i], True,
                        nothing[:0], False,
                    )  # fmt: skip


# -- the arrays the kernels take, from the typed parameters (plain Python) ----------------------
def initial_state(law: np.ndarray) -> np.ndarray:
    """The ``state`` array a run of the law ``law`` starts from."""
    if int(law[L_KIND]) == PLUGIN_LAW:
        return plugin.initial_state(law)
    return builtin.initial_state(law)


def outputs_of(state: np.ndarray) -> np.ndarray:
    """The last step's outputs (:data:`~.layout.OUT_WIDTH`) as a view into ``state``."""
    return state[:OUT_WIDTH]
