"""Covariance bookkeeping against independent references, with fully correlated covariances
(position-attitude correlations are weak in the closed loops, so a bug that drops or flips them
passes the consistency tests):

- `predict`: P(t+dt) against F P F^T with F the Jacobian of predict's own state propagation by
  central differences of the 12-D error (no STM code), including ROE/attitude cross terms;
- the campaign's prior NEES recorder (`_PriorNees`) against e^T C^-1 e computed by hand.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from spacepose import rotations as rot
from spacepose.navigation import FilterConfig, ServicerGeometry, predict, predicted_pose
from spacepose.navigation.mekf import FilterState, _apply_error, pose_covariance_camera
from spacepose.orbits import KeplerianElements

CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.3, 0.2)
R_C_RTN = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
NO_NOISE = FilterConfig(
    accel_noise_m_s2=0.0,
    alpha_noise_rad_s2=0.0,
    dynamics="keplerian",
    rate_model="inertial",
    attitude_dynamics="constant_rate",
)


def _correlated(rng, n=12, scale=None):
    A = rng.normal(size=(n, n))
    C = A @ A.T + n * np.eye(n)
    d = np.sqrt(np.diag(C))
    C = C / np.outer(d, d)  # a correlation matrix with sizeable off-diagonal terms
    s = np.ones(n) if scale is None else np.asarray(scale)
    return C * np.outer(s, s)


def _error(ref: FilterState, other: FilterState) -> np.ndarray:
    """12-D error of `other` with respect to `ref` (other = ref (+) x)."""
    a = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(ref.q_s_t), other.q_s_t))
    return np.r_[ref.a_ref * (other.roe - ref.roe), a, other.omega_t - ref.omega_t]


def test_predicted_covariance_is_the_linearised_propagation_of_the_state():
    rng = np.random.default_rng(2)
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN, omega_s=np.deg2rad([0.0, 0.0, 0.063]))
    roe = np.array([0.0, -10.0, 0.0, 0.2, 0.3, 0.0]) / CHIEF.a
    scale = np.r_[[0.01, 1.0, 0.05, 0.05, 0.02, 0.02], np.deg2rad([1, 1, 1, 0.1, 0.1, 0.1])]
    st = FilterState(
        0.0, roe, rot.random_quaternion(rng), np.deg2rad([3.0, -1.0, 2.0]),
        _correlated(rng, scale=scale), CHIEF.a, "inertial",
    )  # fmt: skip
    dt = 5.0
    ref = predict(st, geom, dt, NO_NOISE)
    steps = np.r_[np.full(6, 1e-3), np.full(6, 1e-6)]
    F = np.zeros((12, 12))
    for j in range(12):
        dx = np.zeros(12)
        dx[j] = steps[j]
        plus = predict(_apply_error(st, dx), geom, dt, NO_NOISE)
        minus = predict(_apply_error(st, -dx), geom, dt, NO_NOISE)
        F[:, j] = (_error(ref, plus) - _error(ref, minus)) / (2 * steps[j])
    P_ref = F @ st.P @ F.T
    d = np.sqrt(np.diag(P_ref))
    # every entry, correlations included, to 1e-5 of sqrt(P_ii P_jj)
    assert np.max(np.abs(ref.P - P_ref) / np.outer(d, d)) < 1e-5
    # the ROE/attitude cross-covariance is really there and propagated
    assert np.max(np.abs(P_ref[:6, 6:]) / np.outer(d[:6], d[6:])) > 0.1


def test_prior_nees_recorder_against_a_hand_computed_value():
    from spacepose.analysis.campaign import _PriorNees

    rng = np.random.default_rng(4)
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN)
    roe = np.array([0.0, -10.0, 0.0, 0.2, 0.3, 0.0]) / CHIEF.a
    scale = np.r_[np.full(6, 0.02), np.deg2rad([0.5] * 3), np.deg2rad([0.1] * 3)]
    st = FilterState(
        0.0, roe, rot.random_quaternion(rng), np.zeros(3), _correlated(rng, scale=scale), CHIEF.a
    )
    q_est, t_est = predicted_pose(st, geom)
    # the truth: 1 cm off and rotated 0.3 deg about a skew axis (camera axes)
    phi = np.deg2rad(0.3) * np.array([0.48, -0.6, 0.64])
    q_true = rot.quat_multiply(rot.quat_from_rotvec(phi), q_est)
    t_true = t_est + np.array([0.004, -0.008, 0.0045])
    truth = SimpleNamespace(t_c=t_true[None], q_c_t=q_true[None])
    rec = _PriorNees(truth, lambda k, g, s: ("meas", None))
    assert rec(0, geom, st) == ("meas", None)  # passes the source's answer through
    C = pose_covariance_camera(st, geom)
    e = np.r_[t_true - t_est, phi]  # truth minus estimate: translation and rotation vector
    full = e @ np.linalg.solve(C, e)
    pos = e[:3] @ np.linalg.solve(C[:3, :3], e[:3])
    att = e[3:] @ np.linalg.solve(C[3:, 3:], e[3:])
    np.testing.assert_allclose(rec.nees[0], (full, pos, att), rtol=2e-3)
    # the flipped rotation gives a different NEES here (correlated position and attitude)
    e_flip = np.r_[e[:3], -e[3:]]
    assert abs(e_flip @ np.linalg.solve(C, e_flip) - full) > 0.05 * full
