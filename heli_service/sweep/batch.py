"""A sweep's chunk in one compiled call: the scenarios side by side on numba's threads, each
reduced to its metrics in the kernel (:func:`heli_service.core.kernels.loop.closed_loop_many`),
so that only a row per scenario comes back.

A scenario runs here when ``heli run`` would run it in the kernel too: offline, the ideal
simulator (no realism that needs Python, no soft start), a compiled law, and a start the law
accepts. Its row is then the row :func:`heli_service.sweep.engine.run_scenario` gives it: the
same closed loop, the same samples, the same status and outcome, the metrics of
:mod:`heli_service.core.kernels.metrics` (the kernel's twin of core.metrics: equal but for the
sums, to 1e-12); ``tests/test_sweep_batch.py`` checks every field. Any other
scenario (an infeasible start, a plain-Python law, realism) takes the per-scenario path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_service.config import Config
from heli_service.core.kernels import layout
from heli_service.core.laws import law_of
from heli_service.core.metrics import FUNNEL_METRICS, METRIC_NAMES
from heli_service.core.model import AXES
from heli_service.schema import Status, Variant

#: how a kernel's scenario ended, as its run's status says it
_STATUS = {
    layout.LOOP_DONE: Status.COMPLETED,
    layout.LOOP_MEASUREMENT: Status.TRIPPED,
    layout.LOOP_NOT_FINITE: Status.TRIPPED,
    layout.LOOP_ABORT: Status.TRIPPED,
}


@dataclass(frozen=True)
class Scenario:
    """One scenario's arrays for the kernel, built from its config."""

    plugin: Any  #: the plug-in law (None: a built-in one): which loop runs it
    law: np.ndarray
    state: np.ndarray
    plant_model: np.ndarray
    plant: np.ndarray  #: x0: pitch, yaw [rad], rates [rad/s]
    reference: np.ndarray
    period_s: float
    substeps: int
    limits: np.ndarray  #: the driver's clamp: pitch min, max, yaw min, max [V]
    envelope: np.ndarray  #: |pitch|, |yaw| [rad]
    count: int  #: samples of the whole run
    original: np.ndarray  #: the original funnel's I at each sample [rad] (∞: no funnel)
    settle_s: float
    band_rad: float
    funnel: bool
    uses_psi: bool

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """What scenarios must share to be stacked into one call."""
        return (len(self.law), len(self.state), len(self.reference), id(self.plugin))


def fits(cfg: Config) -> bool:
    """From the config alone: the scenario would run here (its start aside), as a sweep plans
    where its chunks run."""
    from heli_service.run.offline import kernel_can_run

    params = cfg.controller_params()
    return (params.plugin is None or params.plugin.compiled) and kernel_can_run(cfg)


def prepare(cfg: Config) -> Scenario | None:
    """The kernel's arrays of the scenario ``cfg`` (offline, as ``simulate`` runs it), or None
    when it takes the per-scenario path."""
    from heli_service.core.kernels import loop
    from heli_service.core.kernels.model import model_array
    from heli_service.errors import ConfigError
    from heli_service.run import offline
    from heli_service.run.law import Controller
    from heli_service.run.loop import start_refusal
    from heli_service.run.plant import open_plant
    from heli_service.run.result import original_funnel

    params = cfg.controller_params()
    if params.plugin is not None and not params.plugin.compiled:
        return None
    from drivers.sim import SimPlant

    try:
        plant = open_plant(cfg)
    except ConfigError:
        return None  # the per-scenario path says what is wrong, as a run does
    if not isinstance(plant, SimPlant) or not offline.runs_in_kernel(
        cfg, plant, per_sample_taps=False
    ):
        return None
    reference = cfg.reference.build()
    controller = Controller(params, plant.period_s)
    first = plant.read()
    if start_refusal(controller, first.pitch, first.yaw, reference.at(0.0)) is not None:
        return None  # infeasible: no sample to run; the per-scenario path records it so
    count = round(cfg.run.duration_s * cfg.run.rate_hz)
    law = law_of(cfg.run.variant)
    lim = plant.limits
    original = (
        original_funnel(np.arange(count) * plant.period_s, cfg)
        if law.funnel
        else np.full(count, math.inf)
    )
    return Scenario(
        plugin=params.plugin,
        law=controller.law,
        state=loop.initial_state(controller.law),
        plant_model=model_array(plant.params),
        plant=np.array(plant.state, dtype=float),
        reference=reference.encoded(),
        period_s=plant.period_s,
        substeps=plant.substeps,
        limits=np.array((lim.pitch_min, lim.pitch_max, lim.yaw_min, lim.yaw_max)),
        envelope=np.array((cfg.safety.pitch_limit_rad, cfg.safety.yaw_limit_rad)),
        count=count,
        original=original,
        settle_s=cfg.run.settle_s,
        band_rad=cfg.run.settling_band_rad,
        funnel=law.funnel,
        uses_psi=cfg.run.variant is not Variant.NO_PPC,
    )


