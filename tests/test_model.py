"""The plant: heli_service.core.model and drivers.sim.SimPlant against an independent scipy
integration of the DESIGN §2 equations, plus the simulator's realism options.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from drivers.base import VoltageLimits
from drivers.sim import Realism, SimPlant
from heli_service.core import model
from heli_service.core.model import HeliParams
from heli_service.errors import ConfigError

PERIOD = 1e-3  #: 1 kHz
X0 = (0.2, 0.2, 0.2, 0.2)

# DESIGN §2 parameter table, typed in again (not read from HeliParams)
JP, JY, M, L = 0.0384, 0.0432, 1.3872, 0.186
KPP, KPY, KYP, KYY = 0.204, 0.0068, 0.0219, 0.072
DP, DY, G = 0.800, 0.318, 9.81


def rhs(_t: float, x: np.ndarray, vp: float, vy: float) -> np.ndarray:
    """DESIGN §2, from the Lagrangian of the 2-DOF helicopter (state θ, φ, θ̇, φ̇):

    (Jp + m l²) θ̈ = Kpp Vp + Kpy Vy − m g l cos θ − Dp θ̇ − m l² φ̇² sin θ cos θ
    (Jy + m l² cos²θ) φ̈ = Kyp Vp + Kyy Vy − Dy φ̇ + 2 m l² φ̇ θ̇ sin θ cos θ
    """
    theta, _phi, theta_dot, phi_dot = x
    sin_t, cos_t = np.sin(theta), np.cos(theta)
    ml2 = M * L**2
    torque_p = (
        KPP * vp + KPY * vy - M * G * L * cos_t - DP * theta_dot - ml2 * phi_dot**2 * sin_t * cos_t
    )
    torque_y = KYP * vp + KYY * vy - DY * phi_dot + 2.0 * ml2 * phi_dot * theta_dot * sin_t * cos_t
    theta_dd = torque_p / (JP + ml2)
    phi_dd = torque_y / (JY + ml2 * cos_t**2)
    return np.array([theta_dot, phi_dot, theta_dd, phi_dd])


def profile(k: int) -> tuple[float, float]:
    """Open-loop voltages of sample k (held for one period)."""
    t = k * PERIOD
    return 12.0 + 3.0 * math.sin(3.0 * t), 2.0 * math.cos(2.0 * t)


def test_parameters_are_the_design_table() -> None:
    p = HeliParams()
    assert (p.Jp, p.Jy, p.m, p.lcm) == (JP, JY, M, L)
    assert (p.Kpp, p.Kpy, p.Kyp, p.Kyy) == (KPP, KPY, KYP, KYY)
    assert (p.Dp, p.Dy, p.g) == (DP, DY, G)


@settings(max_examples=300, deadline=None)
@given(
    theta=st.floats(-1.5, 1.5),
    theta_dot=st.floats(-10.0, 10.0),
    phi_dot=st.floats(-10.0, 10.0),
    vp=st.floats(-24.0, 24.0),
    vy=st.floats(-24.0, 24.0),
)
def test_accelerations_match_independent_equations(
    theta: float, theta_dot: float, phi_dot: float, vp: float, vy: float
) -> None:
    ref = rhs(0.0, np.array([theta, 0.0, theta_dot, phi_dot]), vp, vy)
    got = model.derivative(HeliParams(), (theta, 0.7, theta_dot, phi_dot), vp, vy)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_open_loop_profile_matches_scipy() -> None:
    """SimPlant (RK4, ZOH at 1 kHz, ideal) vs DOP853 per ZOH interval over 3 s."""
    n = 3000
    plant = SimPlant(HeliParams(), X0, PERIOD)
    x = np.array(X0, dtype=float)
    worst = 0.0
    for k in range(n):
        vp, vy = profile(k)
        assert plant.write(vp, vy) == (vp, vy)  # inside the ±24 V default limits
        t0 = k * PERIOD
        sol = solve_ivp(
            rhs,
            (t0, t0 + PERIOD),
            x,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
            args=(vp, vy),
        )
        assert sol.success
        x = sol.y[:, -1]
        m = plant.read()
        assert m.time_s == pytest.approx(t0 + PERIOD, abs=1e-12)
        got = np.array([m.pitch, m.yaw, m.pitch_rate, m.yaw_rate])
        worst = max(worst, float(np.max(np.abs(got - x))))
    assert worst < 1e-8, worst
    # the profile actually moved the helicopter (not a trivial agreement)
    assert abs(x[0] - X0[0]) > 0.05 and abs(x[1] - X0[1]) > 0.5


def test_hover_voltage() -> None:
    p = HeliParams()
    v = model.hover_voltage(p)
    assert v == pytest.approx(M * G * L / KPP, rel=1e-15)
    assert v == pytest.approx(12.4, abs=0.05)


def test_hover_holds_pitch_at_rest() -> None:
    """At θ = 0, zero rates, Vp = hover, Vy = 0: no pitch acceleration.

    The yaw axis is not at rest: the pitch motor's cross torque Kyp·Vp turns the body, so
    φ̈ = Kyp Vp / (Jy + m l²) ≠ 0 unless the yaw motor cancels it.
    """
    p = HeliParams()
    v = model.hover_voltage(p)
    acc_p, acc_y = model.accelerations(p, 0.0, 0.0, 0.0, v, 0.0)
    assert acc_p == pytest.approx(0.0, abs=1e-12)
    assert acc_y == pytest.approx(KYP * v / (JY + M * L**2), rel=1e-12)
    np.testing.assert_allclose(
        model.derivative(p, (0.0, 1.3, 0.0, 0.0), v, 0.0)[:3], (0.0, 0.0, 0.0), atol=1e-12
    )


def test_full_equilibrium_at_level_with_yaw_compensation() -> None:
    """Solving Kpp Vp + Kpy Vy = m g l, Kyp Vp + Kyy Vy = 0 gives both accelerations zero."""
    p = HeliParams()
    vp, vy = np.linalg.solve([[KPP, KPY], [KYP, KYY]], [M * G * L, 0.0])
    acc = model.accelerations(p, 0.0, 0.0, 0.0, float(vp), float(vy))
    np.testing.assert_allclose(acc, (0.0, 0.0), atol=1e-12)
    plant = SimPlant(p, (0.0, 0.5, 0.0, 0.0), PERIOD)
    for _ in range(500):
        plant.write(float(vp), float(vy))
    np.testing.assert_allclose(plant.state, (0.0, 0.5, 0.0, 0.0), atol=1e-12)


def test_rk4_step_converges_at_fourth_order() -> None:
    p = HeliParams()
    dt = 0.02
    exact = solve_ivp(
        rhs, (0.0, dt), np.array(X0), method="DOP853", rtol=1e-13, atol=1e-14, args=(13.0, -4.0)
    ).y[:, -1]
    err1 = np.max(np.abs(np.array(model.rk4_step(p, X0, 13.0, -4.0, dt)) - exact))
    x = X0
    for _ in range(2):
        x = model.rk4_step(p, x, 13.0, -4.0, dt / 2)
    err2 = np.max(np.abs(np.array(x) - exact))
    # local error O(dt^5): two half steps are ~2^4 = 16 times more accurate
    assert 8.0 < err1 / err2 < 32.0


# ---------------------------------------------------------------------------------------------
# SimPlant realism
# ---------------------------------------------------------------------------------------------


def _run(plant: SimPlant, n: int, voltages=profile) -> list:
    out = []
    for k in range(n):
        plant.write(*voltages(k))
        out.append(plant.read())
    return out


def test_quantized_angles_are_whole_counts() -> None:
    lsb_p, lsb_y = 2.0 * math.pi / 4096, 2.0 * math.pi / 8192
    plant = SimPlant(HeliParams(), X0, PERIOD, realism=Realism(quantize=True))
    truth = SimPlant(HeliParams(), X0, PERIOD)
    distinct_p, distinct_y = set(), set()
    for k in range(1000):
        v = profile(k)
        plant.write(*v)
        truth.write(*v)
        m, t = plant.read(), truth.read()
        counts_p, counts_y = m.pitch / lsb_p, m.yaw / lsb_y
        assert abs(counts_p - round(counts_p)) < 1e-9
        assert abs(counts_y - round(counts_y)) < 1e-9
        assert abs(m.pitch - t.pitch) <= 0.5 * lsb_p + 1e-15
        assert abs(m.yaw - t.yaw) <= 0.5 * lsb_y + 1e-15
        assert (m.pitch_rate, m.yaw_rate) == (t.pitch_rate, t.yaw_rate)  # "true" velocity
        distinct_p.add(round(counts_p))
        distinct_y.add(round(counts_y))
    assert len(distinct_p) > 10 and len(distinct_y) > 10
    # quantisation is on the measurement only
    assert plant.state == truth.state


@pytest.mark.parametrize("delay", [1, 3, 7])
def test_input_delay_is_exactly_n_samples(delay: int) -> None:
    n = 300
    delayed = SimPlant(HeliParams(), X0, PERIOD, realism=Realism(input_delay_samples=delay))
    shifted = SimPlant(HeliParams(), X0, PERIOD)  # fed the same voltages N samples later
    undelayed = SimPlant(HeliParams(), X0, PERIOD)  # fed the same voltages at once
    for k in range(n):
        v = profile(k)
        assert delayed.write(*v) == v  # write reports what was commanded (after clamping)
        assert delayed.applied == v
        shifted.write(*(profile(k - delay) if k >= delay else (0.0, 0.0)))
        undelayed.write(*v)
        assert delayed.state == shifted.state, k  # bit for bit
    assert np.max(np.abs(np.subtract(delayed.state, undelayed.state))) > 1e-4


def test_no_delay_is_identical_to_default() -> None:
    a = SimPlant(HeliParams(), X0, PERIOD, realism=Realism(input_delay_samples=0))
    b = SimPlant(HeliParams(), X0, PERIOD)
    ref = np.array(X0)
    vp, vy = profile(0)
    a.write(vp, vy)
    b.write(vp, vy)
    assert a.state == b.state
    assert a.state == model.rk4_step(HeliParams(), tuple(ref), vp, vy, PERIOD)


def test_voltages_are_clamped_to_limits() -> None:
    limits = VoltageLimits(-24.0, 24.0, -15.0, 15.0)
    plant = SimPlant(HeliParams(), X0, PERIOD, limits=limits)
    reference = SimPlant(HeliParams(), X0, PERIOD, limits=limits)
    cases = [
        ((30.0, 20.0), (24.0, 15.0)),
        ((-30.0, -20.0), (-24.0, -15.0)),
        ((10.0, -16.0), (10.0, -15.0)),
        ((24.0, 15.0), (24.0, 15.0)),
        ((-1e9, 14.99), (-24.0, 14.99)),
        ((math.inf, -math.inf), (24.0, -15.0)),
    ]
    for commanded, clamped in cases:
        assert plant.write(*commanded) == clamped
        assert plant.applied == clamped
        reference.write(*clamped)
        assert plant.state == reference.state


def test_nan_voltage_becomes_zero() -> None:
    plant = SimPlant(HeliParams(), X0, PERIOD)
    reference = SimPlant(HeliParams(), X0, PERIOD)
    for commanded, expected in [
        ((math.nan, 5.0), (0.0, 5.0)),
        ((7.0, math.nan), (7.0, 0.0)),
        ((math.nan, math.nan), (0.0, 0.0)),
    ]:
        assert plant.write(*commanded) == expected
        reference.write(*expected)
        assert plant.state == reference.state
        assert all(math.isfinite(v) for v in plant.state)


def test_seeded_noise_is_deterministic() -> None:
    std = (1e-3, 2e-3)

    def make(seed: int) -> SimPlant:
        return SimPlant(HeliParams(), X0, PERIOD, realism=Realism(noise_std_rad=std), seed=seed)

    a, b, c = make(7), make(7), make(8)
    truth = SimPlant(HeliParams(), X0, PERIOD)
    ra, rb, rc = _run(a, 2000), _run(b, 2000), _run(c, 2000)
    rt = _run(truth, 2000)
    assert ra == rb
    assert ra != rc
    # noise is on the measured angles only, with the configured standard deviation
    assert a.state == truth.state == c.state
    dp = np.array([m.pitch - t.pitch for m, t in zip(ra, rt, strict=True)])
    dy = np.array([m.yaw - t.yaw for m, t in zip(ra, rt, strict=True)])
    assert np.std(dp) == pytest.approx(std[0], rel=0.1)
    assert np.std(dy) == pytest.approx(std[1], rel=0.1)
    assert abs(np.mean(dp)) < 3 * std[0] / math.sqrt(2000) * 2
    assert [(m.pitch_rate, m.yaw_rate) for m in ra] == [(t.pitch_rate, t.yaw_rate) for t in rt]


def test_mechanical_stop_holds_the_body_at_rest_and_leaves_flight_alone() -> None:
    rest = math.radians(-40.5)  # the rig's rest stop, typed in again
    stopped = SimPlant(
        HeliParams(), (rest, 0.0, 0.0, 0.0), PERIOD, realism=Realism(mechanical_stop=True)
    )
    falling = SimPlant(HeliParams(), (rest, 0.0, 0.0, 0.0), PERIOD)
    for _ in range(500):  # 0 V: gravity pulls the nose down onto the stop
        stopped.write(0.0, 0.0)
        falling.write(0.0, 0.0)
    assert stopped.state[0] == rest and stopped.state[2] == 0.0
    assert falling.state[0] < rest - 0.1  # without the stop it falls through
    # lifting off with 20 V on pitch: above the stop the two plants are the same plant
    lifted = SimPlant(
        HeliParams(), (rest, 0.0, 0.0, 0.0), PERIOD, realism=Realism(mechanical_stop=True)
    )
    free = SimPlant(HeliParams(), (rest, 0.0, 0.0, 0.0), PERIOD)
    for _ in range(1000):
        lifted.write(20.0, 0.0)
        free.write(20.0, 0.0)
    assert free.state[0] > rest + 0.5
    np.testing.assert_allclose(lifted.state, free.state, rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="below the mechanical stop"):
        SimPlant(
            HeliParams(),
            (rest - 0.01, 0.0, 0.0, 0.0),
            PERIOD,
            realism=Realism(mechanical_stop=True),
        )
