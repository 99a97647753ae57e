"""The pose-initialization evaluation (`spacepose init-eval`) against hand-computed values:
the SPEED score per image (|t_true - t_est| / |t_true| + rotation angle of R_est R_true^T in
radians, Kelvins SPEED 2019), its median over the found poses, and the success criterion
(rotation < 10 deg and |E_T| < 5 % of the range, both strict) at and around its thresholds.

The estimate comes from a stand-in for `initialize_pose` (the evaluation is under test, not the
pose initialisation); the image file is a blank PNG.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.models import load_wireframe
from spacepose.vision import evaluate

Q_TRUE = rot.quat_normalize(np.array([0.3, -0.5, 0.6, 0.55]))
T_TRUE = np.array([0.0, 6.0, 8.0])  # range exactly 10 m
AXIS = np.array([2.0, -1.0, 2.0]) / 3.0  # unit axis of the rotation error


def _estimate(angle_deg: float, offset_m: float, flip_sign: bool = False):
    dq = rot.quat_from_rotvec(np.deg2rad(angle_deg) * AXIS)
    q = rot.quat_multiply(dq, Q_TRUE)
    # a translation error of offset_m along a direction orthogonal to nothing in particular
    t = T_TRUE + offset_m * np.array([0.6, 0.0, -0.8])
    return (-q if flip_sign else q), t


@pytest.fixture()
def image(tmp_path):
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), np.zeros((580, 752), np.uint8))
    return path


def _evaluate(monkeypatch, image, q_est, t_est):
    est = SimpleNamespace(
        q_c_t=q_est,
        t_c=t_est,
        reprojection_error_px=0.5,
        score=1.0,
        hypotheses_tried=3,
        timings={},
    )
    monkeypatch.setattr(evaluate, "initialize_pose", lambda *a, **k: est)  # STAND-IN
    res, _, _ = evaluate.evaluate_image(
        image, load_camera("prisma"), load_wireframe("tango"), label=(Q_TRUE, T_TRUE, False)
    )
    return res


# (rotation error deg, translation error m at 10 m range, SPEED score by hand, success; None
# where the error sits on a threshold to round-off and either answer is right)
CASES = [
    (2.0, 0.1, 0.01 + 0.03490658503988659, True),
    (9.99, 0.49, 0.049 + 0.17435839227423353, True),  # just inside both thresholds
    (10.0, 0.1, 0.01 + 0.17453292519943295, None),  # at the rotation threshold: round-off
    (10.01, 0.1, 0.01 + 0.17470745812463237, False),
    (2.0, 0.5, 0.05 + 0.03490658503988659, None),  # at the translation threshold
    (2.0, 0.501, 0.0501 + 0.03490658503988659, False),
    (0.0, 0.0, 0.0, True),
    (175.0, 0.1, 0.01 + 3.0543261909900767, False),  # near a flip: the angle, not 360 - angle
]


@pytest.mark.parametrize("angle_deg, offset_m, score, success", CASES)
def test_speed_score_and_success_at_and_around_the_thresholds(
    monkeypatch, image, angle_deg, offset_m, score, success
):
    q, t = _estimate(angle_deg, offset_m)
    res = _evaluate(monkeypatch, image, q, t)
    assert res.found and res.labelled
    assert res.range_m == pytest.approx(10.0, abs=1e-12)
    assert res.translation_error_m == pytest.approx(offset_m, abs=1e-12)
    assert res.rotation_error_deg == pytest.approx(angle_deg, abs=1e-6)
    assert res.speed_score == pytest.approx(score, abs=1e-9)
    if success is not None:
        assert res.success is success
    # e_q = 2 acos(|q_est . q_true|): the same for -q_est (q and -q are one rotation)
    res_flip = _evaluate(monkeypatch, image, *_estimate(angle_deg, offset_m, flip_sign=True))
    assert res_flip.speed_score == pytest.approx(score, abs=1e-9)
    assert 2 * math.acos(min(1.0, abs(float(q @ Q_TRUE)))) == pytest.approx(
        score - offset_m / 10.0, abs=1e-7
    )


def test_summary_reports_the_median_speed_score_and_rates(monkeypatch, image):
    results = [_evaluate(monkeypatch, image, *_estimate(a, o)) for a, o, _, _ in CASES[:5]]
    lost = evaluate.ImageResult("lost.png", True, False, "no pose", 0.1, range_m=10.0)
    s = evaluate.summarize([*results, lost])["all"]
    scores = sorted(c[2] for c in CASES[:5])
    assert s["median_speed_score"] == pytest.approx(scores[2], abs=1e-9)
    n_ok = sum(r.success for r in results)
    assert n_ok in (2, 3, 4)  # cases 0 and 1 succeed, 3 fails, 2 and 4 sit on a threshold
    assert s["n_labelled"] == 6 and s["n_found"] == 5 and s["n_success"] == n_ok
    assert s["success_rate"] == pytest.approx(n_ok / 6) and s["found_rate"] == pytest.approx(5 / 6)
