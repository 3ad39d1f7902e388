"""A sweep's chunk in one compiled call (heli_service.sweep.batch) gives every scenario the row
the per-scenario path gives it (:func:`heli_service.sweep.engine.run_scenario`: the run
``heli run`` makes): the status, the outcome, the samples and every metric exactly, but for
the sums (to 1e-12), for every law and every way a run ends; and the scenarios the kernel cannot run take that path.
"""

from __future__ import annotations

import math
import sys

import pytest
from conftest import MISMATCH_TOML
from test_metrics import SUMS
from test_offline import CASES, HOSTILE

from heli_service import config
from heli_service.sweep import batch
from heli_service.sweep.engine import run_scenario

SHORT = {"run.duration_s": 3.0}
LAWS = {
    "no_ppc": {**SHORT, "run.variant": "no_ppc"},
    "classic": {**SHORT, "run.variant": "classic_ppc"},
    "lqr_i": {**SHORT, "run.variant": "lqr_i"},
    "pid_far": {**HOSTILE, **SHORT, "run.variant": "pid"},
    "mismatch": {**HOSTILE, **SHORT},  # a plant 15-50 % off the model
    "short": {"run.duration_s": 1.0},  # ends before settle_s: its settled metrics NaN
}
EVERY = {**{k: v for k, v in CASES.items() if k != "infeasible"}, **LAWS}


def _same(ours: dict, theirs: dict, case: str = "") -> None:
    """Field for field; the sums among the metrics to 1e-12 (the kernel adds them in sample
    order, numpy pairwise), every other field exactly."""
    assert list(ours) == list(theirs), case
    for key, value in theirs.items():
        if isinstance(value, float) and math.isnan(value):
            assert isinstance(ours[key], float) and math.isnan(ours[key]), (case, key)
        elif key.split(".")[-1] in SUMS:
            assert ours[key] == pytest.approx(value, rel=1e-12, abs=1e-300), (case, key)
        else:
            assert ours[key] == value, (case, key, ours[key], value)


def _config(name: str, overrides: dict):
    return config.load(MISMATCH_TOML if name == "mismatch" else None, overrides=overrides)


def test_the_compiled_chunk_gives_each_scenario_its_own_run_s_row():
    """Every case of tests/test_offline (each funnel action, a trip on the measurement, an
    abort, conventional PPC, RK4 substeps, a step reference) and the baselines, from far
    starts and on a mismatched plant, all in one call: row for row what run_scenario gives."""
    names = list(EVERY)
    cfgs = [_config(name, EVERY[name]) for name in names]
    scenarios = [batch.prepare(cfg) for cfg in cfgs]
    assert all(s is not None for s in scenarios), names
    rows = batch.run_many(scenarios, threads=2)  # type: ignore[arg-type]
    endings = set()
    for name, cfg, row in zip(names, cfgs, rows, strict=True):
        _same(row, run_scenario(cfg), name)
        endings.add(row["status"])
    assert endings == {"completed", "tripped"}


def test_a_numba_plug_in_runs_in_the_compiled_chunk_too(tmp_path, monkeypatch):
    (tmp_path / "batch_pd.py").write_text(
        "import numba\n"
        "from heli_service.plugin import PluginLaw\n\n\n"
        "@numba.njit\n"
        "def step(p, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya):\n"
        "    return 12.0 - 40.0 * (pitch - rp) - 8.0 * pitch_rate, -20.0 * (yaw - ry)\n\n\n"
        'PD = PluginLaw(name="batch_pd", doc="a PD law", step=step)\n'
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    from heli_service import plugin

    plugin.load("batch_pd:PD")
    cfgs = [
        config.load(overrides={**SHORT, "run.variant": "batch_pd", "run.x0": [0.1, y, 0, 0]})
        for y in (-1.0, 0.5)
    ]
    scenarios = [batch.prepare(cfg) for cfg in cfgs]
    rows = batch.run_many(scenarios)  # type: ignore[arg-type]
    for cfg, row in zip(cfgs, rows, strict=True):
        _same(row, run_scenario(cfg))
    sys.modules.pop("batch_pd", None)


@pytest.mark.parametrize(
    "overrides",
    [
        {**HOSTILE, "run.variant": "classic_ppc"},  # infeasible: no sample to run
        {**SHORT, "safety.soft_start_s": 0.5},  # ramped limits: the per-sample loop's
        {**SHORT, "plant.realism.noise_std_rad": [1e-4, 1e-4]},  # noise: Python's
    ],
    ids=["infeasible", "soft_start", "noise"],
)
def test_what_the_kernel_cannot_run_takes_the_per_scenario_path(overrides):
    assert batch.prepare(config.load(overrides=overrides)) is None
