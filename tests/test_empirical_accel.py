"""The empirical differential acceleration (FilterConfig.empirical_accel_sigma_m_s2) against
independent truth: its ROE input map against a quadrature of impulse responses of real
two-body orbits, the filter's mean against a target integrated with a constant RTN
acceleration (scipy), and its bookkeeping (state layout, consider states, walk, resets)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from spacepose.errors import InputError
from spacepose.navigation import FilterConfig, ServicerGeometry, initialize_state
from spacepose.navigation.dynamics import empirical_accel_sigma
from spacepose.navigation.inertia import InertiaPrior
from spacepose.navigation.mekf import (
    N_ERR,
    _consider_states,
    carry_inertia,
    empirical_accel_map,
    predict,
    with_empirical_accel,
)
from spacepose.orbits import (
    MU_EARTH,
    KeplerianElements,
    elements_from_roe,
    roe_from_elements,
    rtn_matrix,
    stm_keplerian,
)
from test_noise_models import CHIEF, ROE0, _impulse_response

ON = FilterConfig(empirical_accel=True, empirical_accel_time_s=1000.0)


def _quadrature_map(T: float, tau: float, nodes: int = 8) -> np.ndarray:
    """int_0^T Phi(T, s) Gamma(s) exp(-s / tau) ds from real orbits (Gauss-Legendre)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    s, w = 0.5 * T * (x + 1.0), 0.5 * T * w
    return sum(
        wi * np.exp(-si / tau) * _impulse_response(si, T) for si, wi in zip(s, w, strict=True)
    )


@pytest.mark.parametrize(
    "T, tau, tol", [(1.0, 1e12, 2e-4), (10.0, 1e12, 1e-3), (10.0, 200.0, 1e-3)]
)
def test_accel_map_matches_quadrature_of_real_impulse_responses(T, tau, tol):
    cfg = FilterConfig(empirical_accel=True, empirical_accel_time_s=tau)
    B, decay = empirical_accel_map(CHIEF, stm_keplerian(CHIEF, T), T, CHIEF.a, cfg)
    B_ref = _quadrature_map(T, tau)
    scale = np.abs(B_ref).max(axis=0)
    assert np.max(np.abs(B - B_ref) / scale) < tol
    assert decay == pytest.approx(np.exp(-T / tau))
    # a tangential acceleration u changes a by 2 u T / n to first order
    assert B_ref[0, 1] == pytest.approx(2 * T / CHIEF.mean_motion * np.exp(-T / tau / 2), rel=0.02)


def _relative_truth(u_rtn: np.ndarray, T: float) -> np.ndarray:
    """ROE at T of a target under a constant acceleration u_rtn in the chief's RTN axes
    (two-body chief and target, integrated in inertial coordinates)."""
    deputy0 = elements_from_roe(CHIEF, ROE0)
    rc, vc = CHIEF.to_cartesian()
    rd, vd = deputy0.to_cartesian()

    def f(_t, y):
        r1, v1, r2, v2 = y[:3], y[3:6], y[6:9], y[9:]
        a1 = -MU_EARTH * r1 / np.linalg.norm(r1) ** 3
        a2 = -MU_EARTH * r2 / np.linalg.norm(r2) ** 3 + rtn_matrix(r1, v1).T @ u_rtn
        return np.concatenate([v1, a1, v2, a2])

    y0 = np.concatenate([rc, vc, rd, vd])
    sol = solve_ivp(f, (0.0, T), y0, method="DOP853", rtol=1e-12, atol=1e-6)
    y = sol.y[:, -1]
    chief_T = KeplerianElements.from_cartesian(y[:3], y[3:6])
    return roe_from_elements(chief_T, KeplerianElements.from_cartesian(y[6:9], y[9:]))


def _state_with_accel(u_rtn, cfg=ON):
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=np.eye(3))
    rho_rtn = (geom.roe_map @ ROE0)[:3]
    s = initialize_state(0.0, [1.0, 0, 0, 0], rho_rtn, geom)
    s = replace(s, roe=ROE0.copy())
    s = with_empirical_accel(s, 1e-5)
    return replace(s, accel_rtn=np.asarray(u_rtn, float))


def test_filter_mean_follows_a_constant_acceleration_of_real_orbits():
    """300 one-second predictions with a constant (tau >> T) acceleration of 2e-5 m/s^2 against
    the target integrated with it: the filter's ROE within 1 % of the acceleration's effect (a
    Keplerian filter without the term is off by all of it: ~0.9 m along-track)."""
    u = np.array([3e-6, -2e-5, 5e-6])
    cfg = replace(ON, empirical_accel_time_s=1e12)
    s = _state_with_accel(u, cfg)
    chief = CHIEF
    T = 300.0
    for _ in range(300):
        s = predict(s, chief, 1.0, cfg)
        chief = chief.propagate(1.0)
    truth = _relative_truth(u, T)
    free = _relative_truth(np.zeros(3), T)
    effect = CHIEF.a * (truth - free)
    err = CHIEF.a * (s.roe - truth)
    assert np.abs(effect).max() > 0.5  # m: what the acceleration does in 5 min
    assert np.abs(err).max() < 0.01 * np.abs(effect).max()
    np.testing.assert_allclose(s.accel_rtn, u, rtol=1e-9)


