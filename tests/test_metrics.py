"""Tracking metrics: the names the module documents, against closed-form values."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from conftest import ROOT

from heli_service.core import ppc
from heli_service.core.metrics import (
    METRIC_NAMES,
    METRIC_UNITS,
    Outcome,
    axis_metrics,
    run_metrics,
    tracking_outcome,
)
from heli_service.core.model import AXES
from heli_service.run.result import run_outcome
from heli_service.schema import Status

TS = 1e-3


def one_axis(t, e, **kw):
    """axis_metrics of ``e`` with a wide funnel, no control, Ts = 1 ms unless told."""
    n = len(t)
    args = {
        "bound": np.full(n, 10.0),
        "v": np.zeros(n),
        "u": np.zeros(n),
        "funnel_events": 0,
        "settle_s": 0.0,
        "original_bound": np.full(n, 10.0),
        "psi": np.zeros(n),
        "period_s": TS,
    }
    args.update(kw)
    return axis_metrics(
        t,
        e,
        args.pop("bound"),
        args.pop("v"),
        args.pop("u"),
        args.pop("funnel_events"),
        args.pop("settle_s"),
        **args,
    )


def test_run_metrics_returns_the_documented_names_and_values():
    t = np.linspace(0.0, 2.0, 2001)
    e = np.column_stack([np.full_like(t, 0.1), np.where(t < 1.0, 0.5, 0.0)])
    bound = np.column_stack([np.full_like(t, 0.2), np.full_like(t, 0.3)])
    v = np.column_stack([np.full_like(t, 30.0), np.full_like(t, 2.0)])
    u = np.clip(v, -24.0, 24.0)
    out = run_metrics(t, e, bound, v, u, (3, 0), 1.5, original_bounds=bound, psi=0 * e, period_s=TS)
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
    # 2001 samples, each U held 1 ms (the last too): the rectangle rule, not the trapezoid
    assert pitch["energy"] == pytest.approx(24.0**2 * 2001 * TS)
    assert pitch["saturated_fraction"] == 1.0 and yaw["saturated_fraction"] == 0.0
    assert pitch["max_abs_v"] == 30.0 and pitch["max_abs_u"] == 24.0
    assert yaw["max_abs_e"] == 0.5 and yaw["max_abs_e_settled"] == 0.0
    assert yaw["violations"] == 1  # one episode outside, from the start until t = 1 s
    assert yaw["time_in_bound"] == pytest.approx(1001 / 2001)


def test_settled_metrics_are_nan_when_no_sample_is_that_late():
    t = np.linspace(0.0, 1.0, 11)
    zeros = np.zeros((11, 2))
    out = run_metrics(
        t,
        zeros + 0.1,
        zeros + 1.0,
        zeros,
        zeros,
        (0, 0),
        5.0,
        original_bounds=zeros + 1.0,
        psi=zeros,
        period_s=0.1,
    )
    assert math.isnan(out["pitch"]["max_abs_e_settled"])
    assert math.isnan(out["yaw"]["rms_e_settled"])
    # no sample that late: the integrals are empty too (NaN), not 0, and so is the outcome's
    # window: a run shorter than settle_s is unjudged, not lost (it was 'lost', judged by e(0))
    assert math.isnan(out["pitch"]["iae_settled"]) and math.isnan(out["yaw"]["itae_settled"])
    assert math.isnan(out["pitch"]["max_abs_e_final"])
    assert tracking_outcome(out) is Outcome.UNJUDGED
    out["yaw"]["max_abs_u"] = math.inf  # a non-finite signal is lost, however short the run
    assert tracking_outcome(out) is Outcome.LOST


def test_exponential_decay_against_its_closed_forms():
    """e = e0·exp(−t/τ): settling time τ ln(e0/band), ISE e0²τ/2·(1 − e^(−2T/τ)), …"""
    e0, tau, band, big_t, settle = 0.5, 0.3, 1e-3, 5.0, 2.0
    t = np.arange(0.0, big_t + TS / 2, TS)
    e = e0 * np.exp(-t / tau)
    m = one_axis(t, e, settle_s=settle, settling_band_rad=band)
    # the first sample inside the band is at most one period after the crossing
    crossing = tau * math.log(e0 / band)
    assert crossing <= m["settling_time_s"] < crossing + TS
    assert m["ise"] == pytest.approx(e0**2 * tau / 2 * (1 - math.exp(-2 * big_t / tau)), rel=1e-5)
    ise_settled = e0**2 * tau / 2 * (math.exp(-2 * settle / tau) - math.exp(-2 * big_t / tau))
    assert m["ise_settled"] == pytest.approx(ise_settled, rel=1e-5)
    # ∫ t e0 e^(−t/τ) dt = e0 τ [(s + τ) e^(−s/τ) − (T + τ) e^(−T/τ)] over [s, T]
    itae_settled = (
        e0
        * tau
        * ((settle + tau) * math.exp(-settle / tau) - (big_t + tau) * math.exp(-big_t / tau))
    )
    assert m["itae_settled"] == pytest.approx(itae_settled, rel=1e-5)
    assert m["overshoot"] == 0.0  # a monotone approach never passes zero
    # the last 5 s is the whole run here; not before settle_s: the largest |e| is at t = 2 s
    assert m["max_abs_e_final"] == pytest.approx(e0 * math.exp(-settle / tau))


def test_settling_time_is_nan_when_the_error_never_settles_and_0_when_always_inside():
    t = np.arange(0.0, 1.0, TS)
    assert math.isnan(one_axis(t, 0.01 * np.sin(20 * t))["settling_time_s"])
    assert one_axis(t, np.full_like(t, 1e-4))["settling_time_s"] == 0.0
    wide = one_axis(t, 0.01 * np.exp(-t / 0.1), settling_band_rad=0.05)
    assert wide["settling_time_s"] == 0.0  # the band is configurable


def test_overshoot_of_a_damped_oscillation():
    """e = e0 e^(−t/τ) cos(ωt) first passes zero at π/(2ω); its far-side peak is where
    tan(ωt) = −1/(ωτ), i.e. ωt* = π − atan(1/(ωτ)); the overshoot is −e(t*)."""
    e0, tau, w = -0.4, 0.5, 6.0  # starts below zero: overshoot is above it
    t = np.arange(0.0, 4.0, 1e-5)
    e = e0 * np.exp(-t / tau) * np.cos(w * t)
    peak_t = (math.pi - math.atan(1 / (w * tau))) / w
    expected = abs(e0) * math.exp(-peak_t / tau) * -math.cos(w * peak_t)
    assert one_axis(t, e, period_s=1e-5)["overshoot"] == pytest.approx(expected, rel=1e-6)
    assert one_axis(t, 0 * e, period_s=1e-5)["overshoot"] == 0.0  # e(0) = 0


def test_energy_uses_the_rectangle_rule_with_the_time_each_u_was_held():
    n, u_volts = 1000, 7.0
    t = np.arange(n) * TS
    u = np.full(n, u_volts)
    assert one_axis(t, 0 * t, u=u, v=u)["energy"] == pytest.approx(u_volts**2 * n * TS)
    # a late sample holds its predecessor's U longer: U_k² (t_(k+1) − t_k), the last Ts
    t_late = np.array([0.0, 0.001, 0.005, 0.006])
    u_late = np.array([1.0, 2.0, 3.0, 4.0])
    held = 1 * 0.001 + 4 * 0.004 + 9 * 0.001 + 16 * TS
    assert one_axis(t_late, 0 * t_late, u=u_late, v=u_late)["energy"] == pytest.approx(held)


def test_original_funnel_counts_a_breach_the_funnel_in_force_restarted_away():
    """A re-anchor at sample 2 resets the recorded bound to ∞; the original funnel holds."""
    t = np.arange(6) * 0.1
    e = np.full(6, 0.5)
    original = np.array([np.inf, 1.0, 0.4, 0.4, 0.3, 0.3])
    active = np.array([np.inf, 1.0, np.inf, 2.0, 0.9, 0.8])
    m = one_axis(t, e, bound=active, original_bound=original)
    assert m["violations"] == 1 and m["time_in_bound"] == pytest.approx(2 / 6)
    assert m["violations_active"] == 0 and m["time_in_bound_active"] == 1.0
    # two episodes: in, out, in, out
    m2 = one_axis(t, e, bound=np.array([9, 0.1, 9, 0.1, 0.1, 9.0]), original_bound=original)
    assert m2["violations_active"] == 2 and m2["time_in_bound_active"] == pytest.approx(3 / 6)


def test_a_non_finite_error_is_outside_every_funnel_and_the_run_is_lost():
    t = np.arange(4) * TS
    e = np.array([0.1, np.nan, 0.1, 0.1])
    m = one_axis(t, e)
    assert m["violations"] == 1 and m["violations_active"] == 1
    assert m["time_in_bound"] == pytest.approx(0.75)
    assert tracking_outcome({"pitch": m, "yaw": one_axis(t, 0 * e)}) is Outcome.LOST


def test_closest_approach_is_max_abs_psi_with_ppc_and_max_e_over_i_without():
    t = np.arange(4) * TS
    e = np.array([0.3, -0.2, 0.1, 0.05])
    bound = np.array([np.inf, 0.4, 0.2, 0.5])
    psi = np.array([0.1, -0.7, 0.2, 0.1])
    assert one_axis(t, e, bound=bound, psi=psi)["max_abs_psi"] == pytest.approx(0.7)
    ablation = one_axis(t, e, bound=bound, psi=psi, law_uses_psi=False)
    assert ablation["max_abs_psi"] == pytest.approx(max(0.0, 0.2 / 0.4, 0.1 / 0.2, 0.05 / 0.5))


def test_original_bound_is_the_closed_form_funnel_from_t_0():
    k_m, decay, vartheta = 0.03, 1.5, 2.0
    t = np.array([0.0, 1e-3, 0.1, 1.0, 5.0, 40.0])
    got = ppc.original_bound(t, k_m, decay, vartheta)
    assert got[0] == math.inf
    for ti, gi in zip(t[1:], got[1:], strict=True):
        omega = (1 - k_m) * math.exp(-decay * ti) + k_m
        assert gi == pytest.approx(math.sqrt(vartheta) * omega / math.sqrt(1 - omega**2))
    assert got[-1] == pytest.approx(math.sqrt(vartheta) * k_m / math.sqrt(1 - k_m**2))


def test_omega_from_bound_inverts_the_bound():
    for omega in (0.03, 0.2, 0.9, 0.999):
        assert ppc.omega_from_bound(ppc.bound_from_omega(omega, 2.0), 2.0) == pytest.approx(omega)
    assert ppc.omega_from_bound(math.inf, 2.0) == 1.0


def _axes(final_pitch: float, final_yaw: float) -> dict[str, dict[str, float]]:
    t = np.arange(10) * TS
    out = {}
    for axis, final in zip(AXES, (final_pitch, final_yaw), strict=True):
        out[axis] = one_axis(t, np.full_like(t, final))
    return out


def test_outcome_thresholds_and_statuses():
    assert tracking_outcome(_axes(5e-3, 9e-3)) is Outcome.TRACKED
    assert tracking_outcome(_axes(5e-3, 0.02)) is Outcome.DEGRADED
    assert tracking_outcome(_axes(0.06, 1e-4)) is Outcome.LOST
    tracked = _axes(1e-4, 1e-4)
    assert run_outcome(tracked, Status.COMPLETED) is Outcome.TRACKED
    assert run_outcome(tracked, None) is Outcome.TRACKED  # an unfinished recording
    for status in (Status.TRIPPED, Status.FAULT, Status.FAILED):
        assert run_outcome(tracked, status) is Outcome.LOST  # a safety trip loses the run
    assert run_outcome(tracked, "infeasible") is Outcome.INFEASIBLE  # the hook for that status


def test_the_outcome_looks_only_at_the_last_5_s():
    t = np.arange(0.0, 8.0, TS)
    e = np.where(t < 2.9, 0.5, 1e-4)  # large until 2.9 s, the window opens at 3 s
    m = one_axis(t, e, settle_s=2.0)
    assert m["max_abs_e_final"] == 1e-4
    assert tracking_outcome({"pitch": m, "yaw": m}) is Outcome.TRACKED


def test_every_metric_has_a_unit_and_the_readme_lists_each_with_it():
    assert set(METRIC_UNITS) == set(METRIC_NAMES)
    assert all(METRIC_UNITS.values())
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Metrics", 1)[1].split("\n## ", 1)[0]
    for name, unit in METRIC_UNITS.items():
        row = re.search(rf"^\| `{name}` \| ([^|]+) \|", section, re.MULTILINE)
        assert row is not None, f"README's Metrics section has no row for {name}"
        assert row.group(1).strip() == unit, name


def test_a_sample_past_the_funnel_in_force_counts_though_it_re_anchors():
    """The mismatched plant from x0 = (-0.7, 3): the law re-anchors yaw 9 times, and 4 of the
    re-anchoring samples are already past the funnel in force. Each such sample carries the
    bound it was measured against (the old funnel's, by DESIGN §2's closed form from its clock)
    and counts against it (before: it carried the new funnel's ∞ and violations_active was 0)."""
    from heli_service import config
    from heli_service.run.loop import run_experiment
    from heli_service.schema import EventKind

    cfg = config.load(ROOT / "tests/data/mismatch.toml", {"run.x0": [-0.7, 3.0, 0.0, 0.0]})
    run = run_experiment(cfg)
    law = cfg.controller_params()
    t, e, bound = run.column("time_s"), run.column("e_yaw"), run.column("bound_yaw")
    steps = [
        ev.step for ev in run.events if ev.kind is EventKind.FUNNEL and ev.data["axis"] == "yaw"
    ]
    assert len(steps) == 9 and t[steps[-1]] == pytest.approx(1.016)
    start = 0.0
    for k in steps:
        old = ppc.original_bound(np.array([t[k] - start]), law.k_m, law.decay, law.vartheta)[0]
        assert bound[k] == pytest.approx(old, rel=1e-12)  # the funnel it reached
        new = ppc.original_bound(np.array([t[k + 1] - t[k]]), law.k_m, law.decay, law.vartheta)[0]
        assert bound[k + 1] == pytest.approx(new, rel=1e-12)  # the new one, from the next sample
        start = t[k]
    past = [k for k in steps if abs(e[k]) >= bound[k]]
    assert len(past) == 4
    assert max(abs(e[k]) - bound[k] for k in past) == pytest.approx(4e-3, abs=1e-3)
    yaw = run.metrics["yaw"]
    assert yaw["violations_active"] == 4
    assert yaw["time_in_bound_active"] == pytest.approx(1 - 4 / len(t))


#: the metrics that are sums over the samples: the compiled pass adds them in sample order,
#: numpy pairwise, so they agree to rounding; every other metric agrees exactly
SUMS = frozenset(
    {"iae", "ise", "itae", "rms_e", "iae_settled", "ise_settled", "itae_settled"}
    | {"rms_e_settled", "energy"}
)


def _signals(rng, n: int, nan_at: int | None):
    t = np.arange(n) * TS
    e = 0.3 * np.exp(-t) * np.cos(7 * t) + 0.002 * rng.standard_normal(n)
    bound = 0.05 + 0.5 * np.exp(-2 * t) + 0.01 * rng.standard_normal(n)
    if n:
        bound[0] = np.inf  # a funnel start
        bound[n // 2 :: 97] = np.nan  # re-anchors' gaps
    v = 30 * rng.standard_normal(n)
    u = np.clip(v, -24, 24)
    psi = e / np.where(np.isfinite(bound), bound, 1.0)
    if nan_at is not None and nan_at < n:
        e[nan_at] = np.nan
        v[nan_at] = np.nan
    return t, e, bound, v, u, psi


@pytest.mark.parametrize("n", [0, 1, 2, 3, 57, 6000])
@pytest.mark.parametrize("nan_at", [None, 0, 40])
def test_the_compiled_metrics_equal_the_numpy_ones(n, nan_at):
    """A sweep kernel's metrics (core.kernels.metrics, one loop over the samples) against
    core.metrics.axis_metrics (numpy, vectorised: masks, pairwise sums, np.max): exactly for maxima,
    fractions, counts, settling time and overshoot, to 1e-12 for the sums; with NaN errors,
    ∞ and NaN bounds, empty and one-sample runs, settling windows that start at 0, inside and
    after the run, with and without Ψ and v's decoupling share."""

    rng = np.random.default_rng(n * 7 + (nan_at or 0))
    t, e, bound, v, u, psi = _signals(rng, n, nan_at)
    original = ppc.original_bound(t, 0.01, 1.0, 0.5) if n else np.empty(0)
    for settle_s, uses_psi, v_cross in (
        (0.0, True, None),
        (2.0, False, 0.1 * v),
        (n * TS + 1.0, True, 0.2 * v),
    ):
        args = (t, e, bound, v, u, 3, settle_s)
        kw = {
            "original_bound": original,
            "psi": psi,
            "period_s": TS,
            "settling_band_rad": 5e-3,
            "law_uses_psi": uses_psi,
            "v_cross": v_cross,
        }
        compiled, numpy = _compiled_axis_metrics(*args, **kw), axis_metrics(*args, **kw)
        assert list(compiled) == list(numpy) == list(METRIC_NAMES)
        for name in METRIC_NAMES:
            ours, theirs = compiled[name], numpy[name]
            if math.isnan(theirs):
                assert math.isnan(ours), (name, ours)
            elif name in SUMS:
                assert ours == pytest.approx(theirs, rel=1e-12, abs=1e-300), name
            else:
                assert ours == theirs, (name, ours, theirs)


def _compiled_axis_metrics(time_s, error, bound, v, u, funnel_events, settle_s, **kw):
    """core.kernels.metrics.axis_metrics_into, called as axis_metrics is."""
    from heli_service.core.kernels.metrics import METRIC_SLOTS, axis_metrics_into

    def floats(values):
        return np.ascontiguousarray(values, dtype=np.float64)

    out = np.empty(METRIC_SLOTS)
    v_cross = kw["v_cross"]
    axis_metrics_into(
        out, floats(time_s), floats(error), floats(bound), floats(v), floats(u),
        int(funnel_events), float(settle_s), floats(kw["original_bound"]), floats(kw["psi"]),
        float(kw["period_s"]), float(kw["settling_band_rad"]), bool(kw["law_uses_psi"]),
        floats(() if v_cross is None else v_cross), v_cross is not None,
    )  # fmt: skip
    return dict(zip(METRIC_NAMES, out.tolist(), strict=True))
