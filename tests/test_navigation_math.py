"""Navigation filter math against independent truth: numerical integration, Monte Carlo (the
finite-difference checks of every Jacobian are in tests/test_jacobians.py)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad_vec, solve_ivp
from scipy.linalg import expm

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.errors import InputError
from spacepose.navigation import (
    FilterConfig,
    ServicerGeometry,
    attitude_stm_and_noise,
    initialize_state,
    line_normals_from_pixels,
    predict,
    predicted_pose,
    update_lines,
)
from spacepose.navigation.mekf import pose_covariance_camera
from spacepose.orbits import KeplerianElements, roe_to_rtn_matrix

CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.0, 0.3)
R_C_RTN = np.array([[0.0, 0, -1], [1.0, 0, 0], [0, -1.0, 0]])  # rows C1=-N, C2=R, C3=-T


def geometry():
    # camera z = -T, x = -N... any proper rotation works; check right-handedness
    R = R_C_RTN
    assert np.isclose(np.linalg.det(R), 1.0)
    return ServicerGeometry(chief=CHIEF, R_c_rtn=R)


def state_at(rng):
    geom = geometry()
    t_c = np.array([0.2, -0.1, 9.5])
    q_c_t = rot.random_quaternion(rng)
    st = initialize_state(
        0.0, q_c_t, t_c, geom, v_c=[0.001, -0.002, 0.0005], omega_c=np.deg2rad([3.0, 0.5, -1.0])
    )
    return st, geom


def segments(rng, k=6):
    p1 = rng.uniform(-0.4, 0.4, (k, 3))
    p2 = rng.uniform(-0.4, 0.4, (k, 3))
    return p1, p2


def test_attitude_stm_is_expm_and_matches_integrated_truth():
    w = np.deg2rad([3.0, -1.0, 2.0])
    dt = 10.0
    Phi, _ = attitude_stm_and_noise(w, dt, 0.0)
    F = np.zeros((6, 6))
    F[:3, :3] = -rot.skew(w)
    F[:3, 3:] = np.eye(3)
    np.testing.assert_allclose(Phi, expm(F * dt), atol=1e-12)
    # truth: reference with w, true attitude with w + dw and an initial error a0
    q_ref0 = rot.random_quaternion(np.random.default_rng(2))

    def kin(_, q, ww):
        return 0.5 * rot.quat_multiply(q, np.r_[0.0, ww])

    opts = dict(rtol=1e-12, atol=1e-13)
    q_ref = solve_ivp(kin, (0, dt), q_ref0, args=(w,), **opts).y[:, -1]

    def residual(scale):
        a0 = scale * np.deg2rad([0.3, -0.2, 0.1])
        dw = scale * np.deg2rad([0.02, 0.01, -0.03])
        q_true0 = rot.quat_multiply(q_ref0, rot.quat_from_mrp(a0))
        q_true = solve_ivp(kin, (0, dt), q_true0, args=(w + dw,), **opts).y[:, -1]
        a_true = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q_ref), q_true))
        return np.linalg.norm(a_true - (Phi @ np.r_[a0, dw])[:3]), np.linalg.norm(a_true)

    (r1, n1), (r2, _) = residual(1.0), residual(0.1)
    assert r1 < 5e-3 * n1
    # the residual is second order: ten times smaller errors leave a hundred times less
    assert 70 < r1 / r2 < 130
    # the paper's Eq. 16 as printed (Phi11 = -expm(-0.5 [w x] tau)) is wrong at first order
    a0 = np.deg2rad([0.3, -0.2, 0.1])
    paper = -expm(-0.5 * rot.skew(w) * dt) @ a0
    assert np.linalg.norm(paper - (Phi[:3, :3] @ a0)) > 0.5 * np.linalg.norm(a0)


def test_attitude_process_noise_matches_quadrature():
    w = np.deg2rad([10.0, 0.0, 0.0])
    dt, q = 10.0, 1e-8
    Phi, Q = attitude_stm_and_noise(w, dt, q)
    F = np.zeros((6, 6))
    F[:3, :3] = -rot.skew(w)
    F[:3, 3:] = np.eye(3)
    G = np.vstack([np.zeros((3, 3)), np.eye(3)])

    def integrand(s):
        E = expm(F * s)
        return E @ G @ (q * G.T) @ E.T

    Q_ref = quad_vec(integrand, 0.0, dt, epsabs=1e-16)[0]
    np.testing.assert_allclose(Q, Q_ref, rtol=1e-8, atol=1e-20)
    # the no-rotation form (w = 0) is off by more than 10 % at 10 deg/s and 10 s
    _, Q0 = attitude_stm_and_noise(np.zeros(3), dt, q)
    assert np.abs(Q0[1, 1] - Q_ref[1, 1]) / Q_ref[1, 1] > 0.1


def test_line_normal_noise_matches_monte_carlo():
    cam = load_camera("prisma")
    uv1, uv2 = np.array([[300.0, 200.0]]), np.array([[420.0, 330.0]])
    sigma = 5.0
    meas = line_normals_from_pixels(uv1, uv2, cam, sigma)
    rng = np.random.default_rng(0)
    n_mc = 20000
    samples = line_normals_from_pixels(
        uv1 + sigma * rng.normal(size=(n_mc, 2)),
        uv2 + sigma * rng.normal(size=(n_mc, 2)),
        cam,
        sigma,
    ).normals_c
    samples *= np.sign(samples @ meas.normals_c[0])[:, None]
    proj = (samples - meas.normals_c[0]) @ meas.basis_c[0].T
    np.testing.assert_allclose(proj.var(axis=0), meas.variances[0], rtol=0.05)
    assert abs(np.corrcoef(proj.T)[0, 1]) < 0.03
    np.testing.assert_allclose(meas.basis_c[0] @ meas.normals_c[0], 0, atol=1e-12)


def test_initializer_round_trips_pose_and_maps_covariance():
    rng = np.random.default_rng(5)
    state, geom = state_at(rng)
    q_c_t, t_c = predicted_pose(state, geom)
    np.testing.assert_allclose(t_c, [0.2, -0.1, 9.5], atol=1e-9)
    P6 = pose_covariance_camera(state, geom)
    np.testing.assert_allclose(np.sqrt(np.diag(P6)[:3]), 0.1, rtol=1e-6)
    np.testing.assert_allclose(np.sqrt(np.diag(P6)[3:]), np.deg2rad([1, 1, 10]), rtol=1e-6)
    M = roe_to_rtn_matrix(geom.chief)
    np.testing.assert_allclose(M[:3] @ state.roe, geom.R_c_rtn.T @ t_c, atol=1e-9)


def test_update_reduces_error_and_keeps_covariance_spd():
    rng = np.random.default_rng(7)
    truth, geom = state_at(rng)
    cam = load_camera("prisma")
    cfg = FilterConfig()
    q_true, t_true = predicted_pose(truth, geom)
    # estimate: perturbed truth
    est = initialize_state(
        0.0,
        rot.quat_multiply(rot.quat_from_rotvec(np.deg2rad([1, 1, 10])), q_true),
        t_true + 0.1,
        geom,
    )
    R = rot.dcm_from_quat(q_true)
    for _ in range(30):
        p1, p2 = segments(rng, 4)
        uv1 = cam.project(p1 @ R.T + t_true) + rng.normal(0, 1.0, (4, 2))
        uv2 = cam.project(p2 @ R.T + t_true) + rng.normal(0, 1.0, (4, 2))
        meas = line_normals_from_pixels(uv1, uv2, cam, 1.0, p1, p2)
        est, stats = update_lines(est, geom, meas, cfg)
        assert np.all(np.linalg.eigvalsh(est.P) > 0)
        np.testing.assert_allclose(est.P, est.P.T, atol=0)
    q_est, t_est = predicted_pose(est, geom)
    assert np.linalg.norm(t_est - t_true) < 0.02
    assert np.rad2deg(rot.rotation_angle(rot.quat_multiply(q_est, rot.quat_conj(q_true)))) < 1.0


def test_predict_and_update_reject_bad_input():
    rng = np.random.default_rng(8)
    state, geom = state_at(rng)
    with pytest.raises(InputError):
        predict(state, geom.chief, np.nan, FilterConfig())
    with pytest.raises(InputError, match="non-finite"):
        line_normals_from_pixels([[np.nan, 1.0]], [[2.0, 3.0]], load_camera("prisma"), 1.0)
    with pytest.raises(InputError, match="dynamics"):
        FilterConfig(dynamics="sgp4")
    cam = load_camera("prisma")
    # zero-length and through-the-camera segments are rejected with a counted reason
    p1 = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.3]])
    p2 = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3]])
    meas = line_normals_from_pixels(
        [[100, 100], [376, 290]], [[100, 100], [376.0, 290.0]], cam, 1.0, p1, p2
    )
    q_c_t, t_c = predicted_pose(state, geom)
    st2, stats = update_lines(state, geom, meas, FilterConfig())
    assert stats.used == 0 and stats.n_rejected == 2
    np.testing.assert_array_equal(st2.P, state.P)


def test_inertial_rate_model_follows_a_rotating_servicer_exactly():
    """A target spinning at a constant inertial rate seen from a servicer turning at the orbit
    rate: the inertial rate model propagates the relative attitude exactly (no process noise
    needed), and its error STM matches the integrated truth to second order."""
    from spacepose.navigation import FilterConfig, ServicerGeometry, predict
    from spacepose.navigation.mekf import FilterState, relative_rate

    rng = np.random.default_rng(11)
    w_t = np.deg2rad([3.0, 0.2, -0.1])  # target inertial rate, target axes
    w_s = np.deg2rad([0.0, -0.061, 0.0])  # servicer inertial rate, servicer axes
    q_s_t0 = rot.random_quaternion(rng)
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN, omega_s=w_s)
    state = FilterState(0.0, np.zeros(6), q_s_t0, w_t, np.eye(12) * 1e-6, CHIEF.a, "inertial")
    cfg = FilterConfig(alpha_noise_rad_s2=0.0)
    dt, n = 1.0, 60
    for _ in range(n):
        state = predict(state, geom, dt, cfg)
    T = dt * n
    # truth: q_s_t(T) = q_s_i(T) q_i_t(T) with q_i_s, q_i_t integrated at constant body rates
    q_true = rot.quat_multiply(
        rot.quat_multiply(rot.quat_conj(rot.quat_from_rotvec(w_s * T)), q_s_t0),
        rot.quat_from_rotvec(w_t * T),
    )
    assert rot.rotation_angle(rot.quat_multiply(rot.quat_conj(state.q_s_t), q_true)) < 1e-10
    # the relative rate it reports is the derivative of the relative attitude
    R_s_t = rot.dcm_from_quat(state.q_s_t)
    np.testing.assert_allclose(relative_rate(state, geom), w_t - R_s_t.T @ w_s, atol=1e-15)
    # the relative model with the same initial relative rate drifts away
    rel0 = w_t - rot.dcm_from_quat(q_s_t0).T @ w_s
    st_rel = FilterState(0.0, np.zeros(6), q_s_t0, rel0, np.eye(12) * 1e-6, CHIEF.a, "relative")
    for _ in range(n):
        st_rel = predict(st_rel, geom, dt, cfg)
    assert rot.rotation_angle(rot.quat_multiply(rot.quat_conj(st_rel.q_s_t), q_true)) > 1e-4

    # error STM: small errors in the attitude and inertial rate propagate as Phi predicts
    a0 = np.deg2rad([0.2, -0.1, 0.15])
    dw = np.deg2rad([0.01, -0.02, 0.015])
    st0 = FilterState(0.0, np.zeros(6), q_s_t0, w_t, np.eye(12) * 1e-6, CHIEF.a, "inertial")
    q_true0 = rot.quat_multiply(q_s_t0, rot.quat_from_mrp(a0))
    q_ref = predict(st0, geom, 10.0, cfg).q_s_t
    q_tru = rot.quat_multiply(
        rot.quat_multiply(rot.quat_conj(rot.quat_from_rotvec(w_s * 10.0)), q_true0),
        rot.quat_from_rotvec((w_t + dw) * 10.0),
    )
    a_true = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q_ref), q_tru))
    Phi, _ = attitude_stm_and_noise(w_t, 10.0, 0.0)
    a_lin = (Phi @ np.r_[a0, dw])[:3]
    assert np.linalg.norm(a_true - a_lin) < 2e-3 * np.linalg.norm(a_true)


# ---- Euler attitude dynamics (beyond the paper) ----------------------------------------------
INERTIA = np.array([1.308, 1.345, 2.054])  # roe3's Tango box: two nearly equal moments


def test_euler_propagation_matches_integrated_rigid_body_and_its_stm():
    """Torque-free tumble over 300 s (a quarter of roe3's nutation period): state against an
    independent solve_ivp of Euler's equations + quaternion kinematics; the error STM against
    perturbed truths (second order); energy and angular momentum conserved."""
    from spacepose.navigation.dynamics import propagate_attitude_euler

    w0 = np.deg2rad([3.0, 0.3, -0.1])
    q0 = rot.random_quaternion(np.random.default_rng(5))

    def rigid(_, y):
        q, w = y[:4], y[4:]
        return np.r_[0.5 * rot.quat_multiply(q, np.r_[0.0, w]), -np.cross(w, INERTIA * w) / INERTIA]

    def truth(q_start, w_start, T):
        y = solve_ivp(rigid, (0, T), np.r_[q_start, w_start], rtol=1e-12, atol=1e-14).y[:, -1]
        return y[:4] / np.linalg.norm(y[:4]), y[4:]

    T = 300.0
    q, w, Phi = q0, w0, np.eye(6)
    for _ in range(300):
        q, w, Phi_k = propagate_attitude_euler(q, w, INERTIA, 1.0)
        Phi = Phi_k @ Phi
    q_t, w_t = truth(q0, w0, T)
    # second order in the rate change per 1 s step: 7.5e-6 rad after 300 s (0.0004 deg)
    assert rot.rotation_angle(rot.quat_multiply(rot.quat_conj(q), q_t)) < 2e-5
    np.testing.assert_allclose(w, w_t, atol=1e-10)
    L = lambda w_: np.linalg.norm(INERTIA * w_)  # noqa: E731
    assert abs(L(w) - L(w0)) < 1e-9 * L(w0)
    # the rate really changes (a constant-rate model would be off by this much)
    assert np.linalg.norm(w - w0) > np.deg2rad(0.1)

    def residual(scale):
        a0 = scale * np.deg2rad([0.2, -0.1, 0.15])
        dw = scale * np.deg2rad([0.01, -0.02, 0.015])
        q_tr, w_tr = truth(rot.quat_multiply(q0, rot.quat_from_mrp(a0)), w0 + dw, T)
        x = np.r_[rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q), q_tr)), w_tr - w]
        return np.linalg.norm(x - Phi @ np.r_[a0, dw]), np.linalg.norm(x)

    (r1, n1), (r2, _) = residual(1.0), residual(0.1)
    assert r1 < 2e-2 * n1
    assert 50 < r1 / r2 < 200  # second order


def test_filter_config_validates_the_euler_model():
    from spacepose.navigation import FilterConfig

    assert FilterConfig(attitude_dynamics="euler", inertia_kg_m2=INERTIA).inertia_kg_m2 == tuple(
        INERTIA
    )
    for kw, word in (
        (dict(attitude_dynamics="euler"), "inertia_kg_m2"),
        (dict(attitude_dynamics="euler", inertia_kg_m2=INERTIA, rate_model="relative"), "inertial"),
        (dict(attitude_dynamics="euler", inertia_kg_m2=[1.0, 1.0, 3.0]), "triangle"),
        (dict(attitude_dynamics="euler", inertia_kg_m2=[1.0, -1.0, 1.0]), "> 0"),
        (dict(attitude_dynamics="euler", inertia_kg_m2=[1.0, np.nan, 1.0]), "finite"),
        (dict(attitude_dynamics="spin"), "attitude_dynamics"),
    ):
        with pytest.raises(InputError, match=word):
            FilterConfig(**kw)


def _fading_case(rng, over: float):
    """A prior whose error is drawn from `over`^2 times its own covariance, and 6 lines measured
    at the truth with 1 px end-point noise."""
    from spacepose.navigation.mekf import _apply_error

    truth, geom = state_at(rng)
    q, t = predicted_pose(truth, geom)
    prior = initialize_state(
        0.0, q, t, geom, sigma_pos_c=[0.005] * 3, sigma_att_c=np.deg2rad([0.3] * 3),
        sigma_vel_c=[1e-3] * 3,
    )  # fmt: skip
    x = over * np.linalg.cholesky(prior.P) @ rng.standard_normal(prior.n_err)
    est = replace(_apply_error(prior, x), P=prior.P)
    cam = load_camera("prisma")
    R = rot.dcm_from_quat(q)
    p1, p2 = segments(rng, 6)
    uv1 = cam.project(p1 @ R.T + t) + rng.normal(0, 1.0, (6, 2))
    uv2 = cam.project(p2 @ R.T + t) + rng.normal(0, 1.0, (6, 2))
    return est, geom, line_normals_from_pixels(uv1, uv2, cam, 1.0, p1, p2), q, t


def _pose_nees(state, geom, q, t) -> float:
    """NEES of the 6-D camera pose error (left perturbation [dt, dw], camera axes)."""
    qe, te = predicted_pose(state, geom)
    e = np.r_[t - te, rot.rotvec_from_quat(rot.quat_multiply(q, rot.quat_conj(qe)))]
    return float(e @ np.linalg.solve(pose_covariance_camera(state, geom), e))


def test_fading_factor_is_calibrated_and_makes_an_overconfident_update_honest():
    """With a prior whose error matches its covariance the chi-square test fires at about its
    false-alarm rate (1 - p) and the factor is 1. A prior 4 sigma off is detected (further off,
    the update's own 5-sigma gate rejects the lines and the monitor's rejection test acts); on
    the same lines the faded prior's statistic is at its expectation, and the faded update's
    pose error lies inside its covariance (NEES below the 99 % chi-square bound of 6 dof)
    where the plain update's mostly does not (measured: 6 % against 89 % beyond)."""
    from spacepose.navigation.mekf import fading_factor, scale_kinematic_covariance

    rng = np.random.default_rng(11)
    cfg = FilterConfig(fading_probability=0.99, fading_max=1e4)
    fired = 0
    for _ in range(200):
        est, geom, meas, _, _ = _fading_case(rng, 1.0)
        fired += fading_factor(est, geom, meas, cfg) > 1.0
    assert fired <= 8  # 1 % expected of 200: 2 (binomial 99.9th percentile ~ 7)
    detected, beyond = 0, {"plain": 0, "faded": 0}
    for _ in range(20):
        est, geom, meas, q, t = _fading_case(rng, 4.0)
        lam = fading_factor(est, geom, meas, cfg)
        if lam == 1.0:
            continue
        detected += 1
        wide = replace(cfg, gate_sigma=1e3)
        lam_all = fading_factor(est, geom, meas, wide)
        faded_prior = scale_kinematic_covariance(est, lam_all)
        assert np.isclose(fading_factor(faded_prior, geom, meas, wide), 1.0)
        plain, _ = update_lines(est, geom, meas, FilterConfig())
        faded, st = update_lines(est, geom, meas, cfg)
        assert st.fading == lam
        beyond["plain"] += _pose_nees(plain, geom, q, t) > 16.81
        beyond["faded"] += _pose_nees(faded, geom, q, t) > 16.81
    assert detected >= 15
    assert beyond["faded"] <= 0.2 * detected and beyond["plain"] >= 0.6 * detected
    assert fading_factor(est, geom, meas, FilterConfig()) == 1.0  # off by default
    with pytest.raises(InputError, match="fading_probability"):
        FilterConfig(fading_probability=1.0)
