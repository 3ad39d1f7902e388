"""Offline sim runs in the compiled closed loop give the per-sample loop's run.

The per-sample loop (forced by making :func:`heli_service.run.offline.runs_in_kernel` say
no) is the reference: every row except the timing columns equal, the same events in the
same order, the same ending, for the paper run, hostile starts with every funnel action, a
trip and an abort; and :func:`~heli_service.run.loop.simulate` is that run.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import MISMATCH_TOML

from heli_service import config
from heli_service.run import offline
from heli_service.run.loop import run_experiment, simulate
from heli_service.run.plant import open_plant
from heli_service.schema import COLUMN, WIDTH

TIMING = {COLUMN["period_s"], COLUMN["compute_s"], COLUMN["lateness_s"]}
KEEP = [i for i in range(WIDTH) if i not in TIMING]
HOSTILE = {"run.x0": [-0.7, 3.0, 0.0, 0.0]}
CASES = {
    "paper": {"run.duration_s": 3.0},
    "reanchor": {**HOSTILE, "run.duration_s": 3.0},
    "clamp": {**HOSTILE, "controller.funnel_policy": "clamp", "run.duration_s": 3.0},
    "abort": {**HOSTILE, "controller.funnel_policy": "abort"},
    "classic_clamp": {
        "run.x0": [0.8, 2.0, 0.0, 0.0],
        "run.variant": "classic_ppc",
        "controller.classic.rho0": 2.1,
        "controller.classic.decay": 8.0,
        "controller.classic.funnel_policy": "clamp",
        "run.duration_s": 3.0,
    },
    # saturates, then pitch leaves the envelope: a trip on the measurement
    "saturating": {**HOSTILE, "controller.u_max": [5.0, 5.0], "run.duration_s": 3.0},
    "substeps": {"plant.substeps": 4, "run.duration_s": 1.0, "reference.kind": "steps"},
    "infeasible": {**HOSTILE, "run.variant": "classic_ppc"},
}

#: how each case ends (the rest complete), so that every ending is covered
ENDINGS = {"abort": "tripped", "saturating": "tripped", "infeasible": "infeasible"}


def _events(result):
    # the run id differs between the two runs; everything else must not
    return [
        (e.step, e.time_s, e.kind, e.message.replace(result.info.run_id, "<id>"), dict(e.data))
        for e in result.events
    ]


@pytest.mark.parametrize("name", CASES)
def test_kernel_run_is_the_per_sample_run(name, monkeypatch):
    cfg = config.load(MISMATCH_TOML, CASES[name])
    fast = run_experiment(cfg)
    with monkeypatch.context() as patch:
        patch.setattr(offline, "runs_in_kernel", lambda *args: False)
        slow = run_experiment(cfg)
    assert fast.status == ENDINGS.get(name, "completed")
    assert (fast.status, fast.reason) == (slow.status, slow.reason)
    assert fast.samples.shape == slow.samples.shape
    np.testing.assert_array_equal(fast.samples[:, KEEP], slow.samples[:, KEEP])
    limits = fast.samples[:, [COLUMN["u_limit_pitch"], COLUMN["u_limit_yaw"]]]
    full = cfg.plant.voltage_limits()
    assert np.all(limits == (full.pitch_max, full.yaw_max))  # no soft start in simulation
    assert _events(fast) == _events(slow)
    assert fast.metrics == slow.metrics or name == "infeasible"


def _timed_blocks(result) -> int:
    """How many distinct compute times a run recorded: the kernel path writes one per block
    (its mean per sample), the per-sample loop one per sample."""
    return len(np.unique(result.samples[:, COLUMN["compute_s"]]))


def test_the_kernel_path_is_taken():
    """A 20 s paper run goes through the compiled closed loop, seen in what it records: one
    compute time per block of BLOCK_SAMPLES (the per-sample loop has one per sample; the
    speed itself is benchmarks/bench_kernel.py's)."""
    cfg = config.load(overrides={"run.duration_s": 20.0})
    result = run_experiment(cfg)
    assert result.samples.shape[0] == 20_000
    assert _timed_blocks(result) <= 20_000 // offline.BLOCK_SAMPLES
    quantized = run_experiment(cfg.model_copy(update={"plant": cfg.plant.model_copy(
        update={"realism": cfg.plant.realism.model_copy(update={"quantize": True})}
    )}))  # fmt: skip
    # realism that needs Python: the per-sample loop, a compute time per sample (hundreds of
    # distinct ones at the clock's resolution)
    assert _timed_blocks(quantized) > 10 * 20_000 // offline.BLOCK_SAMPLES


def test_simulate_is_the_offline_run():
    cfg = config.load(MISMATCH_TOML, {**HOSTILE, "run.duration_s": 1.0, "run.realtime": True})
    result = simulate(cfg)
    assert result.status == "completed" and not result.info.config.run.realtime
    direct = run_experiment(cfg.model_copy(update={"run": result.info.config.run}))
    np.testing.assert_array_equal(result.samples[:, KEEP], direct.samples[:, KEEP])


def test_a_tap_with_per_sample_rows_keeps_the_per_sample_loop():
    class SampleTap:
        def __init__(self):
            self.rows = 0

        def on_start(self, run):
            pass

        def on_block(self, rows):
            return None

        def on_event(self, event):
            pass

        def on_sample(self, row):
            self.rows += 1

        def close(self, result):
            pass

    tap = SampleTap()
    run_experiment(config.load(overrides={"run.duration_s": 0.2}), taps=[tap])
    assert tap.rows == 200


@pytest.mark.parametrize("kernel", [True, False])
def test_an_offline_run_s_period_is_the_loop_s_and_its_compute_time_its_own(kernel):
    """Offline there is no wall clock between samples: ``period_s`` is the loop's Ts (what a
    reader divides by), ``compute_s`` what a sample cost (issue 27.3); in the kernel's blocks
    and in the per-sample loop (a filtered velocity sends a run there) alike."""
    overrides = {"run.duration_s": 0.5, "run.rate_hz": 500.0}
    if not kernel:
        overrides["plant.realism.velocity"] = "filtered"
    cfg = config.load(overrides=overrides)
    assert offline.runs_in_kernel(cfg, open_plant(cfg), False) is kernel
    result = simulate(cfg)
    assert np.all(result.samples[:, COLUMN["period_s"]] == 1.0 / 500.0)
    compute = result.samples[:, COLUMN["compute_s"]]
    assert np.all(compute > 0) and np.all(compute < 1e-3)
