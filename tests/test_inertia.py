"""Inertia estimation: parametrization, augmented propagation against solve_ivp, gravity-gradient
torque against a point-mass sum, adaptive-noise sensitivities against finite differences, model
inertia, and closed loops on a general tumble and a pure spin. The partials, the ratio Jacobian
and the augmented transition matrix against central differences: tests/test_jacobians.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from spacepose import rotations as rot
from spacepose.errors import InputError
from spacepose.navigation import FilterConfig, ServicerGeometry, initialize_state, predict
from spacepose.navigation.adaptive import adapt_after_update
from spacepose.navigation.dynamics import propagate_attitude_euler
from spacepose.navigation.inertia import (
    InertiaPrior,
    apply_inertia_error,
    inertia_partials,
    inertia_tensor,
    moment_ratios,
    params_from_inertia,
    principal_moments,
)
from spacepose.navigation.mekf import _sequential_pass, update_lines
from spacepose.orbits import KeplerianElements
from spacepose.simulation.attitude import gravity_gradient_torque
from spacepose.simulation.scenario import TWO_BODY_TRUTH

J_GENERAL = np.array([[1.3, 0.05, -0.02], [0.05, 1.5, 0.03], [-0.02, 0.03, 2.0]])
CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.0, 0.3)


# ---- parametrization -------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.floats(-4, 4), st.floats(-4, 4))
def test_any_parameters_give_a_physical_inertia(l1, l2):
    """Positive definite and the triangle inequality true by construction."""
    J = principal_moments([l1, l2])
    assert np.all(J > 0)
    for i in range(3):
        assert J[i] <= J[(i + 1) % 3] + J[(i + 2) % 3] * (1 + 1e-12)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.5, 3.0), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=4, max_size=4),
)
def test_tensor_round_trip(moments, qv):
    m = np.sort(moments)
    if m[0] + m[1] <= m[2] * 1.001 or np.linalg.norm(qv) < 1e-3:
        return
    R = rot.dcm_from_quat(np.asarray(qv) / np.linalg.norm(qv))
    J = R @ np.diag(m) @ R.T
    l, q = params_from_inertia(J)
    Je = inertia_tensor(l, q)
    np.testing.assert_allclose(Je / np.trace(Je), J / np.trace(J), atol=1e-10)
    r, _ = moment_ratios(l)
    np.testing.assert_allclose(r, m[:2] / m[2], rtol=1e-9)


def test_prior_covariance_is_the_stated_sigma_on_the_log_ratios():
    prior = InertiaPrior(tuple(map(tuple, J_GENERAL)), ratio_sigma=0.3)
    l, _, P = prior.mean_and_covariance()
    r, D = moment_ratios(l)
    G = D / r[:, None]
    np.testing.assert_allclose(G @ P[:2, :2] @ G.T, np.eye(2) * np.log1p(0.3) ** 2, atol=1e-12)
    np.testing.assert_allclose(np.sqrt(np.diag(P[2:, 2:])), np.deg2rad(10.0), rtol=1e-12)


@pytest.mark.parametrize(
    "bad, match",
    [
        ([1.0, 1.0, 3.0], "triangle"),
        ([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], "symmetric"),
        ([1.0, -1.0, 1.0], "positive definite"),
        ([1.0, np.nan, 1.0], "non-finite"),
    ],
)
def test_bad_inertia_is_rejected_by_name(bad, match):
    with pytest.raises(InputError, match=match):
        params_from_inertia(bad)


# ---- dynamics --------------------------------------------------------------------------------
def _augmented_case():
    l, qtp = params_from_inertia(J_GENERAL)
    q0 = rot.quat_normalize(np.array([0.9, 0.1, -0.3, 0.2]))
    w0 = np.deg2rad([2.0, -1.5, 1.0])
    return l, qtp, q0, w0


def test_augmented_propagation_against_solve_ivp_of_the_full_nonlinear_dynamics():
    """State after 300 s against solve_ivp of J dw/dt = -w x J w with the full tensor, and the
    STM's prediction of perturbed inertia against perturbed solve_ivp runs (second order)."""
    l, qtp, q0, w0 = _augmented_case()
    T = 300.0

    def ivp(q, w, J):
        Ji = np.linalg.inv(J)

        def f(_, y):
            return np.r_[
                0.5 * rot.quat_multiply(y[:4], np.r_[0.0, y[4:]]),
                -Ji @ np.cross(y[4:], J @ y[4:]),
            ]

        y = solve_ivp(f, (0, T), np.r_[q, w], rtol=1e-12, atol=1e-14).y[:, -1]
        return y[:4] / np.linalg.norm(y[:4]), y[4:]

    J, dJ = inertia_tensor(l, qtp), inertia_partials(l, qtp)
    q, w, Phi = q0, w0, np.eye(11)
    for _ in range(300):
        q, w, Phi_k = propagate_attitude_euler(q, w, inertia_tensor(l, qtp), 1.0, dJ=dJ)
        dJ = inertia_partials(l, qtp)
        Phi = Phi_k @ Phi
    q_t, w_t = ivp(q0, w0, J)
    assert rot.rotation_angle(rot.quat_multiply(rot.quat_conj(q), q_t)) < 1e-7  # RK4
    np.testing.assert_allclose(w, w_t, atol=1e-9)

    def residual(scale):
        p = scale * np.array([0.02, -0.015, np.deg2rad(0.3), np.deg2rad(-0.2), np.deg2rad(0.25)])
        qp, wp = ivp(q0, w0, inertia_tensor(*apply_inertia_error(l, qtp, p)))
        x = np.r_[rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q), qp)), wp - w]
        return np.linalg.norm(x - Phi[:6, 6:] @ p), np.linalg.norm(x)

    (r1, n1), (r2, _) = residual(1.0), residual(0.1)
    assert r1 < 5e-2 * n1
    assert 30 < r1 / r2 < 300  # second order: the linear part is exact


