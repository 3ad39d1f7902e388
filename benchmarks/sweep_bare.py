"""The compiled limit of a sweep (issue 26.5), as a process of its own: the scenarios of
``bench_sweep``'s grid, each the law's closed loop on the simulated plant
(:func:`heli_service.core.kernels.loop.closed_loop`, the kernel a scenario of ``heli sweep``
runs), all in one numba call with ``prange`` over the scenarios, and nothing else: no config
per scenario, no metrics, no results table, no files. ``bench_sweep`` times this whole process
beside a whole ``heli sweep`` of the same grid.

    .venv/bin/python benchmarks/sweep_bare.py --variant ppc --scenarios 256 --duration 20

Prints one JSON line: scenario-samples, the kernel's own wall time [s].
"""

from __future__ import annotations

import argparse
import json
import time

import numba
import numpy as np

from heli_service.compiled import compiled_closed_loop
from heli_service.core.kernels import layout, loop
from heli_service.core.kernels.loop import closed_loop
from heli_service.core.kernels.model import KYY, MASS, model_array

#: bench_sweep's grid: (key, low, high), drawn as ``heli sweep --random N --seed 0`` draws them
GRID = (("x0.yaw", -2.0, 2.0), ("plant.scale.m", 0.8, 1.2), ("plant.scale.Kyy", 0.8, 1.2))
BLOCK = 1000  #: samples per closed_loop call, as an offline run's blocks


@numba.njit(parallel=True, cache=True)
def every_scenario(law, state0, models, plants, ref, period_s, substeps, limits, envelope, count):
    """Run scenario i of ``models`` (its plant) and ``plants`` (its x0) for ``count`` samples
    from the law's state ``state0``, every i in parallel; the samples each ran (a run that
    left the envelope stops)."""
    n = models.shape[0]
    width = len(layout.ROW_FIELDS)
    done = np.zeros(n, dtype=np.int64)
    columns = np.arange(width, dtype=np.int64)
    for i in numba.prange(n):
        state = state0.copy()
        rows = np.empty((BLOCK, width))
        events = np.empty((2 * BLOCK, layout.EVENT_WIDTH))
        first = 0
        while first < count:
            block = min(BLOCK, count - first)
            k, _, status = closed_loop(
                law, state, models[i], plants[i], ref, period_s, substeps, limits, envelope,
                first, block, rows, columns, events,
            )  # fmt: skip
            first += k
            if status != layout.LOOP_DONE:
                break
        done[i] = first
    return done


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--variant", default="ppc")
    parser.add_argument("--scenarios", type=int, default=32)
    parser.add_argument("--duration", type=float, default=5.0)
    args = parser.parse_args()

    from heli_service import config
    from heli_service.core.controller import law_parameters
    from heli_service.run.plant import open_plant
    from heli_service.sweep.spec import parse_vary, scenario_values

    cfg = config.load(overrides={"run.variant": args.variant})
    period_s = 1.0 / cfg.run.rate_hz
    law = law_parameters(cfg.controller_params(), period_s)
    varies = [parse_vary(f"{key}={low:g}:{high:g}", cfg) for key, low, high in GRID]
    draws = np.array(scenario_values(varies, args.scenarios, seed=0), dtype=float)
    plant = open_plant(cfg)
    nominal = model_array(plant.params)
    models = np.tile(nominal, (args.scenarios, 1))
    models[:, MASS] *= draws[:, 1]
    models[:, KYY] *= draws[:, 2]
    plants = np.tile(np.array(cfg.run.x0, dtype=float), (args.scenarios, 1))
    plants[:, 1] = draws[:, 0]
    lim = plant.limits
    limits = np.array((lim.pitch_min, lim.pitch_max, lim.yaw_min, lim.yaw_max))
    envelope = np.array((cfg.safety.pitch_limit_rad, cfg.safety.yaw_limit_rad))
    ref = cfg.reference.build().encoded()
    count = round(args.duration * cfg.run.rate_hz)
    state0 = loop.initial_state(law)
    compiled_closed_loop()  # loaded from the cache, as heli sweep's workers load it
    args_of = (law, state0, models, plants, ref, period_s, plant.substeps, limits, envelope)
    every_scenario(*args_of[:2], models[:1], plants[:1], *args_of[4:], 2)
    started = time.perf_counter()
    done = every_scenario(*args_of, count)
    kernel_s = time.perf_counter() - started
    print(json.dumps({"scenario_samples": int(done.sum()), "kernel_s": kernel_s}))


if __name__ == "__main__":
    main()
