"""The filter's process-noise and camera-mounting models against independent truth.

- Translational process noise: the discrete Q of `translational_noise` against a quadrature of
  the impulse response computed from real two-body orbits (a velocity impulse given to the
  target at time s inside the step, both spacecraft propagated with Kepler's equation to the
  end of the step, the ROE difference by central differences): no ROE STM, no first-order map.
- Camera mounting (R_c_s a rotation, r_cam_s a lever arm): the pose the filter predicts against
  the camera placed physically on the servicer and the initialiser's round trip (the
  measurement Jacobian with that mounting against central differences: tests/test_jacobians.py).
"""

import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.navigation import ServicerGeometry, initialize_state, predicted_pose
from spacepose.navigation.dynamics import impulse_map, translational_noise
from spacepose.navigation.mekf import FilterState, pose_covariance_camera
from spacepose.orbits import (
    KeplerianElements,
    elements_from_roe,
    roe_from_elements,
    rtn_matrix,
    stm_keplerian,
)

CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.3, 0.2)
ROE0 = np.array([0.0, -10.0, 0.0, 0.2, 0.3, 0.0]) / CHIEF.a  # 10 m behind, small e/i vectors


# ---- translational process noise -------------------------------------------------------------
def _roe_at_end(s: float, dv_rtn: np.ndarray, T: float) -> np.ndarray:
    """ROE at T of a target given the RTN velocity impulse dv_rtn at time s (two-body)."""
    deputy0 = elements_from_roe(CHIEF, ROE0)
    chief_s, deputy_s = CHIEF.propagate(s), deputy0.propagate(s)
    rc, vc = chief_s.to_cartesian()
    rd, vd = deputy_s.to_cartesian()
    vd = vd + rtn_matrix(rc, vc).T @ dv_rtn
    deputy_T = KeplerianElements.from_cartesian(rd, vd).propagate(T - s)
    return roe_from_elements(CHIEF.propagate(T), deputy_T)


def _impulse_response(s: float, T: float, h: float = 1e-3) -> np.ndarray:
    """(6,3) a*dROE(T) per m/s of RTN impulse at s: Phi(T, s) Gamma(s) from real orbits."""
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((_roe_at_end(s, e, T) - _roe_at_end(s, -e, T)) / (2 * h))
    return CHIEF.a * np.column_stack(cols)


def _quadrature_noise(T: float, q: float, nodes: int = 8) -> np.ndarray:
    x, w = np.polynomial.legendre.leggauss(nodes)
    s, w = 0.5 * T * (x + 1.0), 0.5 * T * w
    Q = np.zeros((6, 6))
    for si, wi in zip(s, w, strict=True):
        G = _impulse_response(si, T)
        Q += wi * q * (G @ G.T)
    return Q


def _relative_error(Q, Q_ref) -> float:
    """Largest error of any entry relative to sqrt(Q_ref_ii Q_ref_jj) (correlations too)."""
    d = np.sqrt(np.diag(Q_ref))
    return float(np.max(np.abs(Q - Q_ref) / np.outer(d, d)))


@pytest.mark.parametrize("T, tol", [(1.0, 1e-4), (10.0, 5e-4), (60.0, 5e-3)])
def test_translational_noise_matches_quadrature_of_real_impulse_responses(T, tol):
    q = 1e-10  # (1e-5 m/s^2)^2 / Hz
    Q_ref = _quadrature_noise(T, q)
    Q = translational_noise(CHIEF, stm_keplerian(CHIEF, T), T, q, CHIEF.a)
    assert _relative_error(Q, Q_ref) < tol
    np.testing.assert_allclose(Q, Q.T, atol=0)
    assert np.all(np.linalg.eigvalsh(Q) > 0)
    # scale: linear in the PSD and about q T (2/n)^2 in a*da (a tangential impulse dv changes
    # a by 2 dv / n to first order)
    n = CHIEF.mean_motion
    assert Q_ref[0, 0] == pytest.approx(q * T * (2 / n) ** 2, rel=0.05)
    Q2 = translational_noise(CHIEF, stm_keplerian(CHIEF, T), T, 4 * q, CHIEF.a)
    np.testing.assert_allclose(Q2, 4 * Q, rtol=1e-12)


