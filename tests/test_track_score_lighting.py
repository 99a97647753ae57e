"""The track score with the frame's lighting known: model lines the Sun does not light cost
little when missed (`models.lit_edges`, `TrackerParams.detection_probability_unlit`).

Found on `tumble_box` with images in the loop: at 517-521 s the face towards the camera is in
shadow, 7-10 model lines are visible and 0-3 are matched, and the track score fell below zero
over 5 frames: "lost", although the estimate was 0.24 deg and 1 mm from the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spacepose.camera import load_camera
from spacepose.errors import InputError
from spacepose.models import lit_edges, load_mesh, load_wireframe, visible_segments
from spacepose.render import render
from spacepose.rotations import dcm_from_quat, quat_from_rotvec, quat_multiply
from spacepose.vision.tracker import Detections, TrackerParams, detect, track

Q_C_T = np.array([0.14182, -0.2032, -0.60846, -0.75391])
Q_C_T = Q_C_T / np.linalg.norm(Q_C_T)
T_C = np.array([0.0049, -0.0991, 5.5])
P_PRIOR = np.diag([0.01**2] * 3 + [np.deg2rad(0.5) ** 2] * 3)
BACK_LIT = np.array([0.05, -0.08, 1.0]) / np.linalg.norm([0.05, -0.08, 1.0])  # Sun behind


def _vis(model, cam):
    R = dcm_from_quat(Q_C_T)
    vis = visible_segments(model, R, T_C, cam)
    return R, vis.edge_index, 0.5 * (vis.p1_c + vis.p2_c)


def test_lit_edges_follow_the_sun():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    R, idx, mid = _vis(model, cam)
    assert len(idx) >= 8
    front_lit = lit_edges(model, R, T_C, R.T @ np.array([0.0, 0.0, -1.0]), idx, mid)
    back_lit = lit_edges(model, R, T_C, R.T @ BACK_LIT, idx, mid)
    assert front_lit.mean() > 0.9  # the Sun behind the camera lights what the camera sees
    assert not back_lit.any()  # behind the target: every face the camera sees is in shadow
    # a thin part (antenna) is lit unless the Sun is behind it near the line of sight
    thin = np.asarray(model.edge_radius)[idx] > 0
    assert thin.any() and front_lit[thin].all()
    assert lit_edges(model, R, T_C, [1.0, 0, 0], np.zeros(0, int), np.zeros((0, 3))).size == 0


@pytest.fixture(scope="module")
def back_lit_frame():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    image = render(load_mesh("tango"), cam, Q_C_T, T_C, BACK_LIT, rng=5).image
    return cam, model, image


def test_unlit_misses_cost_little_on_the_black_sky(back_lit_frame):
    cam, model, image = back_lit_frame
    p = TrackerParams()
    blind = track(detect(image, cam, p), Q_C_T, T_C, P_PRIOR, cam, model, p)
    seen = track(detect(image, cam, p, BACK_LIT, True), Q_C_T, T_C, P_PRIOR, cam, model, p)
    earth = track(detect(image, cam, p, BACK_LIT, False), Q_C_T, T_C, P_PRIOR, cam, model, p)
    a = blind.association
    misses = a.n_model - len(a)
    assert misses >= 4  # the shadowed face's outline leaves no edge on the black sky
    # without the lighting (or with the Earth possibly behind the target) every miss costs
    # log(1 - P_d); on the black sky with the Sun behind the target, log(1 - P_d,unlit)
    matched = 0.5 * float((p.ll_gate_nis - np.minimum(a.nis, p.ll_gate_nis)).sum())
    assert blind.log_likelihood == pytest.approx(matched + math.log(0.5) * misses)
    assert earth.log_likelihood == pytest.approx(blind.log_likelihood)
    assert seen.log_likelihood == pytest.approx(matched + math.log(0.95) * misses)
    off = TrackerParams(detection_probability_unlit=None)
    raw = detect(image, cam, off, BACK_LIT, True)
    assert track(raw, Q_C_T, T_C, P_PRIOR, cam, model, off).log_likelihood == pytest.approx(
        blind.log_likelihood
    )


def test_a_wrong_pose_on_the_dark_sky_still_pays_for_its_lit_lines():
    """The exemption follows the Sun at the *predicted* pose, not the image: a pose that puts
    lit faces where the image is black is charged for them (the score-drop test keeps its
    power against a track on nothing)."""
    cam, model = load_camera("prisma"), load_wireframe("tango")
    sun = np.array([0.0, 0.0, -1.0])  # behind the camera: every face the camera sees is lit
    empty = Detections(np.zeros((0, 4)), cam, 0.0, sun, True)
    res = track(empty, Q_C_T, T_C, P_PRIOR, cam, model)
    R, ml = dcm_from_quat(Q_C_T), res.association.predicted
    mid_c = (0.5 * (ml.p1_t + ml.p2_t)) @ R.T + T_C
    n_lit = int(lit_edges(model, R, T_C, R.T @ sun, ml.edge_index, mid_c).sum())
    assert n_lit >= 0.8 * res.n_model
    n = res.n_model
    expect = math.log(0.5) * n_lit + math.log(0.95) * (n - n_lit)
    assert res.log_likelihood == pytest.approx(expect) and res.log_likelihood < -0.5 * n
    q_far = quat_multiply(Q_C_T, quat_from_rotvec([0.0, 0.0, 0.5]))
    assert track(empty, q_far, T_C, P_PRIOR, cam, model).log_likelihood < 0


def test_detection_probability_unlit_is_checked():
    with pytest.raises(InputError, match="detection_probability_unlit"):
        TrackerParams(detection_probability_unlit=1.0)
    with pytest.raises(InputError, match="sun_c"):
        detect(np.zeros((580, 752), np.uint8), load_camera("prisma"), TrackerParams(), [1.0, 0])
