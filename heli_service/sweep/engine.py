"""The one place a sweep runs a scenario: :func:`simulate` (the engine) and
:func:`run_scenario` (a scenario's row of the results table).

The engine is :func:`heli_service.run.loop.simulate`: the compiled closed loop, the very
path an offline ``heli run`` takes, so a scenario and ``heli run`` with the same settings give
the same samples. What it returns carries what :func:`result_row` and the sweep's recording
read: ``samples``, ``status``, ``metrics``, ``outcome``, and for the worst runs a
:class:`~heli_service.run.result.RunResult` whole.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from heli_service.config import Config
from heli_service.core.metrics import METRIC_NAMES
from heli_service.core.model import AXES
from heli_service.run.loop import simulate as simulate  # the engine: `heli run`'s own call
from heli_service.run.result import RunResult
from heli_service.sweep.spec import Value, scenario_config


def result_row(result: RunResult) -> dict[str, Any]:
    """A run's row (:func:`row_of`)."""
    return row_of(result.outcome, result.status, len(result.samples), result.metrics)


def row_of(
    outcome: str, status: str, samples: int, metrics: dict[str, dict[str, float]]
) -> dict[str, Any]:
    """A row of the results table: ``outcome``, ``status``, ``samples`` and
    ``<axis>.<metric>`` per axis (a per-scenario run's, or a compiled chunk's scenario)."""
    row: dict[str, Any] = {"outcome": str(outcome), "status": str(status), "samples": samples}
    for axis in AXES:
        for name in METRIC_NAMES:  # a metric the run's law has not (a funnel's): NaN here
            row[f"{axis}.{name}"] = float(metrics[axis].get(name, math.nan))
    return row


def run_scenario(cfg: Config) -> dict[str, Any]:
    """One scenario × variant (``cfg``), as its row of the results table (:func:`result_row`)."""
    return result_row(simulate(cfg))


@dataclass(frozen=True, slots=True)
class Task:
    """One scenario × variant of a sweep: the scenario's number, values and the variant."""

    scenario: int
    variant: str
    values: tuple[Value, ...]


@dataclass(frozen=True, slots=True)
class ChunkJob:
    """What a worker needs for one chunk: the base config, the varied keys, the tasks."""

    index: int
    base_data: dict[str, Any]  #: the base config's ``model_dump(mode="json")``
    keys: tuple[str, ...]
    tasks: tuple[Task, ...]
    #: numba threads the chunk's compiled call may use (1 in a pool or Dask worker, which
    #: runs beside others; every core when the sweep's own process runs the chunks)
    threads: int = 1


@dataclass(frozen=True, slots=True)
class ChunkDone:
    """A finished chunk: one row per task (in the job's order) and each task's wall time [s]."""

    index: int
    rows: list[dict[str, Any]]
    wall_s: list[float]


def run_chunk(job: ChunkJob) -> ChunkDone:
    """Run every task of ``job`` (in a worker process, local or Dask, or the sweep's own) and
    return their rows, in the job's order: the scenarios ``heli run`` would run in the kernel
    in one compiled call (:mod:`heli_service.sweep.batch`, each one's wall time its share of
    the call's by samples), the others one by one."""
    from heli_service.sweep import batch

    rows: list[dict[str, Any] | None] = [None] * len(job.tasks)
    walls = [0.0] * len(job.tasks)
    together: list[tuple[int, batch.Scenario]] = []
    for i, task in enumerate(job.tasks):
        cfg = scenario_config(job.base_data, job.keys, task.values, task.variant)
        start = time.perf_counter()
        scenario = batch.prepare(cfg)
        if scenario is not None:
            together.append((i, scenario))
            walls[i] = time.perf_counter() - start
            continue
        rows[i] = run_scenario(cfg)
        walls[i] = time.perf_counter() - start
    if together:
        start = time.perf_counter()
        made = batch.run_many([s for _, s in together], job.threads)
        wall = time.perf_counter() - start
        total = sum(s.count for _, s in together) or 1
        for (i, scenario), row in zip(together, made, strict=True):
            rows[i] = row
            walls[i] += wall * scenario.count / total
    done: list[dict[str, Any]] = []
    for task, made_row in zip(job.tasks, rows, strict=True):
        assert made_row is not None
        head: dict[str, Any] = {"scenario": task.scenario, "variant": task.variant}
        head.update(zip(job.keys, task.values, strict=True))
        done.append({**head, **made_row})
    return ChunkDone(job.index, done, walls)


def chunk_jobs(
    base_data: dict[str, Any], keys: Sequence[str], tasks: Sequence[Task], chunk_size: int
) -> list[ChunkJob]:
    """``tasks`` cut into consecutive chunks of ``chunk_size`` (the last may be shorter)."""
    return [
        ChunkJob(i // chunk_size, base_data, tuple(keys), tuple(tasks[i : i + chunk_size]))
        for i in range(0, len(tasks), chunk_size)
    ]
