"""Offline sim runs inside the kernel: the whole closed loop compiled, rows in blocks.

An offline run (``run.realtime`` off) of the simulated plant with no realism that needs
Python (quantisation, filtered velocity, noise, input delay, motor lag, the mechanical stop)
runs :func:`heli_service.core.kernels.loop.closed_loop` over blocks of samples instead of one
Python iteration per sample. The rows, the events (funnel and saturation, in the order the
per-sample loop logs them) and the way a run ends are those of the per-sample loop
(tests/test_offline.py); the timing columns hold each block's mean wall time per sample.
The per-sample loop stays for real time and hardware.

:func:`heli_service.run.loop.simulate` runs a whole scenario this way without taps: the call
a sweep makes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from drivers.base import Driver
from drivers.sim import SimPlant
from heli_service.config import Config
from heli_service.core import controller
from heli_service.core.kernels.layout import ACTIONS, EVENT_WIDTH, ROW_FIELDS
from heli_service.core.model import AXES
from heli_service.schema import COLUMN

#: samples per kernel call when the config sets no block size (~1 ms of work)
BLOCK_SAMPLES = 1000


def runs_in_kernel(cfg: Config, driver: Driver, per_sample_taps: bool) -> bool:
    """An offline run of the ideal simulator with no tap that wants every sample."""
    if cfg.realtime or per_sample_taps or type(driver) is not SimPlant or driver.steps:
        return False
    if cfg.soft_start_s > 0.0:  # the ramped limits are the per-sample loop's
        return False
    return _ideal(driver.realism)


def kernel_can_run(cfg: Config) -> bool:
    """From the config alone: an offline run of ``cfg`` would run in the kernel (the simulator,
    ideal, no soft start), as a sweep plans it."""
    from heli_service.schema import PlantKind

    plant = cfg.plant
    if plant.kind is not PlantKind.SIM or cfg.soft_start_s > 0.0:
        return False
    return _ideal(plant.realism.build(plant.calibration))


def _ideal(r) -> bool:
    """No realism that needs Python (the kernel's plant is the ideal one)."""
    return not (
        r.quantize
        or r.velocity != "true"
        or r.noise_std_rad[0] > 0.0
        or r.noise_std_rad[1] > 0.0
        or r.input_delay_samples
        or r.motor_lag_s > 0.0
        or r.mechanical_stop
    )


class KernelLoop:
    """The compiled closed loop of one run: the law's and the plant's state between blocks."""

    def __init__(self, cfg: Config, plant: SimPlant, reference_code: np.ndarray) -> None:
        from heli_service.compiled import compiled_closed_loop
        from heli_service.core.kernels import loop
        from heli_service.core.kernels.model import model_array

        params = cfg.controller_params()
        self._loop = compiled_closed_loop(params.plugin)
        self.period_s = plant.period_s
        self.law = controller.law_parameters(params, self.period_s)
        self.state = loop.initial_state(self.law)
        self.plant = plant
        self.plant_model = model_array(plant.params)
        self.plant_state = np.array(plant.state, dtype=float)
        self.reference = reference_code
        lim = plant.limits
        self.limits = np.array((lim.pitch_min, lim.pitch_max, lim.yaw_min, lim.yaw_max))
        self.envelope = np.array((cfg.safety.pitch_limit_rad, cfg.safety.yaw_limit_rad))
        self.columns = np.array([COLUMN[name] for name in ROW_FIELDS], dtype=np.int64)

    def block(self, first: int, rows: np.ndarray) -> tuple[int, np.ndarray, int]:
        """Samples ``first`` … ``first + len(rows) − 1`` into ``rows``: (done, the funnel
        events as rows of step, axis, action code, Ψ, e, the kernel's LOOP_* status)."""
        count = len(rows)
        events = np.empty((2 * count, EVENT_WIDTH))
        done, n_events, status = self._loop(
            self.law,
            self.state,
            self.plant_model,
            self.plant_state,
            self.reference,
            self.period_s,
            self.plant.substeps,
            self.limits,
            self.envelope,
            first,
            count,
            rows,
            self.columns,
            events,
        )
        # no soft start offline (such a run takes the per-sample loop): the full limits
        rows[:done, COLUMN["u_limit_pitch"]] = self.limits[1]
        rows[:done, COLUMN["u_limit_yaw"]] = self.limits[3]
        plant = self.plant  # the driver's own view stays true (stats, safe, a later read)
        plant.state = tuple(self.plant_state.tolist())
        plant.steps = first + done
        if done:
            last = rows[done - 1]
            plant.applied = (float(last[COLUMN["u_pitch"]]), float(last[COLUMN["u_yaw"]]))
        return done, events[:n_events], status


def replay_events(
    rows: np.ndarray,
    funnel: np.ndarray,
    saturation_axis: Callable[[int, float, str, float, float], None],
    saturated: dict[str, bool],
    funnel_events: Callable[[int, list], None],
    first: int,
    period_s: float,
    aborted: bool = False,
) -> None:
    """Log a block's funnel events and saturation changes in per-sample order: at each step
    its funnel events, then pitch's then yaw's saturation change (``saturation_axis`` is
    SaturationWatch's per-axis check; ``saturated`` its state before the block). ``aborted``:
    the block's last row is the sample that aborted the run at 0 V, which has funnel events
    but no saturation of its own (as in the per-sample loop)."""
    from heli_service.core.controller import FunnelEvent

    by_step: dict[int, list] = {}
    for step, axis, code, psi, error in funnel.tolist():
        k = int(step)
        # the per-sample loop's clock: t = k·Ts (the simulator's, from 0)
        event = FunnelEvent(AXES[int(axis)], k * period_s, psi, error, ACTIONS[int(code)])
        by_step.setdefault(k, []).append(event)
    changes: dict[int, list[str]] = {}
    controlled = rows[:-1] if aborted else rows
    for axis in AXES:
        v, u = controlled[:, COLUMN[f"v_{axis}"]], controlled[:, COLUMN[f"u_{axis}"]]
        now = v != u
        before = np.concatenate(([saturated[axis]], now[:-1]))
        for i in np.flatnonzero(now != before).tolist():
            changes.setdefault(first + i, []).append(axis)
    for k in sorted(by_step.keys() | changes.keys()):
        if k in by_step:
            funnel_events(k, by_step[k])
        for axis in changes.get(k, ()):
            row = rows[k - first]
            saturation_axis(
                k,
                float(row[COLUMN["time_s"]]),
                axis,
                float(row[COLUMN[f"v_{axis}"]]),
                float(row[COLUMN[f"u_{axis}"]]),
            )