def test_filter_gravity_gradient_model_against_the_truths_torque_on_an_orbit():
    """The filter's Euler model with the gravity-gradient torque (`transition` inputs from the
    chief and the camera's RTN, 1 s steps) against solve_ivp of J dw/dt = -w x J w + tau with
    the truth's torque (`simulation.attitude.gravity_gradient_torque`) and the radial following
    a Keplerian orbit: 10 min of a spin near the intermediate axis; servicer = camera =
    inertial axes."""
    from spacepose.navigation.mekf import gravity_gradient_input
    from spacepose.orbits import MU_EARTH, rtn_matrix

    J = np.diag([1.2, 1.6, 2.3])
    q0 = rot.quat_normalize(np.array([0.9, 0.1, -0.3, 0.2]))
    w0 = np.deg2rad([0.05, 2.5, 0.06])
    T = 600.0

    def f(t, y):
        r_i, _ = CHIEF.propagate(t).to_cartesian()
        r_b = rot.dcm_from_quat(y[:4] / np.linalg.norm(y[:4])).T @ r_i
        tau = gravity_gradient_torque(r_b, J, MU_EARTH)
        w = y[4:]
        return np.r_[
            0.5 * rot.quat_multiply(y[:4], np.r_[0.0, w]),
            np.linalg.solve(J, tau - np.cross(w, J @ w)),
        ]

    y = solve_ivp(f, (0, T), np.r_[q0, w0], rtol=1e-11, atol=1e-13).y[:, -1]
    q_true = y[:4] / np.linalg.norm(y[:4])

    def run(with_gg):
        q, w = q0, w0
        for k in range(int(T)):
            chief = CHIEF.propagate(float(k))
            geom = ServicerGeometry(chief=chief, R_c_rtn=rtn_matrix(*chief.to_cartesian()).T)
            gg = gravity_gradient_input(geom) if with_gg else None
            q, w, _ = propagate_attitude_euler(q, w, J, 1.0, gg_s=gg)
        return rot.rotation_angle(rot.quat_multiply(rot.quat_conj(q), q_true))

    free, modelled = run(False), run(True)
    assert free > np.deg2rad(0.1)  # measured 0.17 deg: the torque matters on this spin
    assert modelled < 1e-2 * free  # measured 4e-4 deg (the radial held over each 1 s step)


