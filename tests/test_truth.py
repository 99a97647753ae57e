"""Ground truth: brahe orbits (vs Kepler, vs a tighter run), ROE, attitude and pose consistency."""

from __future__ import annotations

import numpy as np
import pytest

from spacepose.errors import InputError
from spacepose.orbits import KeplerianElements, roe_from_elements, rtn_matrix
from spacepose.rotations import dcm_from_quat, quat_conj, quat_multiply, rotvec_from_quat
from spacepose.simulation import load_scenario, propagate_orbits, simulate_truth, with_overrides
from spacepose.simulation.attitude import (
    angular_momentum_inertial,
    kinetic_energy,
    make_sign_continuous,
    propagate_torque_free,
)
from spacepose.simulation.scenario import TWO_BODY_TRUTH
from spacepose.simulation.truth import brahe_epoch, initial_states, osculating_elements

TWO_BODY = dict(TWO_BODY_TRUTH)


@pytest.fixture(scope="module")
def roe3():
    return load_scenario("roe3")


@pytest.fixture(scope="module")
def truth(roe3):
    """Full force model, one orbit at 1 s (~2 s)."""
    return simulate_truth(roe3)


@pytest.fixture(scope="module")
def progress_calls(roe3):
    calls = []
    s = with_overrides(roe3, {"duration_s": 50.0, **TWO_BODY})
    simulate_truth(s, progress=calls.append)
    return calls


def test_shapes_and_readonly(truth, roe3):
    n = roe3.n_steps
    assert len(truth) == n == 5927
    np.testing.assert_array_equal(truth.t_s, roe3.times)
    for name in ("r_s_i", "v_s_i", "r_t_i", "v_t_i", "rho_rtn", "rho_dot_rtn", "omega_t", "t_c"):
        assert getattr(truth, name).shape == (n, 3), name
    for name in ("q_i_s", "q_i_t", "q_s_t", "q_c_t", "q_c_rtn"):
        q = getattr(truth, name)
        assert q.shape == (n, 4), name
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
        assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0), f"{name} not sign-continuous"
    assert truth.roe.shape == truth.servicer_elements.shape == (n, 6)
    assert truth.R_c_rtn.shape == (n, 3, 3) and truth.sun_i.shape == (n, 3)
    with pytest.raises(ValueError):
        truth.t_c[0, 0] = 1.0
    s = truth.at(-1)
    assert s.t_s == truth.t_s[-1] and s.q_c_t.shape == (4,)
    np.testing.assert_array_equal(s.t_c, truth.t_c[-1])
    with pytest.raises(InputError):
        truth.at(n)
    np.testing.assert_allclose(np.linalg.norm(truth.sun_i, axis=1), 1.0)
    assert np.all((truth.illumination_t >= 0) & (truth.illumination_t <= 1))
    assert truth.mu == pytest.approx(3.986004415e14) and truth.epoch == roe3.epoch


def test_progress_is_monotonic_and_ends_at_one(progress_calls):
    assert progress_calls and progress_calls[-1] == 1.0
    assert np.all(np.diff(progress_calls) >= 0) and 0.0 <= progress_calls[0] <= 1.0


def test_epoch_conversion(roe3):
    ep = brahe_epoch(roe3)
    assert str(ep).startswith("2011-06-01 00:00:00.000 UTC")
    assert (brahe_epoch("2011-06-01T00:00:10.5Z") - ep) == pytest.approx(10.5)


