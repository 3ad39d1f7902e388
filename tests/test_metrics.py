"""Tracking metrics: the names the module documents, against closed-form values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heli_service.core.metrics import METRIC_NAMES, run_metrics
from heli_service.core.model import AXES


def test_run_metrics_returns_the_documented_names_and_values():
    t = np.linspace(0.0, 2.0, 2001)
    e = np.column_stack([np.full_like(t, 0.1), np.where(t < 1.0, 0.5, 0.0)])
    bound = np.column_stack([np.full_like(t, 0.2), np.full_like(t, 0.3)])
    v = np.column_stack([np.full_like(t, 30.0), np.full_like(t, 2.0)])
    u = np.clip(v, -24.0, 24.0)
    out = run_metrics(t, e, bound, v, u, (3, 0), settle_s=1.5)
    assert tuple(out) == AXES
    for axis in AXES:
        assert tuple(out[axis]) == METRIC_NAMES
    pitch, yaw = out["pitch"], out["yaw"]
    assert pitch["iae"] == pytest.approx(0.2)  # 0.1 rad for 2 s
    assert pitch["ise"] == pytest.approx(0.02)
    assert pitch["itae"] == pytest.approx(0.1 * 2.0**2 / 2)
    assert pitch["iae_settled"] == pytest.approx(0.05)  # the last 0.5 s
    assert pitch["rms_e_settled"] == pytest.approx(0.1)
    assert pitch["time_in_bound"] == 1.0 and pitch["violations"] == 0
    assert pitch["funnel_events"] == 3
    assert pitch["energy"] == pytest.approx(24.0**2 * 2.0)
    assert pitch["saturated_fraction"] == 1.0 and yaw["saturated_fraction"] == 0.0
    assert yaw["max_abs_e"] == 0.5 and yaw["max_abs_e_settled"] == 0.0
    assert yaw["violations"] == 1  # one episode outside, from the start until t = 1 s
    assert yaw["time_in_bound"] == pytest.approx(1001 / 2001)


def test_settled_metrics_are_nan_when_no_sample_is_that_late():
    t = np.linspace(0.0, 1.0, 11)
    zeros = np.zeros((11, 2))
    out = run_metrics(t, zeros + 0.1, zeros + 1.0, zeros, zeros, (0, 0), settle_s=5.0)
    assert math.isnan(out["pitch"]["max_abs_e_settled"])
    assert math.isnan(out["yaw"]["rms_e_settled"])
    assert out["pitch"]["iae_settled"] == 0.0