def test_frozen_impulse_map_was_off_on_long_steps():
    """Regression: the impulse map taken at the start of the step for both trapezoid ends (the
    first implementation) is 11 % off after 60 s; the coupling through the STM matters too
    (Phi^T instead of Phi is 5 % off)."""
    T, q = 60.0, 1e-10
    Q_ref = _quadrature_noise(T, q)
    Phi = stm_keplerian(CHIEF, T)
    G = CHIEF.a * impulse_map(CHIEF)
    frozen = 0.5 * q * T * (G @ G.T + Phi @ G @ G.T @ Phi.T)
    assert _relative_error(frozen, Q_ref) > 0.05
    transposed = translational_noise(CHIEF, Phi.T, T, q, CHIEF.a)
    assert _relative_error(transposed, Q_ref) > 0.02
    assert translational_noise(CHIEF, np.eye(6), 0.0, q, CHIEF.a) == pytest.approx(np.zeros((6, 6)))


def test_impulse_map_against_real_orbits():
    """Gamma = M^-1 [0; I] against the ROE change of an impulse at the chief's current time."""
    G_num = _impulse_response(0.0, 0.0)
    # entries up to 1.9e3 m per m/s; the small ones differ by second-order terms only
    np.testing.assert_allclose(CHIEF.a * impulse_map(CHIEF), G_num, rtol=1e-4, atol=1e-2)


# ---- camera mounting -------------------------------------------------------------------------
R_C_RTN = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # boresight -T: target behind
R_C_S = rot.dcm_from_quat(rot.quat_from_rotvec(np.deg2rad([25.0, -40.0, 70.0])))
R_S_RTN = R_C_S.T @ R_C_RTN  # the servicer's attitude that points this camera along -T
R_CAM_S = np.array([0.35, -0.6, 0.9])  # camera centre in servicer axes (m)


def _mounted_geometry():
    return ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN, R_c_s=R_C_S, r_cam_s=R_CAM_S)


def _physical_points_c(roe, q_s_t, B_t):
    """Target points B_t in the camera frame from the physical layout: target CM at rho (RTN),
    its body axes R_rtn_t = R_rtn_s R_s_t, camera centre at R_rtn_s r_cam_s from the servicer CM
    and camera axes R_c_rtn. No filter code."""
    from spacepose.orbits import roe_to_rtn

    rho, _ = roe_to_rtn(roe, CHIEF)
    R_rtn_s = R_S_RTN.T
    X_rtn = rho + B_t @ (R_rtn_s @ rot.dcm_from_quat(q_s_t)).T - R_rtn_s @ R_CAM_S
    return X_rtn @ R_C_RTN.T


def _state(rng, roe=ROE0):
    P = np.diag(rng.uniform(0.5, 2.0, 12)) * 1e-4
    return FilterState(0.0, roe.copy(), rot.random_quaternion(rng), np.zeros(3), P, CHIEF.a)


def test_predicted_pose_places_the_camera_physically():
    rng = np.random.default_rng(3)
    geom = _mounted_geometry()
    B = rng.uniform(-0.5, 0.5, (5, 3))
    for _ in range(3):
        st = _state(rng)
        q_c_t, t_c = predicted_pose(st, geom)
        np.testing.assert_allclose(
            B @ rot.dcm_from_quat(q_c_t).T + t_c, _physical_points_c(st.roe, st.q_s_t, B), atol=1e-9
        )
    # the lever arm matters here: without it the points move by |r_cam_s| ~ 1.1 m
    q0, t0 = predicted_pose(st, ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN, R_c_s=R_C_S))
    assert np.linalg.norm(t0 - t_c) == pytest.approx(np.linalg.norm(R_CAM_S))


def test_initializer_round_trips_a_pose_with_a_mounted_camera():
    rng = np.random.default_rng(4)
    geom = _mounted_geometry()
    st = _state(rng)
    q_c_t, t_c = predicted_pose(st, geom)
    sig_att = np.deg2rad([1.0, 2.0, 5.0])
    init = initialize_state(0.0, q_c_t, t_c, geom, sigma_pos_c=(0.1, 0.2, 0.3), sigma_att_c=sig_att)
    q2, t2 = predicted_pose(init, geom)
    np.testing.assert_allclose(t2, t_c, atol=1e-9)
    assert rot.rotation_angle(rot.quat_multiply(rot.quat_conj(q2), q_c_t)) < 1e-9
    # the physical target position (not the camera-relative one) went into the ROE
    from spacepose.orbits import roe_to_rtn

    np.testing.assert_allclose(
        roe_to_rtn(init.roe, CHIEF)[0], roe_to_rtn(st.roe, CHIEF)[0], atol=1e-9
    )
    # the sigmas given about camera axes come back about camera axes
    C = pose_covariance_camera(init, geom)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), np.r_[0.1, 0.2, 0.3, sig_att], rtol=1e-6)