def test_gravity_gradient_torque_against_a_point_mass_sum():
    """tau = 3 mu/r^5 (r x J r) against sum_i m_i rho_i x g(r + rho_i) for a cloud of points."""
    rng = np.random.default_rng(4)
    mu = 3.986004418e14
    pts = rng.normal(size=(400, 3)) * [0.6, 0.4, 0.25]
    pts -= pts.mean(axis=0)
    m = np.full(len(pts), 40.0 / len(pts))
    J = np.einsum(
        "i,ijk->jk",
        m,
        (pts**2).sum(1)[:, None, None] * np.eye(3) - pts[:, :, None] * pts[:, None, :],
    )
    r = np.array([5.1e6, -3.2e6, 3.9e6])
    g = -mu * (r + pts) / np.linalg.norm(r + pts, axis=1, keepdims=True) ** 3
    tau_sum = np.sum(np.cross(pts, m[:, None] * g), axis=0)
    tau = gravity_gradient_torque(r, J, mu)
    assert np.linalg.norm(tau) > 1e-8
    np.testing.assert_allclose(tau, tau_sum, rtol=1e-5, atol=1e-6 * np.linalg.norm(tau))


# ---- adaptive noise --------------------------------------------------------------------------
def test_noise_sensitivities_equal_finite_differences_of_the_covariance():
    """dP/dlambda_j carried through predictions and scalar updates equals the central difference
    of the covariance with respect to the noise scale (the Joseph form at the optimal gain)."""
    from spacepose.camera import load_camera
    from spacepose.models import load_wireframe

    geom = ServicerGeometry(
        chief=CHIEF, R_c_rtn=np.array([[0.0, 0, -1], [1.0, 0, 0], [0, -1.0, 0]])
    )
    prior = InertiaPrior(tuple(map(tuple, J_GENERAL)))
    cfg = FilterConfig(
        attitude_dynamics="euler",
        estimate_inertia=True,
        adaptive_noise=True,
        inertia_excitation_deg=0.0,  # exact at the optimal gain: no consider states here
        # a rotational noise large enough to stand out of P's round-off in the differences
        alpha_noise_euler_rad_s2=1e-4,
        # a small inertia walk: the central differences' large step (below) is second-order
        # accurate only while the noise sources dominate P's growth (2 % off at 3e-3)
        inertia_walk=3e-4,
    )
    q_c_t = rot.quat_normalize(np.array([0.8, 0.3, -0.4, 0.3]))
    t_c = np.array([0.1, -0.2, 8.0])
    model, cam = load_wireframe("tango"), load_camera("prisma")
    from spacepose.navigation import predicted_pose

    def lines_at(st_, k):
        # noise-free lines at the filter's own pose: zero innovations keep the state trajectory
        # (and so every linearisation) independent of the noise scale, as dP assumes
        from spacepose.lines import line_normals_from_pixels
        from spacepose.models import visible_segments

        q, t = predicted_pose(st_, geom)
        vis = visible_segments(model, rot.dcm_from_quat(q), t, cam, min_length_px=20.0)
        idx = np.random.default_rng(k).choice(len(vis.edge_index), size=4, replace=False)
        seg = model.segments()[vis.edge_index[idx]]
        return line_normals_from_pixels(
            vis.uv1[idx], vis.uv2[idx], cam, 1.0, seg[:, 0], seg[:, 1], vis.edge_index[idx]
        )

    def run(scale):
        # a well-conditioned prior (mm/s velocity): finite differences need P to full precision
        st_ = initialize_state(
            0.0,
            q_c_t,
            t_c,
            geom,
            omega_c=np.deg2rad([2, -1, 1.5]),
            inertia_prior=prior,
            sigma_vel_c=(2e-3, 2e-3, 2e-3),
        )
        st_ = predict(st_, geom, 0.0, cfg)
        from dataclasses import replace

        from spacepose.navigation.adaptive import new_adaptive_noise

        st_ = replace(st_, adapt=new_adaptive_noise(17, 0.0))
        st_ = replace(st_, adapt=replace(st_.adapt, log_scale=np.log(scale)))
        for k in range(3):
            st_ = predict(st_, geom, 1.0, cfg)
            recs = []
            meas = lines_at(st_, k)
            _, P, _, _ = _sequential_pass(st_, geom, meas, cfg, np.zeros(17), None, recs)
            ad = adapt_after_update(st_.adapt, recs, st_.t, cfg, use_score=False)
            st_ = replace(st_, P=P, adapt=ad)
        return st_

    base = run(np.array([1.0, 1.0]))
    for j in range(2):
        # a large step: P spans ~12 orders of magnitude, so a small one drowns in round-off
        # (measured: relative error 0.5 at 1e-4, 2e-3 at 0.05, 3e-4 / 4e-3 at 0.2)
        e = np.zeros(2)
        e[j] = 0.2
        num = (run(1.0 + e).P - run(1.0 - e).P) / (2 * e[j])
        assert np.abs(num).max() > 0
        assert np.abs(base.adapt.dP[j] - num).max() < 1e-2 * np.abs(num).max()


