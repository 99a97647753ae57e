"""Covariance bookkeeping against independent references, with fully correlated covariances
(position-attitude correlations are weak in the closed loops, so a bug that drops or flips them
passes the consistency tests): the campaign's prior NEES recorder (`_PriorNees`) against
e^T C^-1 e computed by hand. `predict`'s P(t+dt) against F P F^T with F from central
differences of its own state propagation is a case of tests/test_jacobians.py.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from spacepose import rotations as rot
from spacepose.navigation import ServicerGeometry, predicted_pose
from spacepose.navigation.mekf import FilterState, pose_covariance_camera
from spacepose.orbits import KeplerianElements

CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.3, 0.2)
R_C_RTN = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def _correlated(rng, n=12, scale=None):
    A = rng.normal(size=(n, n))
    C = A @ A.T + n * np.eye(n)
    d = np.sqrt(np.diag(C))
    C = C / np.outer(d, d)  # a correlation matrix with sizeable off-diagonal terms
    s = np.ones(n) if scale is None else np.asarray(scale)
    return C * np.outer(s, s)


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