def test_two_body_truth_equals_kepler(roe3):
    """All perturbations off: brahe's point mass vs KeplerianElements.propagate, one orbit.

    brahe's point mass uses GM = 3.986004415e14 (Truth.mu); with orbits.MU_EARTH (…418e14) the
    same comparison drifts by ~7 cm over the orbit, hence mu=truth.mu.
    """
    s = with_overrides(roe3, TWO_BODY)
    tr = simulate_truth(s)
    _, _, _, _, chief, deputy = initial_states(s)
    for elements, r_truth, v_truth in ((chief, tr.r_s_i, tr.v_s_i), (deputy, tr.r_t_i, tr.v_t_i)):
        err_r = err_v = 0.0
        for k in range(0, len(tr), 7):
            r, v = elements.propagate(tr.t_s[k], tr.mu).to_cartesian(tr.mu)
            err_r = max(err_r, np.linalg.norm(r - r_truth[k]))
            err_v = max(err_v, np.linalg.norm(v - v_truth[k]))
        assert err_r < 1e-3, err_r  # measured ~1e-6 m
        assert err_v < 1e-6, err_v
    # two-body ROE stay constant except dlambda (-1.5 n t da)
    a = s.servicer.orbit.a_m
    n = chief.mean_motion
    drift = tr.roe[:, 1] - tr.roe[0, 1]
    np.testing.assert_allclose(drift * a, -1.5 * n * tr.t_s * tr.roe[0, 0] * a, atol=1e-4)
    np.testing.assert_allclose(
        (tr.roe[:, [0, 2, 3, 4, 5]] - tr.roe[0, [0, 2, 3, 4, 5]]) * a, 0, atol=1e-4
    )


def test_initial_roe_recovered(truth, roe3):
    a = roe3.servicer.orbit.a_m
    ks = KeplerianElements.from_cartesian(truth.r_s_i[0], truth.v_s_i[0], truth.mu)
    kt = KeplerianElements.from_cartesian(truth.r_t_i[0], truth.v_t_i[0], truth.mu)
    roe_m = roe3.target.roe_m.as_array()
    scale = np.linalg.norm(roe_m)  # 3.8 m
    # float64 limit: angles near 2 pi carry eps(2 pi) = 9e-16 rad, i.e. a * eps = 6e-9 m per
    # element; measured 4.8e-9 m on dlambda = 1.3e-9 of |roe|, 1e-9 m or less on the others.
    for roe in (roe_from_elements(ks, kt) * a, truth.roe[0] * a):
        err = np.abs(roe - roe_m)
        assert err.max() < 1e-8 and err.max() < 2e-9 * scale, err
        assert np.delete(err, 1).max() < 1e-9 * scale, err
    np.testing.assert_allclose(truth.servicer_elements[0], ks.to_array(), rtol=1e-12, atol=1e-12)


def test_vectorised_elements_match_orbits(truth):
    k = np.arange(0, len(truth), 311)
    el = osculating_elements(truth.r_t_i[k], truth.v_t_i[k], truth.mu)
    for row, kk in zip(el, k, strict=True):
        ref = KeplerianElements.from_cartesian(truth.r_t_i[kk], truth.v_t_i[kk], truth.mu)
        d = row - ref.to_array()
        d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi  # angles: compare modulo 2 pi
        np.testing.assert_allclose(d / [ref.a, 1, 1, 1, 1, 1], 0.0, atol=1e-12)
        assert np.all((row[3:] >= 0) & (row[3:] < 2 * np.pi))
        chief = KeplerianElements(*truth.servicer_elements[kk])
        deputy = KeplerianElements(*truth.target_elements[kk])
        np.testing.assert_allclose(truth.roe[kk], roe_from_elements(chief, deputy), atol=1e-15)


def test_relative_motion_stepping_error_below_1mm(roe3, truth):
    """RK4 stepped onto each 1 s output vs DP54 (1e-13 tolerance, steps <= 1 s): < 1 mm."""
    tight = propagate_orbits(roe3, integrator="dp54", tolerance=1e-13)
    d_rho = (truth.r_t_i - truth.r_s_i) - (tight.r_t_i - tight.r_s_i)
    d_vel = (truth.v_t_i - truth.v_s_i) - (tight.v_t_i - tight.v_s_i)
    assert np.abs(d_rho).max() < 1e-3  # measured ~2e-7 m
    assert np.abs(d_vel).max() < 1e-6
    assert np.abs(truth.r_s_i - tight.r_s_i).max() < 1e-3


def test_output_step_with_substeps(roe3, truth):
    """step_s = 10 s with 1 s RK4 sub-steps lands on the same states as the 1 s run."""
    s = with_overrides(roe3, {"step_s": 10.0, "measurements.interval_s": 10.0, "duration_s": 600.0})
    o = propagate_orbits(s)
    assert len(o.t_s) == 61 and o.t_s[-1] == 600.0
    np.testing.assert_allclose(o.r_t_i, truth.r_t_i[:601:10], rtol=0, atol=1e-6)
    np.testing.assert_allclose(o.r_s_i, truth.r_s_i[:601:10], rtol=0, atol=1e-6)