def test_adaptive_scale_stays_in_its_bounds_and_reacts_to_inflated_innovations():
    from spacepose.navigation.adaptive import new_adaptive_noise

    cfg = FilterConfig(adaptive_noise=True, adapt_min=0.1, adapt_max=10.0)
    ad = new_adaptive_noise(3, 0.0)
    # source 0 acts on the first component only, source 1 on the second
    ad = type(ad)(
        ad.log_scale, ad.info, np.stack([np.diag([1.0, 0, 0]), np.diag([0, 1.0, 0])]), 0.0
    )
    h0, h1, k0 = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.zeros(3)
    rng = np.random.default_rng(0)
    for k in range(300):  # innovations of source 0 at 5 sigma, of source 1 nominal
        recs = [(h0, k0, 2.0, 5.0 * np.sqrt(2.0)), (h1, k0, 2.0, rng.normal(0, np.sqrt(2.0)))]
        ad = adapt_after_update(ad, recs, float(k), cfg, True)
    assert np.isclose(ad.scale[0], 10.0)
    assert 0.5 < ad.scale[1] < 2.0
    for k in range(300, 3300):  # innovations far below their sigma (slower: it learnt a lot)
        ad = adapt_after_update(ad, [(h0, k0, 2.0, 0.0), (h1, k0, 2.0, 0.0)], float(k), cfg, True)
    assert np.all(ad.scale < 0.2) and np.all(ad.scale >= 0.1)


# ---- model inertia ---------------------------------------------------------------------------
def test_model_inertia_of_a_closed_box_is_the_box_formula_and_tango_includes_its_panel():
    from spacepose.models import load_wireframe
    from spacepose.models.mass import box_inertia_unit, model_inertia

    J, how = model_inertia(load_wireframe("tango"))
    assert how == "closed mesh"
    body = box_inertia_unit((0.56, 0.55, 0.30))
    # the panel (0.75 m along y) raises the moments about x and z relative to the body box
    assert J[0, 0] > body[0, 0] and J[2, 2] > body[2, 2]
    assert np.all(np.linalg.eigvalsh(J) > 0)


# ---- closed loops ----------------------------------------------------------------------------
TWO_BODY = dict(TWO_BODY_TRUTH)


@pytest.fixture(scope="module")
def tumble_run():
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import load_scenario, with_overrides

    sc = with_overrides(load_scenario("tumble_box"), {"duration_s": 1000.0, **TWO_BODY})
    return run_scenario(sc)