def run_many(scenarios: Sequence[Scenario], threads: int = 1) -> list[dict[str, Any]]:
    """Each scenario's row (``outcome``, ``status``, ``samples``, ``<axis>.<metric>``), from
    one kernel call per group of scenarios that share their arrays' shapes and law, on
    ``threads`` of numba's threads."""
    import numba

    from heli_service.compiled import compiled_closed_loop_many
    from heli_service.core.kernels.metrics import METRIC_SLOTS

    rows: list[dict[str, Any] | None] = [None] * len(scenarios)
    groups: dict[tuple[int, int, int, int], list[int]] = {}
    for index, scenario in enumerate(scenarios):
        groups.setdefault(scenario.shape, []).append(index)
    workers = max(1, min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    numba.set_num_threads(workers)
    for members in groups.values():
        chosen = [scenarios[i] for i in members]
        m, longest = len(chosen), max(s.count for s in chosen)
        originals = np.full((m, longest), math.inf)
        for j, s in enumerate(chosen):
            originals[j, : s.count] = s.original
        metrics = np.zeros((m, 2, METRIC_SLOTS))
        done = np.zeros(m, dtype=np.int64)
        status = np.zeros(m, dtype=np.int64)
        run = compiled_closed_loop_many(chosen[0].plugin)
        run(
            np.stack([s.law for s in chosen]),
            np.stack([s.state for s in chosen]),
            np.stack([s.plant_model for s in chosen]),
            np.stack([s.plant for s in chosen]),
            np.stack([s.reference for s in chosen]),
            np.array([s.period_s for s in chosen]),
            np.array([s.substeps for s in chosen], dtype=np.int64),
            np.stack([s.limits for s in chosen]),
            np.stack([s.envelope for s in chosen]),
            np.array([s.count for s in chosen], dtype=np.int64),
            originals,
            np.array([s.settle_s for s in chosen]),
            np.array([s.band_rad for s in chosen]),
            np.array([s.funnel for s in chosen], dtype=np.bool_),
            np.array([s.uses_psi for s in chosen], dtype=np.bool_),
            min(workers, m),
            metrics,
            done,
            status,
        )
        for j, index in enumerate(members):
            rows[index] = _row(chosen[j], metrics[j], int(done[j]), _STATUS[int(status[j])])
    return [row for row in rows if row is not None]


def _row(scenario: Scenario, metrics: np.ndarray, samples: int, status: Status) -> dict[str, Any]:
    """A scenario's row, as :func:`heli_service.sweep.engine.result_row` makes a run's."""
    from heli_service.run.result import run_outcome
    from heli_service.sweep.engine import row_of

    per_axis: dict[str, dict[str, float]] = {}
    for a, axis in enumerate(AXES):
        values = dict(zip(METRIC_NAMES, metrics[a].tolist(), strict=True))
        if not scenario.funnel:  # a law without a funnel has none of its metrics
            values = {k: v for k, v in values.items() if k not in FUNNEL_METRICS}
        per_axis[axis] = values
    return row_of(run_outcome(per_axis, status), status, samples, per_axis)
