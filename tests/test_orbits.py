"""Tests of spacepose.orbits against two-body truth, finite differences and independent formulas
(the ROE -> RTN map and the ROE STMs as Jacobians by central differences:
tests/test_jacobians.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from spacepose.errors import InputError
from spacepose.orbits import (
    J2,
    MU_EARTH,
    R_EARTH,
    KeplerianElements,
    elements_from_roe,
    propagate_mean_elements_j2,
    relative_rtn,
    roe_from_elements,
    roe_to_rtn,
    roe_to_rtn_matrix,
    rtn_matrix,
    rtn_to_roe,
    solve_kepler,
    stm_j2,
    stm_keplerian,
    wrap_angle,
)

A_MANGO = 7078.1e3
ROE3_M = np.array([-0.15, -3.75, 0.225, 0.0, -0.225, 0.0])  # paper Table 2, a * ROE [m]
RANDOM_ROE_M = np.array([3.0, -7.0, 4.0, -5.0, 6.0, -8.0])
CHIEFS = {  # e: (a, i) -- perigee above the Earth for each eccentricity
    0.001: (A_MANGO, math.radians(98.2)),
    0.1: (8000e3, 1.0),
    0.5: (26600e3, math.radians(63.4)),
}
MEAN_ANOMALIES = np.linspace(0.0, 2.0 * math.pi, 9)[:-1] + 0.1

angles = st.floats(-2 * math.pi, 4 * math.pi, allow_nan=False)
fast = settings(max_examples=150, deadline=None)


def chief(e: float, M: float = 0.3, argp: float = 0.7, raan: float = math.radians(189.9)):
    a, i = CHIEFS[e]
    return KeplerianElements(a, e, i, raan, argp, M)


def angle_diff(x, y):
    return np.abs(wrap_angle(np.asarray(x) - np.asarray(y)))


def exact_relative(c: KeplerianElements, roe):
    """Exact (nonlinear) RTN relative state of the deputy defined by `roe`."""
    d = elements_from_roe(c, roe)
    rc, vc = c.to_cartesian()
    rd, vd = d.to_cartesian()
    return relative_rtn(rc, vc, rd, vd)


# ---------------------------------------------------------------- helpers / Kepler equation
def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-0.1) == pytest.approx(-0.1)
    assert wrap_angle(2 * math.pi + 0.2) == pytest.approx(0.2)
    x = np.linspace(-20, 20, 1001)
    y = wrap_angle(x)
    assert y.shape == x.shape
    assert np.all(y > -math.pi) and np.all(y <= math.pi)
    assert np.allclose(np.sin(y), np.sin(x)) and np.allclose(np.cos(y), np.cos(x))


@fast
@given(st.floats(-50.0, 50.0), st.floats(0.0, 0.999))
def test_solve_kepler_residual(M, e):
    E = solve_kepler(M, e)
    assert isinstance(E, float)
    assert abs(E - e * math.sin(E) - M) < 1e-12 * (1 + abs(M))


def test_solve_kepler_vectorised():
    M = np.linspace(-10, 10, 2001)
    e = np.linspace(0.0, 0.9999, 2001)
    E = solve_kepler(M, e)
    assert E.shape == M.shape
    assert np.max(np.abs(E - e * np.sin(E) - M)) < 1e-12
    with pytest.raises(InputError, match="e"):
        solve_kepler(1.0, 1.0)
    with pytest.raises(InputError, match="M"):
        solve_kepler(np.nan, 0.1)


# ---------------------------------------------------------------- Keplerian elements
def test_element_properties():
    c = KeplerianElements(A_MANGO, 0.3, 1.0, 2.0, 0.5, 0.0)
    assert c.mean_motion == pytest.approx(math.sqrt(MU_EARTH / A_MANGO**3))
    assert c.period == pytest.approx(2 * math.pi / c.mean_motion)
    assert c.true_anomaly == pytest.approx(0.0)
    assert c.argument_of_latitude == pytest.approx(0.5)
    r, v = c.to_cartesian()
    assert np.linalg.norm(r) == pytest.approx(A_MANGO * 0.7)  # perigee
    c2 = c.replace(mean_anomaly=math.pi)
    assert c2.true_anomaly == pytest.approx(math.pi)
    assert c2.radius == pytest.approx(A_MANGO * 1.3)
    assert np.linalg.norm(c2.to_cartesian()[0]) == pytest.approx(A_MANGO * 1.3)
    assert KeplerianElements.from_array(c.to_array()) == c


@fast
@given(
    st.floats(6.6e6, 5e7),
    st.floats(0.0, 0.8, exclude_max=True),
    st.floats(0.01, math.pi - 0.01),
    angles,
    angles,
    angles,
)
def test_cartesian_round_trip(a, e, i, raan, argp, M):
    el = KeplerianElements(a, e, i, raan, argp, M)
    r, v = el.to_cartesian()
    # independent invariants: energy, angular momentum vector
    assert 0.5 * v @ v - MU_EARTH / np.linalg.norm(r) == pytest.approx(
        -MU_EARTH / (2 * a), rel=1e-10
    )
    h = np.cross(r, v)
    h_ref = math.sqrt(MU_EARTH * a * (1 - e * e)) * np.array(
        [math.sin(i) * math.sin(raan), -math.sin(i) * math.cos(raan), math.cos(i)]
    )
    assert np.allclose(h, h_ref, rtol=0, atol=1e-9 * np.linalg.norm(h_ref))
    back = KeplerianElements.from_cartesian(r, v)
    r2, v2 = back.to_cartesian()
    assert np.allclose(r2, r, rtol=0, atol=1e-6)  # 1 um
    assert np.allclose(v2, v, rtol=0, atol=1e-9)
    assert back.a == pytest.approx(a, rel=1e-10)
    assert back.e == pytest.approx(e, abs=1e-10)
    assert back.i == pytest.approx(i, abs=1e-10)
    assert angle_diff(back.raan, raan) < 1e-9
    assert angle_diff(back.argp + back.mean_anomaly, argp + M) < 1e-8
    if e > 1e-4:
        assert angle_diff(back.argp, argp) < 1e-6
        assert angle_diff(back.mean_anomaly, M) < 1e-6


def test_to_cartesian_matches_brahe():
    bh = pytest.importorskip("brahe")
    for e in (0.0, 0.001, 0.1, 0.5, 0.9):
        el = KeplerianElements(A_MANGO, e, 1.7, 3.3, 0.7, 2.0)
        x = bh.state_koe_to_eci(el.to_array(), bh.AngleFormat.RADIANS)
        r, v = el.to_cartesian(mu=bh.GM_EARTH)
        assert np.allclose(r, x[:3], rtol=0, atol=1e-6)
        assert np.allclose(v, x[3:], rtol=0, atol=1e-9)


def test_from_cartesian_special_cases():
    v_c = math.sqrt(MU_EARTH / A_MANGO)
    el = KeplerianElements.from_cartesian([A_MANGO, 0, 0], [0, v_c, 0])  # circular equatorial
    assert el.a == pytest.approx(A_MANGO) and el.e < 1e-12 and el.i == pytest.approx(0.0)
    assert angle_diff(el.raan + el.argp + el.mean_anomaly, 0.0) < 1e-12
    el = KeplerianElements.from_cartesian([0, A_MANGO, 0], [-v_c, 0, 0])
    assert angle_diff(el.raan + el.argp + el.mean_anomaly, math.pi / 2) < 1e-12
    el = KeplerianElements.from_cartesian([A_MANGO, 0, 0], [0, -v_c, 0])  # retrograde
    assert el.i == pytest.approx(math.pi)


def test_propagate_matches_numerical_two_body():
    el = KeplerianElements(A_MANGO, 0.3, 1.1, 0.4, 2.0, 5.5)
    dt = 0.37 * el.period
    r0, v0 = el.to_cartesian()

    def rhs(_t, y):
        return np.concatenate([y[3:], -MU_EARTH * y[:3] / np.linalg.norm(y[:3]) ** 3])

    sol = solve_ivp(rhs, (0, dt), np.concatenate([r0, v0]), method="DOP853", rtol=1e-12, atol=1e-6)
    r1, v1 = el.propagate(dt).to_cartesian()
    assert np.allclose(r1, sol.y[:3, -1], rtol=0, atol=1e-3)
    assert np.allclose(v1, sol.y[3:, -1], rtol=0, atol=1e-6)
    assert 0.0 <= el.propagate(10 * el.period).mean_anomaly < 2 * math.pi


# ---------------------------------------------------------------- RTN frame
def test_rtn_matrix_and_relative_rtn():
    el = KeplerianElements(A_MANGO, 0.2, 1.0, 0.3, 0.4, 1.2)
    r, v = el.to_cartesian()
    C = rtn_matrix(r, v)
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-14) and np.linalg.det(C) == pytest.approx(1.0)
    assert np.allclose(C @ r, [np.linalg.norm(r), 0, 0])
    assert (C @ v)[1] > 0 and abs((C @ v)[2]) < 1e-9
    # rotating-frame derivative: finite difference of the RTN components of the relative position
    d = el.replace(a=el.a + 20.0, i=el.i + 1e-6, mean_anomaly=el.mean_anomaly + 2e-6)
    rho, rho_dot = relative_rtn(*el.to_cartesian(), *d.to_cartesian())
    h = 0.5
    rho_p = relative_rtn(*el.propagate(h).to_cartesian(), *d.propagate(h).to_cartesian())[0]
    rho_m = relative_rtn(*el.propagate(-h).to_cartesian(), *d.propagate(-h).to_cartesian())[0]
    assert np.allclose((rho_p - rho_m) / (2 * h), rho_dot, rtol=0, atol=1e-7)
    assert np.allclose(relative_rtn(r, v, r, v), 0.0)


def test_relative_rtn_with_perturbed_chief_frame():
    """With an out-of-plane chief acceleration the RTN frame also turns about R (w_R = r a_N/h)."""
    el = KeplerianElements(A_MANGO, 0.05, 1.0, 0.3, 0.4, 1.2)
    dep = el.replace(i=el.i + 1e-4, mean_anomaly=el.mean_anomaly + 1e-4)  # ~1 km away
    r0, v0 = el.to_cartesian()
    a_p = 1e-2 * np.cross(r0, v0) / np.linalg.norm(np.cross(r0, v0)) + [1e-3, -2e-3, 3e-3]

    def chief_state(t):  # analytic perturbed chief: Keplerian arc + constant extra acceleration
        r, v = el.propagate(t).to_cartesian()
        return r + 0.5 * a_p * t**2, v + a_p * t

    a_chief = -MU_EARTH * r0 / np.linalg.norm(r0) ** 3 + a_p
    rho, rho_dot = relative_rtn(r0, v0, *dep.to_cartesian(), a_chief=a_chief)
    h = 0.1  # truncation ~ 1e-8 m/s (error shrinks as h^2 down to round-off)
    rho_p = relative_rtn(*chief_state(h), *dep.propagate(h).to_cartesian())[0]
    rho_m = relative_rtn(*chief_state(-h), *dep.propagate(-h).to_cartesian())[0]
    fd = (rho_p - rho_m) / (2 * h)
    assert np.allclose(fd, rho_dot, rtol=0, atol=3e-8)
    no_acc = relative_rtn(r0, v0, *dep.to_cartesian())[1]
    assert np.max(np.abs(no_acc - fd)) > 1e-3  # the radial frame rate matters here


# ---------------------------------------------------------------- ROE definitions
roe_values = st.floats(-2e-3, 2e-3)


@fast
@given(
    st.sampled_from([0.0, 0.001, 0.1, 0.5]),
    st.floats(0.05, math.pi - 0.05),
    angles,
    angles,
    angles,
    st.lists(roe_values, min_size=6, max_size=6),
)
def test_roe_round_trip(e, i, raan, argp, M, roe):
    c = KeplerianElements(A_MANGO, e, i, raan, argp, M)
    roe = np.array(roe)
    d = elements_from_roe(c, roe)
    assert np.allclose(roe_from_elements(c, d), roe, rtol=0, atol=1e-13)
    # and elements -> roe -> elements
    d2 = elements_from_roe(c, roe_from_elements(c, d))
    assert d2.a == pytest.approx(d.a, rel=1e-14)
    assert d2.e == pytest.approx(d.e, abs=1e-14)
    assert d2.i == pytest.approx(d.i, abs=1e-14)
    for x, y in [(d2.raan, d.raan), (d2.argp + d2.mean_anomaly, d.argp + d.mean_anomaly)]:
        assert angle_diff(x, y) < 1e-12


def test_roe_wrap_across_zero():
    """dOmega and dlambda across the 0/2pi wrap, negative dlambda, dix, diy."""
    i = math.radians(98.2)
    c = KeplerianElements(A_MANGO, 0.001, i, 2 * math.pi - 1e-6, 2 * math.pi - 2e-6, 0.0)
    d = KeplerianElements(A_MANGO, 0.001, i - 3e-7, 1e-6, 1e-6, 2 * math.pi - 5e-6)
    roe = roe_from_elements(c, d)
    d_raan = 2e-6
    assert roe[1] == pytest.approx(-5e-6 + 3e-6 + d_raan * math.cos(i), abs=1e-15)
    assert roe[4] == pytest.approx(-3e-7, abs=1e-15)
    assert roe[5] == pytest.approx(d_raan * math.sin(i), abs=1e-15)
    for target in ([-1e-6, -3e-6, -2e-7, 4e-7, -5e-7, -6e-7], ROE3_M / A_MANGO):
        target = np.asarray(target)
        assert np.allclose(roe_from_elements(c, elements_from_roe(c, target)), target, atol=1e-15)


def test_roe_matches_brahe_away_from_the_wrap():
    """Independent reference; brahe does not wrap dOmega before the cos/sin i products and
    returns dlambda, dix, diy in [0, 2 pi), so compare on a chief/deputy pair with no wrap."""
    bh = pytest.importorskip("brahe")
    c = KeplerianElements(A_MANGO, 0.1, 1.7, 3.3, 0.7, 2.0)
    for roe_m in (np.abs(RANDOM_ROE_M), RANDOM_ROE_M):
        d = elements_from_roe(c, roe_m / c.a)
        ref = np.asarray(bh.state_oe_to_roe(c.to_array(), d.to_array(), bh.AngleFormat.RADIANS))
        assert np.all(angle_diff(ref, roe_from_elements(c, d)) < 1e-14)


# ---------------------------------------------------------------- ROE -> RTN map
@pytest.mark.parametrize("e", sorted(CHIEFS))
def test_roe_to_rtn_against_two_body_truth(e):
    rng = np.random.default_rng(7)
    roes_m = [ROE3_M, RANDOM_ROE_M, *(rng.normal(0.0, 5.0, (3, 6)))]
    worst_p = worst_v = 0.0
    for M in MEAN_ANOMALIES:
        c = chief(e, M=M)
        for roe_m in roes_m:
            roe = roe_m / c.a
            rho, rho_dot = exact_relative(c, roe)
            p, v = roe_to_rtn(roe, c)
            worst_p = max(worst_p, np.max(np.abs(p - rho)))
            worst_v = max(worst_v, np.max(np.abs(v - rho_dot)))
    assert worst_p < 1e-3  # second order, ~|rho|^2/a: measured ~2e-5 m
    assert worst_v < 1e-5


@pytest.mark.parametrize("e", sorted(CHIEFS))
def test_roe_to_rtn_residual_is_second_order(e):
    c = chief(e, M=1.3)
    roe = RANDOM_ROE_M / c.a
    M = roe_to_rtn_matrix(c)
    res = [
        np.linalg.norm(np.concatenate(exact_relative(c, s * roe)) - M @ (s * roe)) for s in (1, 2)
    ]
    assert 3.5 < res[1] / res[0] < 4.5


def test_roe_to_rtn_matrix_near_circular_limit():
    """Regular at e = 0 and continuous; equals the HCW-type near-circular map there."""
    a, i, u = A_MANGO, 1.2, 0.8
    M0 = roe_to_rtn_matrix(KeplerianElements(a, 0.0, i, 0.3, 0.0, u))
    M1 = roe_to_rtn_matrix(KeplerianElements(a, 1e-9, i, 0.3, 0.0, u))
    assert np.all(np.isfinite(M0)) and np.allclose(M0, M1, rtol=0, atol=1e-6 * np.abs(M0).max())
    cu, su, n = math.cos(u), math.sin(u), math.sqrt(MU_EARTH / a**3)
    ref = a * np.array(
        [
            [1, 0, -cu, -su, 0, 0],
            [0, 1, 2 * su, -2 * cu, 0, 0],
            [0, 0, 0, 0, su, -cu],
            [0, 0, n * su, -n * cu, 0, 0],
            [-1.5 * n, 0, 2 * n * cu, 2 * n * su, 0, 0],
            [0, 0, 0, 0, n * cu, n * su],
        ]
    )
    assert np.allclose(M0, ref, rtol=0, atol=1e-9 * a)


@fast
@given(
    st.sampled_from(sorted(CHIEFS)),
    angles,
    st.lists(st.floats(-50.0, 50.0), min_size=6, max_size=6),
)
def test_rtn_to_roe_inverts_roe_to_rtn(e, M, roe_m):
    c = chief(e, M=M)
    roe = np.array(roe_m) / c.a
    p, v = roe_to_rtn(roe, c)
    assert np.allclose(rtn_to_roe(p, v, c), roe, rtol=0, atol=1e-14)


def test_rtn_to_roe_of_exact_state():
    """Initialising ROE from an exact relative state recovers them to second order."""
    c = chief(0.001, M=0.0)
    roe = ROE3_M / c.a
    rho, rho_dot = exact_relative(c, roe)
    assert np.max(np.abs(c.a * (rtn_to_roe(rho, rho_dot, c) - roe))) < 1e-3  # < 1 mm


# ---------------------------------------------------------------- STMs
@pytest.mark.parametrize("e", sorted(CHIEFS))
def test_stm_keplerian_against_two_body(e):
    c0 = chief(e, M=0.4)
    roe0 = RANDOM_ROE_M / c0.a
    d0 = elements_from_roe(c0, roe0)
    for dt in (10.0, c0.period):
        roe_true = roe_from_elements(c0.propagate(dt), d0.propagate(dt))
        roe_pred = stm_keplerian(c0, dt) @ roe0
        err = c0.a * (roe_pred - roe_true)
        # the whole error is the second-order drift n dt ((1 + da)^-1.5 - 1 + 1.5 da)
        second = -c0.a * 15 / 8 * c0.mean_motion * dt * roe0[0] ** 2
        assert abs(err[1] - second) < 1e-7  # m; round-off of the angles (a * 1e-15 rad)
        assert np.max(np.abs(np.delete(err, 1))) < 1e-8
        assert abs(err[1]) < 1e-4  # m, at ~10 m separation after one orbit
    phi = stm_keplerian(c0, 100.0)
    assert phi[1, 0] == pytest.approx(-1.5 * c0.mean_motion * 100.0)
    assert np.count_nonzero(phi - np.eye(6)) == 1


def _mean_j2_roe_map(c0, dt, roe0, **kw):
    c1 = propagate_mean_elements_j2(c0, dt, **kw)
    d1 = propagate_mean_elements_j2(elements_from_roe(c0, roe0), dt, **kw)
    return roe_from_elements(c1, d1)


@pytest.mark.parametrize("e", sorted(CHIEFS))
def test_stm_j2_against_mean_element_propagation(e):
    c0 = chief(e, M=0.4)
    day = 86400.0
    roe0 = RANDOM_ROE_M / c0.a
    phi = stm_j2(c0, day)
    err = [
        np.max(np.abs(c0.a * (phi @ (s * roe0) - _mean_j2_roe_map(c0, day, s * roe0))))
        for s in (1, 2)
    ]
    kep_err = np.max(
        np.abs(c0.a * (stm_keplerian(c0, day) @ roe0 - _mean_j2_roe_map(c0, day, roe0)))
    )
    assert err[0] < 1e-2  # metres after one day at ~10 m separation
    assert err[0] < 1e-3 * kep_err  # J2 removes the first-order secular part
    assert 3.5 < err[1] / err[0] < 4.5  # what is left is second order


def test_stm_j2_limits_and_rates():
    c = chief(0.1, M=1.0)
    assert np.allclose(stm_j2(c, 5000.0, j2=0.0), stm_keplerian(c, 5000.0), rtol=0, atol=1e-15)
    assert np.allclose(stm_j2(c, 0.0), np.eye(6), rtol=0, atol=0)
    assert np.allclose(stm_j2(c, 1e4, j2=1e-9), stm_keplerian(c, 1e4), rtol=0, atol=1e-5)
    # composition: Phi(t2) Phi(t1) with the chief propagated the same way
    t1, t2 = 4000.0, 7000.0
    c1 = propagate_mean_elements_j2(c, t1)
    assert np.allclose(stm_j2(c1, t2) @ stm_j2(c, t1), stm_j2(c, t1 + t2), rtol=0, atol=1e-9)
    # independent check of the secular rates: the PRISMA/Mango orbit is sun-synchronous
    mango = KeplerianElements(A_MANGO, 0.001, math.radians(98.2), 0.0, 0.0, 0.0)
    day = 86400.0
    raan_rate = wrap_angle(propagate_mean_elements_j2(mango, day).raan) / day
    assert raan_rate == pytest.approx(2 * math.pi / (365.2422 * day), rel=0.01)
    # critical inclination: no apsidal rotation
    crit = KeplerianElements(A_MANGO, 0.1, math.acos(math.sqrt(0.2)), 0.0, 1.0, 0.0)
    assert propagate_mean_elements_j2(crit, day).argp == pytest.approx(1.0, abs=1e-12)
    assert (J2, R_EARTH) == (1.08262668e-3, 6378136.3)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("a", float("nan"), "KeplerianElements.a"),
        ("a", 0.0, "KeplerianElements.a"),
        ("a", -1.0, "KeplerianElements.a"),
        ("e", 1.0, "KeplerianElements.e"),
        ("e", -0.1, "KeplerianElements.e"),
        ("i", float("inf"), "KeplerianElements.i"),
        ("raan", float("nan"), "KeplerianElements.raan"),
        ("mean_anomaly", "x", "KeplerianElements.mean_anomaly"),
    ],
)
def test_bad_elements(field, value, match):
    kw = dict(a=A_MANGO, e=0.1, i=1.0, raan=0.0, argp=0.0, mean_anomaly=0.0)
    kw[field] = value
    with pytest.raises(InputError, match=match):
        KeplerianElements(**kw)


def test_bad_inputs_name_the_field():
    c = chief(0.001)
    r, v = c.to_cartesian()
    with pytest.raises(InputError, match="r"):
        KeplerianElements.from_cartesian(np.zeros(3), v)
    with pytest.raises(InputError, match="v"):
        KeplerianElements.from_cartesian(r, [np.nan, 0, 0])
    with pytest.raises(InputError, match="elliptic"):
        KeplerianElements.from_cartesian(r, 2 * v)
    with pytest.raises(InputError, match="parallel"):
        KeplerianElements.from_cartesian(r, r)
    with pytest.raises(InputError, match="r"):
        rtn_matrix(np.zeros(3), v)
    with pytest.raises(InputError, match="r_chief"):
        relative_rtn(np.zeros(3), v, r, v)
    with pytest.raises(InputError, match="v_deputy"):
        relative_rtn(r, v, r, [np.inf, 0, 0])
    with pytest.raises(InputError, match="shape"):
        rtn_matrix(r[:2], v)
    with pytest.raises(InputError, match="roe"):
        roe_to_rtn(np.full(6, np.nan), c)
    with pytest.raises(InputError, match="roe"):
        elements_from_roe(c, np.zeros(5))
    with pytest.raises(InputError, match="da"):
        elements_from_roe(c, [-1.5, 0, 0, 0, 0, 0])
    with pytest.raises(InputError, match="dex"):
        elements_from_roe(c, [0, 0, 1.5, 0, 0, 0])
    with pytest.raises(InputError, match="position"):
        rtn_to_roe([np.nan, 0, 0], np.zeros(3), c)
    with pytest.raises(InputError, match="chief"):
        roe_to_rtn_matrix("not elements")
    equatorial = c.replace(i=0.0)
    with pytest.raises(InputError, match="chief.i"):
        elements_from_roe(equatorial, np.zeros(6))
    with pytest.raises(InputError, match="chief.i"):
        roe_to_rtn_matrix(equatorial)
    with pytest.raises(InputError, match="dt"):
        stm_j2(c, np.nan)
    with pytest.raises(InputError, match="dt"):
        c.propagate(float("inf"))
    with pytest.raises(InputError, match="mu"):
        c.to_cartesian(mu=-1.0)
