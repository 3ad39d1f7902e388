"""Prescribed-performance functions (heli_service.core.ppc) and the references' smooth steps.

Checked against independent computations: central finite differences, closed-form values
and properties from DESIGN §2 (checked by hypothesis).
"""

from __future__ import annotations

import itertools
import math
import random

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from heli_service.core import ppc
from heli_service.core.reference import Sine, Steps, smoothstep

H = 1e-6  #: central-difference step
REL = 1e-6  #: relative tolerance of a finite-difference check
EPS = 2.220446049250313e-16

K_M = 0.03  #: seed value of k_m
DECAY = 1.5  #: seed value of λ [1/s]
VARTHETA = 2.0  #: seed value of ϑ [rad²]


def central(f, x: float, h: float = H) -> float:
    """Central difference (f(x+h) − f(x−h)) / 2h."""
    return (f(x + h) - f(x - h)) / (2.0 * h)


def assert_fd(fd: float, exact: float, f_scale: float, h: float = H) -> None:
    """|fd − exact| ≤ REL·|exact| plus a round-off floor of the difference quotient.

    The floor, 50·eps·|f|/h, is what cancellation in f(x+h) − f(x−h) can cost; it only
    matters where the derivative is tiny compared with the function.
    """
    tol = REL * abs(exact) + 50.0 * EPS * max(abs(f_scale), 1e-300) / h
    assert abs(fd - exact) <= tol, f"fd={fd!r} exact={exact!r} tol={tol!r}"


# ---------------------------------------------------------------------------------------------
# Finite differences
# ---------------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    t=st.floats(0.0, 10.0),
    k_m=st.floats(0.01, 0.9),
    decay=st.floats(0.1, 5.0),
)
def test_scale_derivative_matches_finite_difference(t: float, k_m: float, decay: float) -> None:
    phi, phi_dot = ppc.scale(t, k_m, decay)
    fd = central(lambda s: ppc.scale(s, k_m, decay)[0], t)
    assert_fd(fd, phi_dot, phi)


@pytest.mark.parametrize("k_m, decay", [(K_M, DECAY), (0.1, 0.5), (0.5, 4.0)])
def test_scale_derivative_on_a_grid(k_m: float, decay: float) -> None:
    for i in range(101):
        t = 0.05 * i
        phi, phi_dot = ppc.scale(t, k_m, decay)
        fd = central(lambda s: ppc.scale(s, k_m, decay)[0], t)
        assert_fd(fd, phi_dot, phi)


@settings(max_examples=200, deadline=None)
@given(e=st.floats(-10.0, 10.0), vartheta=st.floats(1e-3, 100.0))
def test_normalise_derivative_matches_finite_difference(e: float, vartheta: float) -> None:
    # dξ/de = ϑ / (e² + ϑ)^(3/2), written out here independently of the module.
    exact = vartheta / (e * e + vartheta) ** 1.5
    fd = central(lambda x: ppc.normalise(x, vartheta), e)
    assert_fd(fd, exact, ppc.normalise(e, vartheta))


@settings(max_examples=200, deadline=None)
@given(
    e=st.floats(-3.0, 3.0),
    t=st.floats(0.0, 4.0),
    vartheta=st.floats(0.05, 20.0),
)
def test_rho1_rho2_are_partial_derivatives_of_eta(e: float, t: float, vartheta: float) -> None:
    """ρ1 = ∂η/∂e at fixed t and ρ2 = ∂η/∂t at fixed e (finite differences in each)."""
    phi, phi_dot = ppc.scale(t, K_M, DECAY)
    tr = ppc.transform(e, phi, phi_dot, vartheta)
    assume(abs(tr.psi) < 0.95)

    def eta_e(x: float) -> float:
        return ppc.transform(x, phi, phi_dot, vartheta).eta

    def eta_t(s: float) -> float:
        p, pd = ppc.scale(s, K_M, DECAY)
        return ppc.transform(e, p, pd, vartheta).eta

    assert_fd(central(eta_e, e), tr.rho1, tr.eta)
    assert_fd(central(eta_t, t), tr.rho2, tr.eta)