def test_general_tumble_learns_its_inertia_and_stays_consistent(tumble_run):
    """Prior from the Tango model's geometry (15-39 % off the truth's ratios): the filter learns
    the ratios and axes, and its errors stay inside its 3-sigma bounds."""
    s = tumble_run.summary
    inertia = s["inertia"]
    assert max(abs(x) for x in inertia["ratios_prior_error_relative"]) > 0.3
    assert max(abs(x) for x in inertia["ratios_error_relative"]) < 0.03  # after 1000 s
    err = np.abs(
        np.array(inertia["ratios_estimate"]) - inertia["ratios_truth_about_estimated_axes"]
    )
    # the ratios' own sigma is optimistic while they are being learnt (measured 2-4 sigma after
    # 700-1000 s here; the Monte Carlo reports their NEES): checked loosely, the pose strictly
    assert np.all(err < 5 * np.array(inertia["ratios_sigma"]))
    # the axes inside their 3-sigma (1.5-2.1 deg after 1000 s with the default walk of 3e-3,
    # which keeps the EKF from over-counting what it learns; 0.3 deg with 3e-4, optimistic on
    # random tumbles: docs/navigation.md, "Over-confident inertia")
    assert np.all(np.array(inertia["axes_error_deg"]) < 3 * np.array(inertia["axes_sigma_deg"]))
    assert max(inertia["axes_error_deg"]) < 3.0
    run = tumble_run.run
    late = run.t_s >= run.t_s[-1] - 300.0
    assert np.rad2deg(np.sqrt(np.mean(np.sum(run.e_r[late] ** 2, axis=1)))) < 1.0
    assert s["within_3sigma"]["attitude"] > 0.95 and s["within_3sigma"]["position"] > 0.95
    assert 0.7 < s["mean_nis"] < 1.3


def test_pure_spin_leaves_the_ratios_at_their_prior():
    """roe3 (a spin about a principal axis): the ratios are unobservable; their estimate and
    covariance stay at the prior and the attitude is as good as the constant-rate model's."""
    from spacepose.analysis.run import run_scenario, settings_from_scenario
    from spacepose.simulation import load_scenario, with_overrides

    sc = with_overrides(load_scenario("roe3"), {"duration_s": 400.0, **TWO_BODY})
    run = run_scenario(sc).run
    np.testing.assert_allclose(run.inertia_ratios[-1], run.inertia_ratios[0], rtol=1e-6)
    # their covariance is the prior's plus the random walk's, exactly: no update and no
    # transition touches a consider state
    settings = settings_from_scenario(sc)
    _, _, P_prior = settings.inertia_prior.mean_and_covariance()
    st = run.final_state
    T = st.t - run.t_s[0]
    expected = P_prior + settings.filter.inertia_walk**2 * T * np.eye(5)
    np.testing.assert_allclose(st.P[st.inertia_slice, st.inertia_slice], expected, atol=1e-12)
    assert np.all(np.isfinite(run.e_r)) and np.rad2deg(np.abs(run.e_r[-100:])).max() < 2.0


def test_consider_states_keep_value_and_covariance_while_euler_is_off():
    """With the Euler model off (a principal-axis spin), an update leaves the inertia states and
    their covariance block unchanged even when they are correlated with the attitude (learnt
    during an earlier tumble): Schmidt-Kalman consider states."""
    from dataclasses import replace

    from spacepose.camera import load_camera
    from spacepose.lines import line_normals_from_pixels
    from spacepose.models import load_wireframe, visible_segments

    geom = ServicerGeometry(
        chief=CHIEF, R_c_rtn=np.array([[0.0, 0, -1], [1.0, 0, 0], [0, -1.0, 0]])
    )
    q_c_t = rot.quat_normalize(np.array([0.8, 0.3, -0.4, 0.3]))
    t_c = np.array([0.1, -0.2, 8.0])
    st = initialize_state(
        0.0, q_c_t, t_c, geom, inertia_prior=InertiaPrior(tuple(map(tuple, J_GENERAL)))
    )
    P = st.P.copy()
    C = 0.08 * np.sqrt(np.outer(np.diag(P)[6:12], np.diag(P)[12:]))  # attitude/rate-inertia
    P[6:12, 12:], P[12:, 6:12] = C, C.T
    np.linalg.cholesky(P)  # still a covariance (no positive-definiteness repair below)
    st = replace(st, P=P, euler_active=False)
    model, cam = load_wireframe("tango"), load_camera("prisma")
    R = rot.dcm_from_quat(rot.quat_multiply(rot.quat_from_rotvec(np.deg2rad([2, -1, 1])), q_c_t))
    vis = visible_segments(model, R, t_c, cam, min_length_px=20.0)
    seg = model.segments()[vis.edge_index[:4]]
    meas = line_normals_from_pixels(vis.uv1[:4], vis.uv2[:4], cam, 1.0, seg[:, 0], seg[:, 1])
    new, stats = update_lines(
        st, geom, meas, FilterConfig(attitude_dynamics="euler", estimate_inertia=True)
    )
    assert stats.used > 0 and not np.allclose(new.q_s_t, st.q_s_t)  # the attitude did move
    np.testing.assert_array_equal(new.inertia_l, st.inertia_l)
    np.testing.assert_array_equal(new.q_t_p, st.q_t_p)
    np.testing.assert_allclose(new.P[12:, 12:], st.P[12:, 12:], rtol=1e-12, atol=0)
    # with the Euler model on, the same update does move them
    on, _ = update_lines(
        replace(st, euler_active=True),
        geom,
        meas,
        FilterConfig(attitude_dynamics="euler", estimate_inertia=True),
    )
    assert not np.allclose(on.inertia_l, st.inertia_l)


