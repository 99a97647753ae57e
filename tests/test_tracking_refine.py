"""The pose refinement of the association step (`vision.tracking.associate`) against the truth.

Detected segments are the model's visible edges projected at the TRUE pose (exact, or with
end-point noise); the prediction is off by ~2 cm and ~1 deg with the matching covariance. The
refined pose (`q_c_t_refined`, `t_c_refined`) must land on the truth, and its reported
correction must be the change from the prediction. Measured (the 4 draws of each case below):
noise-free 0.21 mm / 0.0077 deg at most, 0.5 px noise 2.7 mm / 0.11 deg at most (from 8-29 mm /
0.2-1.3 deg); limits ~3-5x those.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.models import load_wireframe, visible_segments
from spacepose.vision.tracking import TrackParams, associate

# a 3/4 view of Tango 2.9 m in front of the PRISMA camera (as tests/test_images_loop.py)
Q_C_T = rot.quat_normalize(np.array([0.14182, -0.2032, -0.60846, -0.75391]))
T_C = np.array([0.0049, -0.0991, 2.9039])
P_POSE = np.diag([0.02**2] * 3 + [np.deg2rad(1.0) ** 2] * 3)


@pytest.fixture(scope="module")
def scene():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    vis = visible_segments(model, rot.dcm_from_quat(Q_C_T), T_C, cam, min_length_px=20)
    assert len(vis.edge_index) >= 15
    return cam, model, np.hstack([vis.uv1, vis.uv2])


def _angle_deg(q_a, q_b) -> float:
    return float(np.rad2deg(rot.rotation_angle(rot.quat_multiply(q_a, rot.quat_conj(q_b)))))


def _draws(scene, noise_px, n=4, seed=1):
    cam, model, seg0 = scene
    rng = np.random.default_rng([seed, int(10 * noise_px)])
    out = []
    for _ in range(n):
        seg = seg0 + noise_px * rng.normal(size=seg0.shape)
        q = rot.quat_multiply(
            rot.quat_from_rotvec(np.deg2rad(1.0) * rng.normal(size=3) / 3**0.5), Q_C_T
        )
        t = T_C + 0.02 * rng.normal(size=3) / math.sqrt(3)
        out.append((q, t, associate(seg, model, cam, q, t, P_POSE, TrackParams())))
    return out


@pytest.mark.parametrize("noise_px, max_mm, max_deg", [(0.0, 1.0, 0.03), (0.5, 8.0, 0.3)])
def test_refined_pose_lands_on_the_truth(scene, noise_px, max_mm, max_deg):
    for q, t, A in _draws(scene, noise_px):
        err_pred_m, err_pred_deg = np.linalg.norm(t - T_C), _angle_deg(q, Q_C_T)
        err_m = np.linalg.norm(A.t_c_refined - T_C)
        err_deg = _angle_deg(A.q_c_t_refined, Q_C_T)
        assert len(A) >= 15  # the refinement recovers (nearly) every visible edge
        assert err_m < max_mm * 1e-3 and err_deg < max_deg
        assert err_m < 0.3 * err_pred_m and err_deg < 0.3 * err_pred_deg
        # the reported correction is the change from the prediction
        assert A.correction_m == pytest.approx(np.linalg.norm(A.t_c_refined - t), abs=1e-12)
        assert A.correction_deg == pytest.approx(_angle_deg(A.q_c_t_refined, q), abs=1e-6)
        # innovations are w.r.t. the prediction; the final distances fit the refined pose
        assert A.refined_rms_px < A.rms_distance_px


def test_without_refinement_the_prediction_is_returned(scene):
    cam, model, seg = scene
    q = rot.quat_multiply(rot.quat_from_rotvec(np.deg2rad([0.5, -0.3, 0.2])), Q_C_T)
    t = T_C + np.array([0.01, -0.005, 0.01])
    A = associate(seg, model, cam, q, t, P_POSE, TrackParams(refine_iterations=0))
    np.testing.assert_array_equal(A.t_c_refined, t)
    assert _angle_deg(A.q_c_t_refined, q) < 1e-6
    assert A.correction_m == 0.0 and A.correction_deg == 0.0