def _error(t: float) -> tuple[float, float]:
    """The test trajectory e(t) = 0.3 sin(2t) + 0.1 and ė(t)."""
    return 0.3 * math.sin(2.0 * t) + 0.1, 0.6 * math.cos(2.0 * t)


@pytest.mark.parametrize(
    "k_m, decay, vartheta",
    [(K_M, DECAY, VARTHETA), (K_M, DECAY, 0.5), (0.2, 0.8, 0.05), (0.5, 3.0, 10.0)],
)
def test_eta_dot_identity_along_a_trajectory(k_m: float, decay: float, vartheta: float) -> None:
    """η̇ = ρ1 ė + ρ2 along e(t), with η(t) = transform(e(t), φ(t), …).η differentiated in t."""

    def eta(t: float) -> float:
        e, _ = _error(t)
        phi, phi_dot = ppc.scale(t, k_m, decay)
        return ppc.transform(e, phi, phi_dot, vartheta).eta

    checked = 0
    for i in range(401):
        t = 0.01 * i
        e, e_dot = _error(t)
        phi, phi_dot = ppc.scale(t, k_m, decay)
        tr = ppc.transform(e, phi, phi_dot, vartheta)
        if abs(tr.psi) >= 0.98:  # the funnel edge (where η blows up) is not this test's point
            continue
        assert_fd(central(eta, t), tr.rho1 * e_dot + tr.rho2, tr.eta)
        checked += 1
    assert checked >= 50


@settings(max_examples=200, deadline=None)
@given(omega=st.floats(0.0, 0.99), vartheta=st.floats(1e-3, 100.0))
def test_bound_derivative_in_omega(omega: float, vartheta: float) -> None:
    """dI/dω = √ϑ (1 − ω²)^(−3/2) (the seed's eq. 22)."""
    exact = math.sqrt(vartheta) * (1.0 - omega * omega) ** -1.5
    fd = central(lambda w: ppc.bound_from_omega(w, vartheta), omega)
    assert_fd(fd, exact, ppc.bound_from_omega(omega, vartheta))


# ---------------------------------------------------------------------------------------------
# Closed-form values
# ---------------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(k_m=st.floats(1e-4, 0.999), decay=st.floats(0.01, 10.0))
def test_scale_starts_at_one(k_m: float, decay: float) -> None:
    phi, phi_dot = ppc.scale(0.0, k_m, decay)
    assert phi == 1.0  # exactly: the funnel is infinitely wide at its start
    assert phi_dot == pytest.approx(decay * (1.0 - k_m), rel=1e-14)


@pytest.mark.parametrize("k_m, decay", [(K_M, DECAY), (0.1, 0.5), (0.7, 2.0)])
def test_scale_tends_to_inverse_k_m(k_m: float, decay: float) -> None:
    phi, phi_dot = ppc.scale(60.0 / decay, k_m, decay)  # e^(−60) ≈ 1e−26
    assert phi == pytest.approx(1.0 / k_m, rel=1e-14)
    assert 0.0 <= phi_dot < 1e-20
    # monotone non-decreasing in between (it saturates at 1/k_m in floating point)
    phis = [ppc.scale(0.1 * i, k_m, decay)[0] for i in range(200)]
    assert all(b >= a for a, b in zip(phis, phis[1:], strict=False))
    assert phis[0] == 1.0 and phis[-1] > phis[1] > phis[0]


def test_scale_seed_values() -> None:
    # φ(1) = 1/(0.97 e^(−1.5) + 0.03) with the seed's k_m, λ
    expected = 1.0 / (0.97 * math.exp(-1.5) + 0.03)
    assert ppc.scale(1.0, K_M, DECAY)[0] == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize("vartheta", [1e-3, 2.0, 100.0])