# ---- the inertia walk at a high information rate ------------------------------------------------
def test_image_loop_raises_the_inertia_walk_to_its_floor():
    from spacepose.navigation.image_loop_params import ImageLoopParams

    p = ImageLoopParams()
    assert p.filter_config(FilterConfig(inertia_walk=3e-4), 1.0).inertia_walk == 3e-3
    assert p.filter_config(FilterConfig(inertia_walk=1e-2), 1.0).inertia_walk == 1e-2
    off = ImageLoopParams(inertia_walk_min=0.0)
    assert off.filter_config(FilterConfig(inertia_walk=3e-4), 1.0).inertia_walk == 3e-4
    with pytest.raises(InputError, match="inertia_walk_min"):
        ImageLoopParams(inertia_walk_min=-1.0)


@pytest.mark.parametrize("walk, honest", [(3e-4, False), (3e-3, True)])
def test_intermediate_axis_inertia_at_the_image_loops_information_rate(walk, honest):
    """Simulated lines at the image loop's rate (10 lines at 1 px), a spin near the
    intermediate axis through two flips (1500 s): with the scenario's walk the ratios end
    5.7 sigma off (measured; the 12-seed campaign's NEES median 15.9), with the image loop's
    floor within 3 sigma. Measured with the full force model."""
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import load_scenario, with_overrides

    sc = with_overrides(
        load_scenario("intermediate_axis"),
        {
            "duration_s": 1500.0,
            "measurements.lines": 10,
            "measurements.pixel_noise_px": 1.0,
            "filter.inertia_walk": walk,
            # the walk's effect alone: with the bank this case picks a rod at 222 s and ends
            # with the axes 3.2 sigma off (docs/navigation.md, "Inertia bank")
            "filter.inertia_bank": False,
        },
    )
    i = run_scenario(sc).summary["inertia"]
    z = np.abs(np.subtract(i["ratios_estimate"], i["ratios_truth_about_estimated_axes"]))
    z = z / np.asarray(i["ratios_sigma"])
    z_axes = np.asarray(i["axes_error_deg"]) / np.asarray(i["axes_sigma_deg"])
    assert max(abs(x) for x in i["ratios_error_relative"]) < 0.05  # learnt in both cases
    if honest:
        assert z.max() < 3.0 and z_axes.max() < 3.0
    else:
        assert z.max() > 4.0


def test_log_second_moments_stay_physical():
    """An update that would take the body into a rod (s1, s2 -> 0, moment ratios in the
    thousands, as one random tumble did) is held at s_i / s3 = 1e-2; inside the bound the
    reset is the plain sum."""
    from spacepose.navigation.inertia import L_BOUND, inertia_tensor

    l, q = np.array([-4.0, -4.2]), np.array([1.0, 0.0, 0.0, 0.0])
    l2, _ = apply_inertia_error(l, q, np.array([-3.0, -5.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(l2, [-L_BOUND, -L_BOUND])
    J = inertia_tensor(l2, q)
    assert np.all(np.linalg.eigvalsh(J) > 0)
    l3, _ = apply_inertia_error(np.array([0.1, -0.2]), q, np.array([0.3, 0.4, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(l3, [0.4, 0.2])