def test_relative_state_in_rtn(truth):
    for k in (0, 1234, len(truth) - 1):
        C = rtn_matrix(truth.r_s_i[k], truth.v_s_i[k])
        np.testing.assert_allclose(
            truth.rho_rtn[k], C @ (truth.r_t_i[k] - truth.r_s_i[k]), atol=1e-9
        )
    # rho_dot is the rotating-frame derivative of rho (central differences, 1 s)
    fd = (truth.rho_rtn[2:] - truth.rho_rtn[:-2]) / 2.0
    np.testing.assert_allclose(fd, truth.rho_dot_rtn[1:-1], atol=2e-7)


def test_servicer_boresight_follows_rtn(truth, roe3):
    b = np.array(roe3.camera.boresight_rtn)
    d = np.array(roe3.camera.image_down_rtn)
    R_i_s = dcm_from_quat(truth.q_i_s)
    for k in range(len(truth)):
        C = rtn_matrix(truth.r_s_i[k], truth.v_s_i[k])  # R_rtn_i
        R_rtn_s = C @ R_i_s[k]
        assert np.abs(R_rtn_s[:, 2] - b).max() < 1e-9
        assert np.abs(R_rtn_s[:, 1] - d).max() < 1e-9
    # servicer inertial rate: orbit rate about N (+ tiny radial part), consistent with q_i_s
    dq = quat_multiply(quat_conj(truth.q_i_s[:-2]), truth.q_i_s[2:])
    w_fd = rotvec_from_quat(dq) / 2.0
    np.testing.assert_allclose(w_fd, truth.w_s[1:-1], rtol=0, atol=1e-10)


def _rate_fd(q: np.ndarray) -> np.ndarray:
    """Body rate from a 1 s quaternion series: symmetric rotation vector over k -+ m expressed in
    the frame at k, Richardson-extrapolated over m = 1, 2 (the Magnus term ~h^2 w x dw/dt,
    ~1e-6 rad/s here, cancels; residual ~1e-9 rad/s). Rows 2..N-3."""

    def est(m):
        a, b, c = q[: -2 * m], q[2 * m :], q[m:-m]
        dq = quat_multiply(quat_conj(a), b)
        half = dcm_from_quat(quat_multiply(quat_conj(a), c))
        return np.einsum("nji,nj->ni", half, rotvec_from_quat(dq)) / (2.0 * m)

    return (4.0 * est(1)[1:-1] - est(2)) / 3.0


def test_target_attitude_initial_conditions(truth, roe3):
    q0 = np.array(roe3.target.attitude.q_s_t)
    assert abs(abs(truth.q_s_t[0] @ q0) - 1.0) < 1e-12
    np.testing.assert_allclose(truth.omega_t[0], roe3.target.attitude.omega_t0, atol=1e-15)
    # omega_t is the relative rate in target axes: dq_s_t/dt = 0.5 q_s_t * [0, omega_t]
    np.testing.assert_allclose(_rate_fd(truth.q_s_t), truth.omega_t[2:-2], rtol=0, atol=1e-8)
    np.testing.assert_allclose(_rate_fd(truth.q_i_t), truth.w_t[2:-2], rtol=0, atol=1e-8)
    # the tumble is not a pure spin: omega_t varies by a few tenths of a deg/s over the orbit
    spread = np.degrees(truth.omega_t.max(0) - truth.omega_t.min(0))
    assert 0.3 < spread[1] < 1.5


def test_torque_free_conservation_with_gravity_gradient_off(roe3):
    sc = with_overrides(roe3, {"duration_s": 1500.0, "truth.gravity_gradient": False})
    tr = simulate_truth(sc)
    J = roe3.target.spacecraft.inertia
    H = angular_momentum_inertial(tr.q_i_t, tr.w_t, J)
    E = kinetic_energy(tr.w_t, J)
    assert np.abs(H - H[0]).max() / np.linalg.norm(H[0]) < 1e-9
    assert np.abs(E / E[0] - 1.0).max() < 1e-9