def test_bound_from_omega_closed_form(vartheta: float) -> None:
    assert ppc.bound_from_omega(1.0, vartheta) == math.inf
    assert ppc.bound_from_omega(1.0 + 1e-12, vartheta) == math.inf
    assert ppc.bound_from_omega(0.0, vartheta) == 0.0
    # ω = 0.6: √(1 − 0.36) = 0.8
    assert ppc.bound_from_omega(0.6, vartheta) == pytest.approx(
        math.sqrt(vartheta) * 0.75, rel=1e-14
    )


@settings(max_examples=100, deadline=None)
@given(
    k_m=st.floats(1e-4, 0.999),
    decay=st.floats(0.01, 10.0),
    vartheta=st.floats(1e-3, 100.0),
)
def test_bound_is_infinite_at_start(k_m: float, decay: float, vartheta: float) -> None:
    assert ppc.bound(0.0, k_m, decay, vartheta) == math.inf


def test_bound_seed_final_width() -> None:
    # t → ∞: ω → k_m, I → √ϑ k_m / √(1 − k_m²) ≈ 0.0425 rad for the seed
    expected = math.sqrt(VARTHETA) * K_M / math.sqrt(1.0 - K_M * K_M)
    assert ppc.bound(100.0, K_M, DECAY, VARTHETA) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(0.04245, abs=1e-5)


def test_transform_at_zero_error() -> None:
    tr = ppc.transform(0.0, 5.0, 0.7, VARTHETA)
    assert tr.xi == 0.0 and tr.psi == 0.0 and tr.eta == 0.0 and tr.rho2 == 0.0
    # ρ1(0) = φ ϑ / ϑ^(3/2) = φ / √ϑ
    assert tr.rho1 == pytest.approx(5.0 / math.sqrt(VARTHETA), rel=1e-14)


# ---------------------------------------------------------------------------------------------
# Properties (hypothesis)
# ---------------------------------------------------------------------------------------------

errors = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
varthetas = st.floats(1e-3, 100.0, allow_nan=False, allow_infinity=False)
phis = st.floats(1.0, 1.0 / K_M, allow_nan=False, allow_infinity=False)


@settings(max_examples=500, deadline=None)
@given(e=errors, vartheta=varthetas)
def test_xi_is_inside_open_unit_interval(e: float, vartheta: float) -> None:
    xi = ppc.normalise(e, vartheta)
    assert -1.0 < xi < 1.0
    assert ppc.transform(e, 1.0, 0.0, vartheta).xi == xi
    assert math.copysign(1.0, xi) == math.copysign(1.0, e) or e == 0.0


@settings(max_examples=500, deadline=None)
@given(e=errors, vartheta=varthetas, phi=phis)
def test_inside_bound_iff_psi_below_one(e: float, vartheta: float, phi: float) -> None:
    """|e| < I(ω) ⇔ |Ψ| < 1 with ω = 1/φ, Ψ = φ ξ."""
    psi = ppc.transform(e, phi, 0.0, vartheta).psi
    assert psi == phi * ppc.normalise(e, vartheta)
    assume(abs(abs(psi) - 1.0) >= 1e-9)
    bound = ppc.bound_from_omega(1.0 / phi, vartheta)
    assert (abs(e) < bound) == (abs(psi) < 1.0)


@settings(max_examples=500, deadline=None)
@given(e=errors, vartheta=varthetas, phi=phis, phi_dot=st.floats(0.0, 10.0))
def test_rho1_positive_inside_funnel(e: float, vartheta: float, phi: float, phi_dot: float) -> None:
    tr = ppc.transform(e, phi, phi_dot, vartheta)
    assume(abs(tr.psi) < 1.0)
    assert tr.rho1 > 0.0
    assert math.isfinite(tr.rho1) and math.isfinite(tr.rho2) and math.isfinite(tr.eta)
    # η has the sign of e, ρ2 the sign of e·φ̇
    assert tr.eta * e >= 0.0
    assert tr.rho2 * e >= 0.0