def test_state_layout_consider_states_and_walk():
    """The 3 states go last (after the inertia's 5); the consider states and the inertia walk
    touch only the inertia block; the acceleration block follows its Gauss-Markov model
    exactly: decay^2 P + sigma^2 (1 - decay^2)."""
    prior = InertiaPrior((1.3, 1.35, 2.05))
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=np.eye(3))
    s = initialize_state(0.0, [1.0, 0, 0, 0], [0.0, 0.0, 8.0], geom, inertia_prior=prior)
    cfg = replace(
        ON,
        attitude_dynamics="euler",
        estimate_inertia=True,
        inertia_walk=1e-2,
        adaptive_noise=False,
    )
    s2 = predict(s, geom, 1.0, cfg)
    assert s2.n_err == N_ERR + 5 + 3
    assert s2.inertia_slice == slice(12, 17) and s2.accel_slice == slice(17, 20)
    np.testing.assert_array_equal(_consider_states(s2, cfg), np.arange(12, 17))
    decay = np.exp(-1.0 / cfg.empirical_accel_time_s)
    sig2 = empirical_accel_sigma(CHIEF, cfg) ** 2
    expected = decay**2 * sig2 + sig2 * (1 - decay**2)
    np.testing.assert_allclose(np.diag(s2.P[17:, 17:]), expected, rtol=1e-12)
    # the walk went to the inertia block: 5 variances grew by walk^2 dt
    np.testing.assert_allclose(
        np.diag(s2.P[12:17, 12:17]) - np.diag(s.P[12:17, 12:17]), 1e-4, rtol=1e-6
    )
    # a reset keeps the learnt acceleration and its covariance
    s3 = replace(s2, accel_rtn=np.array([1e-6, -4e-6, 0.0]))
    fresh = initialize_state(5.0, [1.0, 0, 0, 0], [0.0, 0.0, 8.0], geom, inertia_prior=prior)
    kept = carry_inertia(fresh, s3)
    np.testing.assert_array_equal(kept.accel_rtn, s3.accel_rtn)
    np.testing.assert_array_equal(kept.P[12:, 12:], s3.P[12:, 12:])
    np.testing.assert_array_equal(kept.P[:12, :12], fresh.P[:12, :12])


def test_off_by_default_in_the_library_and_rejects_bad_values():
    assert FilterConfig().empirical_accel is False
    with pytest.raises(InputError, match="empirical_accel_time_s"):
        FilterConfig(empirical_accel=True, empirical_accel_time_s=0.0)
    with pytest.raises(InputError, match="empirical_accel_ballistic_m2_kg"):
        FilterConfig(empirical_accel=True, empirical_accel_ballistic_m2_kg=-1.0)


@pytest.mark.parametrize(
    "alt_km, lo, hi", [(300, 1e-5, 5e-5), (400, 2e-6, 1e-5), (700, 5e-8, 4e-7)]
)
def test_sigma_follows_the_air_density(alt_km, lo, hi):
    """0.5 rho v^2 dB with rho the Harris-Priester upper envelope: ~3e-5 m/s^2 at 300 km, ~5e-6
    at 400 km, ~1.5e-7 at 700 km for dB = 0.02 m^2/kg; the floor above the atmosphere, and
    linear in dB."""
    chief = KeplerianElements(6378137.0 + alt_km * 1e3, 0.0, 1.2, 0.3, 0.0, 0.0)
    cfg = FilterConfig(empirical_accel=True)
    sig = empirical_accel_sigma(chief, cfg)
    assert lo < sig < hi
    cfg2 = replace(cfg, empirical_accel_ballistic_m2_kg=0.04)
    floor = cfg.empirical_accel_floor_m_s2
    assert empirical_accel_sigma(chief, cfg2) - floor == pytest.approx(2 * (sig - floor))
    high = KeplerianElements(6378137.0 + 1500e3, 0.0, 1.2, 0.3, 0.0, 0.0)
    assert empirical_accel_sigma(high, cfg) == pytest.approx(floor)


def test_low_orbit_range_stays_inside_its_bounds_only_with_the_acceleration():
    """roe3 moved down to 272 km (full force model: drag on two different ballistic
    coefficients), 900 s, last 400 s: with the empirical acceleration the position stays inside
    3-sigma; with a white noise only it drifts out (measured 100 % / 0.08 m against 25 % /
    0.8 m)."""
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import load_scenario, with_overrides

    out = {}
    for on in (True, False):
        sc = with_overrides(
            load_scenario("roe3"),
            {"duration_s": 900.0, "servicer.orbit.a_m": 6650e3, "filter.empirical_accel": on},
        )
        out[on] = run_scenario(sc).run.summary(window_s=400.0)
    assert out[True]["within_3sigma"]["position"] > 0.95
    assert out[False]["within_3sigma"]["position"] < 0.6
    assert out[True]["position_error_m"]["rms_3d"] < 0.5 * out[False]["position_error_m"]["rms_3d"]