def test_gravity_gradient_is_on_at_high_fidelity_and_changes_momentum_by_its_torque(truth, roe3):
    """dH_i/dt = R_i_t tau_gg: the momentum change over the orbit equals the integral of the
    independently computed torque (trapezoid on the 1 s output grid)."""
    from spacepose.simulation.attitude import gravity_gradient_torque

    assert roe3.truth.gravity_gradient_on
    assert not with_overrides(roe3, TWO_BODY).truth.gravity_gradient_on  # off in two-body mode
    J = roe3.target.spacecraft.inertia
    H = angular_momentum_inertial(truth.q_i_t, truth.w_t, J)
    R_i_t = dcm_from_quat(truth.q_i_t)
    r_t = np.einsum("nji,nj->ni", R_i_t, truth.r_t_i)
    tau_i = np.einsum("nij,nj->ni", R_i_t, gravity_gradient_torque(r_t, J, truth.mu))
    dt = np.diff(truth.t_s)[:, None]
    integral = np.vstack([np.zeros(3), np.cumsum(0.5 * (tau_i[1:] + tau_i[:-1]) * dt, axis=0)])
    change = H - H[0]
    assert np.abs(change).max() > 1e-6 * np.linalg.norm(H[0])  # the torque does act
    assert np.abs(change - integral).max() < 1e-3 * np.abs(change).max()


def test_torque_free_general_inertia():
    """Full (non-diagonal) inertia, fast asymmetric tumble: momentum and energy conserved."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    Q, _ = np.linalg.qr(A)
    J = Q @ np.diag([1.0, 1.7, 2.2]) @ Q.T
    t = np.linspace(0.0, 600.0, 601)
    q, w = propagate_torque_free([0.3, -0.2, 0.9, 0.1], [0.2, -0.1, 0.15], J, t)
    H = angular_momentum_inertial(q, w, J)
    E = kinetic_energy(w, J)
    assert np.abs(H - H[0]).max() / np.linalg.norm(H[0]) < 1e-9
    assert np.abs(E / E[0] - 1.0).max() < 1e-9
    with pytest.raises(InputError):
        propagate_torque_free([1, 0, 0, 0], [0, 0, 0], -J, t)
    with pytest.raises(InputError):
        propagate_torque_free([1, 0, 0, 0], [0, 0, 0], J, t[::-1])


def test_pose_consistent_with_relative_motion(truth):
    # t_c = R_c_rtn rho_rtn = R_c_i (r_t - r_s) (camera = servicer frame, at its CM)
    np.testing.assert_allclose(
        truth.t_c, np.einsum("nij,nj->ni", truth.R_c_rtn, truth.rho_rtn), atol=1e-12
    )
    R_s_i = np.swapaxes(dcm_from_quat(truth.q_i_s), 1, 2)
    np.testing.assert_allclose(
        truth.t_c, np.einsum("nij,nj->ni", R_s_i, truth.r_t_i - truth.r_s_i), atol=1e-8
    )
    np.testing.assert_allclose(dcm_from_quat(truth.q_c_rtn), truth.R_c_rtn, atol=1e-15)
    # q_c_t = q_c_s q_s_t with q_c_s = 1, and = conj(q_i_s) q_i_t
    R_c_t = dcm_from_quat(truth.q_c_t)
    np.testing.assert_allclose(R_c_t, dcm_from_quat(truth.q_s_t), atol=1e-15)
    np.testing.assert_allclose(R_c_t, R_s_i @ dcm_from_quat(truth.q_i_t), atol=1e-12)
    # the target stays in front of the camera for roe3 (trailing, C3 = -T)
    assert np.all(truth.t_c[:, 2] > 1.0)


def test_sign_continuity_helper():
    q = np.array([[-1.0, 0, 0, 0], [0.9, 0.1, 0, 0], [-0.8, -0.2, 0, 0]])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    out = make_sign_continuous(q)
    assert out[0, 0] > 0 and np.all(np.einsum("ij,ij->i", out[1:], out[:-1]) > 0)