@settings(max_examples=500, deadline=None)
@given(e=errors, vartheta=varthetas, k_m=st.floats(1e-3, 0.99), decay=st.floats(0.01, 10.0))
def test_global_property_psi_inside_at_start(
    e: float, vartheta: float, k_m: float, decay: float
) -> None:
    """|Ψ(0)| < 1 for any e: with φ(0) = 1 every initial error is inside the funnel."""
    phi, phi_dot = ppc.scale(0.0, k_m, decay)
    tr = ppc.transform(e, phi, phi_dot, vartheta)
    assert abs(tr.psi) < 1.0
    assert math.isfinite(tr.eta) and tr.rho1 > 0.0


# ---------------------------------------------------------------------------------------------
# References: the smooth step and the analytic derivatives of Steps and Sine
# ---------------------------------------------------------------------------------------------


def test_smoothstep_end_conditions() -> None:
    assert smoothstep(0.0) == (0.0, 0.0, 0.0)
    assert smoothstep(1.0) == (1.0, 0.0, 0.0)
    assert smoothstep(-0.5) == (0.0, 0.0, 0.0)
    assert smoothstep(1.5) == (1.0, 0.0, 0.0)
    s, ds, dds = smoothstep(0.5)
    assert (s, ds, dds) == pytest.approx((0.5, 1.875, 0.0), abs=1e-15)
    # C² at both ends: the interior formulas tend to the outside values
    for u in (1e-9, 1.0 - 1e-9):
        inside = smoothstep(u)
        outside = smoothstep(0.0 if u < 0.5 else 1.0)
        assert inside == pytest.approx(outside, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(u=st.floats(0.01, 0.99))
def test_smoothstep_derivatives(u: float) -> None:
    s, ds, dds = smoothstep(u)
    assert_fd(central(lambda x: smoothstep(x)[0], u), ds, s)
    assert_fd(central(lambda x: smoothstep(x)[1], u), dds, ds)


STEPS = [
    Steps(),
    Steps(
        times_s=(0.5, 1.0, 3.0),
        pitch=(0.3, -0.2, 0.1),
        yaw=(-0.5, 0.4, 1.0),
        transition_s=1.5,  # overlapping moves
        initial_pitch=0.05,
        initial_yaw=-0.1,
    ),
]


def _breakpoints(ref: Steps) -> list[float]:
    return [b for start in ref.times_s for b in (start, start + ref.transition_s)]


def _check_reference_derivatives(ref, t: float) -> None:
    r = ref.at(t)
    for pos, rate, acc in (("pitch", "pitch_rate", "pitch_acc"), ("yaw", "yaw_rate", "yaw_acc")):
        fd_rate = central(lambda s, name=pos: getattr(ref.at(s), name), t)
        fd_acc = central(lambda s, name=rate: getattr(ref.at(s), name), t)
        assert_fd(fd_rate, getattr(r, rate), getattr(r, pos))
        assert_fd(fd_acc, getattr(r, acc), getattr(r, rate))


@pytest.mark.parametrize("ref", STEPS, ids=["default", "overlapping"])
def test_steps_derivatives_match_finite_differences(ref: Steps) -> None:
    breaks = _breakpoints(ref)
    checked = 0
    for i in range(601):
        t = -0.5 + 0.01 * i + 0.003  # offset keeps grid points off the breakpoints
        # the third derivative jumps at a breakpoint, where a central difference of the
        # (C¹-only) velocity is first-order accurate; keep clear of them by 1e-4 s
        if min(abs(t - b) for b in breaks) < 1e-4:
            continue
        _check_reference_derivatives(ref, t)
        checked += 1
    assert checked > 500


@pytest.mark.parametrize("ref", STEPS, ids=["default", "overlapping"])
def test_steps_continuity_and_targets(ref: Steps) -> None:
    for b in _breakpoints(ref):
        left, right = ref.at(b - 1e-9), ref.at(b + 1e-9)
        assert tuple(left) == pytest.approx(tuple(right), abs=1e-6)
    start = ref.at(min(ref.times_s) - 1.0)
    assert (start.pitch, start.yaw) == (ref.initial_pitch, ref.initial_yaw)
    end = ref.at(max(ref.times_s) + ref.transition_s + 1.0)
    assert (end.pitch, end.yaw) == pytest.approx((ref.pitch[-1], ref.yaw[-1]), abs=1e-15)
    assert end[2:] == (0.0, 0.0, 0.0, 0.0)


def _superposed(ref: Steps, t: float) -> tuple[float, ...]:
    """Steps' definition written out: every begun move's smooth increment, summed."""
    total = [ref.initial_pitch, ref.initial_yaw, 0.0, 0.0, 0.0, 0.0]
    prev = (ref.initial_pitch, ref.initial_yaw)
    T = ref.transition_s
    for start, *target in zip(ref.times_s, ref.pitch, ref.yaw, strict=True):
        if t >= start:
            s, ds, dds = smoothstep((t - start) / T)
            for axis in (0, 1):
                step = target[axis] - prev[axis]
                total[axis] += step * s
                total[2 + axis] += step * ds / T
                total[4 + axis] += step * dds / T**2
        prev = (target[0], target[1])
    return tuple(total)


@settings(max_examples=200, deadline=None)
@given(
    gaps=st.lists(st.floats(0.0, 2.0), min_size=1, max_size=64),
    transition_s=st.floats(0.05, 3.0),
    seed=st.integers(0, 2**16),
)
def test_steps_sums_only_the_moves_under_way(gaps, transition_s, seed) -> None:
    """Summing from the last finished move's set-point equals summing every move."""
    rng = random.Random(seed)
    times = tuple(itertools.accumulate(gaps))
    ref = Steps(
        times_s=times,
        pitch=tuple(rng.uniform(-0.7, 0.7) for _ in times),
        yaw=tuple(rng.uniform(-3.0, 3.0) for _ in times),
        transition_s=transition_s,
        initial_pitch=rng.uniform(-0.5, 0.5),
        initial_yaw=rng.uniform(-1.0, 1.0),
    )
    # the sums differ in rounding only: terms up to |step|·dds/T² (~6/T² per rad) cancel
    scale = 1.0 + 10.0 / transition_s**2
    for t in [rng.uniform(-1.0, times[-1] + transition_s + 1.0) for _ in range(20)] + [*times]:
        assert tuple(ref.at(t)) == pytest.approx(_superposed(ref, t), rel=1e-12, abs=1e-13 * scale)


@pytest.mark.parametrize(
    "ref",
    [
        Sine(),
        Sine(
            pitch_amplitude=0.3,
            yaw_amplitude=-0.7,
            frequency_rad_s=2.5,
            pitch_offset=0.1,
            yaw_offset=-0.2,
            phase_rad=0.4,
        ),
    ],
    ids=["seed", "general"],
)
def test_sine_derivatives_match_finite_differences(ref: Sine) -> None:
    for i in range(201):
        _check_reference_derivatives(ref, 0.05 * i)


def test_transform_on_the_funnel_edge_returns_psi() -> None:
    """At |Ψ| == 1 exactly the caller's funnel policy needs Ψ, not an exception.

    φ = 2, e = √(ϑ/3) gives ξ = 1/2 and Ψ = 1.0 exactly in floating point.
    """
    e = 0.816496580927726
    assert 2.0 * ppc.normalise(e, VARTHETA) == 1.0
    tr = ppc.transform(e, 2.0, 0.1, VARTHETA)
    assert abs(tr.psi) == 1.0


# ---------------------------------------------------------------------------------------------
# Conventional (semi-global) PPC: the baseline's funnel and transformation (DESIGN §2)
# ---------------------------------------------------------------------------------------------

RHO0 = 0.5  #: DESIGN §2 default ρ0 [rad]
RHO_INF = math.sqrt(VARTHETA) * K_M / math.sqrt(1.0 - K_M * K_M)  #: I(k_m) ≈ 0.0424 rad

funnel_ends = st.tuples(st.floats(0.05, 5.0), st.floats(0.005, 2.0))  # (ρ0, ρ∞) [rad]


def _classic_z1(e: float, rho: float) -> float:
    """z1 = ½ ln((1 + ẽ)/(1 − ẽ)) with ẽ = e/ρ, written out here independently of the module."""
    r = e / rho
    return 0.5 * math.log((1.0 + r) / (1.0 - r))


@settings(max_examples=200, deadline=None)
@given(t=st.floats(0.0, 10.0), ends=funnel_ends, decay=st.floats(0.1, 5.0))
def test_classic_funnel_derivative_matches_finite_difference(t, ends, decay) -> None:
    rho0, rho_inf = ends
    rho, rho_dot = ppc.classic_funnel(t, rho0, rho_inf, decay)
    fd = central(lambda s: ppc.classic_funnel(s, rho0, rho_inf, decay)[0], t)
    assert_fd(fd, rho_dot, rho)


@settings(max_examples=300, deadline=None)
@given(
    ratio=st.floats(-0.95, 0.95),
    t=st.floats(0.0, 4.0),
    ends=funnel_ends,
    decay=st.floats(0.1, 5.0),
)
def test_classic_rho1_rho2_are_partial_derivatives_of_z1(ratio, t, ends, decay) -> None:
    """ρ1 = ∂z1/∂e at fixed t and ρ2 = ∂z1/∂t at fixed e (central differences in each)."""
    rho0, rho_inf = ends
    rho, rho_dot = ppc.classic_funnel(t, rho0, rho_inf, decay)
    e = ratio * rho
    tr = ppc.classic_transform(e, rho, rho_dot)
    assert tr.z1 == pytest.approx(_classic_z1(e, rho), rel=1e-12, abs=1e-15)

    def z1_e(x: float) -> float:
        return ppc.classic_transform(x, rho, rho_dot).z1

    def z1_t(s: float) -> float:
        r, rd = ppc.classic_funnel(s, rho0, rho_inf, decay)
        return ppc.classic_transform(e, r, rd).z1

    h_e = 1e-6 * rho  # a step small against the funnel's width
    fd_e = (z1_e(e + h_e) - z1_e(e - h_e)) / (2.0 * h_e)
    assert_fd(fd_e, tr.rho1, tr.z1, h_e)
    assert_fd(central(z1_t, t), tr.rho2, tr.z1)


@pytest.mark.parametrize(
    "rho0, rho_inf, decay", [(RHO0, RHO_INF, DECAY), (0.3, 0.1, 0.7), (2.0, 0.5, 3.0)]
)
def test_classic_z1_dot_identity_along_a_trajectory(rho0, rho_inf, decay) -> None:
    """ż1 = ρ1 ė + ρ2 along an error that stays in the funnel: e(t) = 0.6 ρ(t) sin(2t)."""

    def error(t: float) -> tuple[float, float]:
        rho, rho_dot = ppc.classic_funnel(t, rho0, rho_inf, decay)
        return 0.6 * rho * math.sin(2.0 * t), 0.6 * (
            rho_dot * math.sin(2 * t) + 2 * rho * math.cos(2 * t)
        )

    def z1(t: float) -> float:
        return ppc.classic_transform(error(t)[0], *ppc.classic_funnel(t, rho0, rho_inf, decay)).z1

    for i in range(401):
        t = 0.01 * i
        e, e_dot = error(t)
        tr = ppc.classic_transform(e, *ppc.classic_funnel(t, rho0, rho_inf, decay))
        assert_fd(central(z1, t), tr.rho1 * e_dot + tr.rho2, tr.z1)


@settings(max_examples=100, deadline=None)
@given(ends=funnel_ends, decay=st.floats(0.01, 10.0))
def test_classic_funnel_starts_at_rho0_and_ends_at_rho_inf(ends, decay) -> None:
    rho0, rho_inf = ends
    assert ppc.classic_funnel(0.0, rho0, rho_inf, decay) == (rho0, -decay * (rho0 - rho_inf))
    rho, rho_dot = ppc.classic_funnel(60.0 / decay, rho0, rho_inf, decay)  # e^(−60) ≈ 1e−26
    assert rho == pytest.approx(rho_inf, rel=1e-14) and abs(rho_dot) < 1e-20 * decay * rho0


def test_classic_funnel_seed_values() -> None:
    # ρ(1) = (0.5 − I(k_m)) e^(−1.5) + I(k_m), with I(k_m) typed in from DESIGN §2 (≈ 0.0424)
    assert RHO_INF == pytest.approx(0.0424, abs=1e-4)
    expected = (0.5 - RHO_INF) * math.exp(-1.5) + RHO_INF
    assert ppc.classic_funnel(1.0, RHO0, RHO_INF, DECAY)[0] == pytest.approx(expected, rel=1e-15)


def test_classic_transform_at_zero_error() -> None:
    tr = ppc.classic_transform(0.0, 0.25, -0.3)
    assert (tr.ratio, tr.z1, tr.rho2) == (0.0, 0.0, 0.0)
    assert tr.rho1 == pytest.approx(4.0, rel=1e-15)  # 1/ρ


ratios = st.floats(-0.999, 0.999, allow_nan=False)
rhos = st.floats(1e-3, 10.0)
rho_dots = st.floats(-10.0, 10.0)


@settings(max_examples=500, deadline=None)
@given(ratio=ratios, rho=rhos, rho_dot=rho_dots)
def test_classic_transform_is_odd_in_e(ratio, rho, rho_dot) -> None:
    e = ratio * rho
    plus, minus = ppc.classic_transform(e, rho, rho_dot), ppc.classic_transform(-e, rho, rho_dot)
    assert minus.z1 == -plus.z1 and minus.ratio == -plus.ratio
    assert minus.rho1 == plus.rho1  # ∂z1/∂e of an odd function is even
    assert minus.rho2 == -plus.rho2


@settings(max_examples=500, deadline=None)
@given(ratio=ratios, rho=rhos, rho_dot=rho_dots)
def test_classic_rho1_positive_inside_the_funnel(ratio, rho, rho_dot) -> None:
    tr = ppc.classic_transform(ratio * rho, rho, rho_dot)
    assert tr.rho1 > 0.0 and tr.rho1 >= 1.0 / rho * (1.0 - 1e-12)  # 1/(ρ(1 − ẽ²)) ≥ 1/ρ
    assert math.isfinite(tr.z1) and math.isfinite(tr.rho2)
    assert tr.z1 * ratio >= 0.0  # z1 has the sign of e
    assert tr.rho2 * ratio * rho_dot <= 0.0  # a shrinking funnel (ρ̇ < 0) pushes |z1| up


@pytest.mark.parametrize("rho", [1e-3, 0.5, 4.0])
def test_classic_z1_grows_without_bound_at_the_funnel(rho: float) -> None:
    """z1 → ±∞ as ẽ → ±1: beyond any level near the edge, and ±∞ on it and outside."""
    for sign in (1.0, -1.0):
        near = [
            ppc.classic_transform(sign * (1.0 - 10.0**-k) * rho, rho, -0.1).z1
            for k in (2, 4, 8, 12)
        ]
        assert all(sign * b > sign * a for a, b in zip(near, near[1:], strict=False))
        assert sign * near[-1] > 13.0  # ½ ln(2/1e-12) ≈ 14.2
        for beyond in (1.0, 1.5):
            tr = ppc.classic_transform(sign * beyond * rho, rho, -0.1)
            assert tr.z1 == sign * math.inf and tr.rho1 == math.inf
            assert abs(tr.ratio) >= 1.0
