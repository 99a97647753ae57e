"""The error metrics of the closed loop (`analysis.errors`, Sharma & D'Amico Eq. 30-32 and the
Table 4 statistics) against hand-computed values: signs, the 3-sigma fraction at its edges, the
steady-state window and the 3D rms."""

import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.analysis.errors import (
    fraction_within,
    paper_rms_3d,
    pose_errors,
    steady_state_stats,
)


def test_pose_errors_are_truth_minus_estimate_and_small_angles_about_camera_axes():
    q_true = rot.quat_normalize(np.array([0.9, 0.1, -0.3, 0.2]))
    t_true = np.array([[0.1, -0.2, 10.0]])
    # estimate rotated by +0.01 rad about C2 (camera axes: R_est = R(phi) R_true)
    q_est = rot.quat_multiply(rot.quat_from_rotvec([0.0, 0.01, 0.0]), q_true)
    e_t, e_r = pose_errors(q_true[None], t_true, q_est[None], t_true + [0.01, 0.0, -0.03])
    np.testing.assert_allclose(e_t, [[-0.01, 0.0, 0.03]], atol=1e-15)
    np.testing.assert_allclose(e_r, [[0.0, 0.01, 0.0]], atol=1e-12)


def test_fraction_within_counts_every_axis_and_its_edges():
    sigma = np.ones((4, 3))
    e = np.array([[0.0, 2.9, -2.9], [3.0, -3.0, 0.1], [3.01, 0.0, 0.0], [-4.0, 8.0, 0.0]])
    assert fraction_within(e, sigma) == pytest.approx(9 / 12)  # |e| <= 3 sigma, edges inside
    assert fraction_within(e, 2 * sigma) == pytest.approx(11 / 12)
    assert fraction_within(e, sigma, k=1.0) == pytest.approx(5 / 12)


def test_steady_state_stats_use_the_last_window_only():
    t = np.arange(0.0, 11.0)
    e_t = np.zeros((11, 3))
    e_t[:5] = 100.0  # transient, outside the window
    e_t[5:, 0] = [1.0, -1.0, 1.0, -1.0, 1.0, -1.0]  # t = 5..10: window_s = 5 keeps these
    e_t[5:, 2] = 2.0
    s = steady_state_stats(t, e_t, np.zeros((11, 3)), window_s=5.0)
    np.testing.assert_allclose(s["position_error_m"]["mean"], [0.0, 0.0, 2.0])
    np.testing.assert_allclose(s["position_error_m"]["std"], [1.0, 0.0, 0.0])
    assert s["position_error_m"]["rms_3d"] == pytest.approx(np.sqrt(5.0))
    assert paper_rms_3d([0.0, 0.0, 2.0], [1.0, 0.0, 0.0]) == pytest.approx(np.sqrt(5.0))
