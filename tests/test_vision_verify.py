"""Whole-image verification, robust dense-edge refinement, the honest answer (confidence,
covariance, alternatives), the view-sphere source and the realistic rendered test set."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import TANGO_Q, TANGO_T
from spacepose.camera import load_camera
from spacepose.errors import NoPoseFound
from spacepose.models import load_mesh, load_wireframe
from spacepose.rotations import dcm_from_quat, quat_from_dcm
from spacepose.vision import initialize_pose
from spacepose.vision.edges import detect_segments
from spacepose.vision.pose_estimate import COVARIANCE_CONVENTION, _pose_distance
from spacepose.vision.pose_init import InitParams
from spacepose.vision.verify import build_evidence, refine_dense, verification_score
from spacepose.vision.view_scan import view_sphere_rotations

Q, T = TANGO_Q, TANGO_T


@pytest.fixture(scope="module")
def scene(tango_frame):
    cam, model, img = tango_frame
    seg = detect_segments(img, cam)
    u0, v0, u1, v1 = seg.roi
    crop = (max(0, u0 - 60), max(0, v0 - 60), min(752, u1 + 60), min(580, v1 + 60))
    ev = build_evidence(seg.debug["smooth"], cam.K, crop, 1.0)
    return cam, model, img, ev


def _rot(axis_deg):
    return cv2.Rodrigues(np.deg2rad(np.asarray(axis_deg, float)))[0]


def test_verification_prefers_the_true_pose(scene):
    cam, model, _, ev = scene
    R = dcm_from_quat(Q)
    v_true, parts = verification_score(model, cam, ev, R, T)
    assert v_true > 0.5 and parts["matched"] > 0.6
    for wrong in ([8, 0, 0], [0, 0, 12], [0, 180, 0]):
        v, _ = verification_score(model, cam, ev, _rot(wrong) @ R, T)
        assert v < v_true - 0.1, wrong
    # a shifted pose (5 px) loses most of its evidence
    v_shift, _ = verification_score(model, cam, ev, R, T + np.array([0.05, 0, 0]))
    assert v_shift < v_true - 0.2


def test_verification_discounts_clutter(scene):
    """Edges of every orientation everywhere (a textured background) are discounted: where the
    clutter probes on both sides match too, a model sample's match does not count."""
    cam, model, _, _ = scene
    rng = np.random.default_rng(1)
    tex = np.full((580, 752), 20, np.uint8)
    for _ in range(3000):  # short bright strokes of every orientation, everywhere
        p = rng.uniform([0, 0], [752, 580])
        a = rng.uniform(0, np.pi)
        q = p + rng.uniform(4, 12) * np.array([np.cos(a), np.sin(a)])
        cv2.line(tex, tuple(int(x) for x in p), tuple(int(x) for x in q), 200, 1)
    ev = build_evidence(cv2.GaussianBlur(tex, (3, 3), 0), cam.K, (150, 80, 600, 500), 1.0)
    v, parts = verification_score(model, cam, ev, dcm_from_quat(Q), T)
    assert parts["matched"] > 0.3  # many samples land near some edge ...
    assert parts["clutter"] > 0.0 and v < 0.7 * parts["matched"] and v < 0.3  # discounted


def test_dense_refinement_recovers_a_perturbed_pose(scene):
    cam, model, _, ev = scene
    R = dcm_from_quat(Q)
    R0 = _rot([3.0, -2.0, 2.0]) @ R
    fit = refine_dense(model, cam, ev, R0, T + np.array([0.01, -0.01, 0.05]))
    a, d = _pose_distance(fit.R, fit.t, R, T)
    assert np.rad2deg(a) < 1.0 and d < 0.005
    assert fit.rms_px < 1.5 and fit.matched_fraction > 0.5
    P = fit.covariance
    assert P.shape == (6, 6) and np.allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    # position sigmas (camera axes) of millimetres to centimetres; along the boresight largest
    sig = np.sqrt(np.diag(P))
    assert 1e-4 < sig[0] < 0.05 and sig[2] > sig[0]
    assert 1e-4 < sig[3:].max() < np.deg2rad(3.0)


def test_covariance_is_in_the_camera_frame_convention(scene):
    """[dt, dw] both about the camera axes (docs/conventions.md): the roll about the boresight is
    the best-determined rotation, and a lateral shift trades against the out-of-plane rotation
    that moves the visible (near) side the other way: dt_x ~ -dw_y l_z, dt_y ~ dw_x l_z with
    l_z < 0, i.e. corr(t_x, w_y) > 0 and corr(t_y, w_x) < 0. A body-frame attitude block
    (R^T dw) mixes these axes."""
    cam, model, _, ev = scene
    fit = refine_dense(model, cam, ev, dcm_from_quat(Q), T)
    P = fit.covariance
    assert COVARIANCE_CONVENTION.startswith("6x6, state [dt_c (m), dw (rad)], both in camera")
    sig = np.sqrt(np.diag(P))
    corr = P / np.outer(sig, sig)
    assert sig[5] < 0.7 * min(sig[3], sig[4])
    assert corr[0, 4] > 0.2 and corr[1, 3] < -0.2
    # the same covariance as a body-frame attitude error: the roll no longer stands out
    sig_body = np.sqrt(np.diag(fit.R.T @ P[3:, 3:] @ fit.R))
    assert sig_body.min() > 0.7 * sig_body.max()


def test_initialize_pose_reports_confidence_covariance_and_alternatives():
    from spacepose.render import render

    cam = load_camera("prisma")
    model = load_wireframe("tango")
    img = render(load_mesh("tango"), cam, Q, T, np.array([0.3, -0.4, -0.85]), rng=4).image
    est = initialize_pose(img, cam, model)
    a, d = _pose_distance(est.R_c_t, est.t_c, dcm_from_quat(Q), T)
    assert np.rad2deg(a) < 3.0 and d < 0.02
    assert 0.7 <= est.confidence <= 1.0 and est.verification > 0.4
    assert est.covariance.shape == (6, 6)
    assert len(est.alternatives) >= 1
    d = est.to_dict()
    json.dumps(d)  # a plain-JSON pose file
    assert d["covariance_convention"] == COVARIANCE_CONVENTION
    alt = d["alternatives"]
    assert all(a["score"] <= est.score + 1e-12 for a in alt)
    assert all({"rotation_from_answer_deg", "flip", "verification_score"} <= set(a) for a in alt)


def test_refusal_names_the_reason():
    """A confidence threshold above 1 can never be met: the refusal says why."""
    from spacepose.render import render

    cam = load_camera("prisma")
    img = render(load_mesh("tango"), cam, Q, T, np.array([0.3, -0.4, -0.85]), rng=4).image
    with pytest.raises(NoPoseFound, match="confidence"):
        initialize_pose(img, cam, load_wireframe("tango"), InitParams(min_confidence=1.01))


def test_view_sphere_rotations_cover_so3():
    R = view_sphere_rotations(160, 18)
    assert R.shape == (160 * 18, 3, 3)
    assert np.allclose(np.einsum("hij,hkj->hik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    # every random rotation is within ~15 deg of a grid rotation
    rng = np.random.default_rng(0)
    from spacepose.rotations import random_quaternion

    worst = 0.0
    for q in random_quaternion(rng, 50):
        Rq = dcm_from_quat(q)
        c = (np.einsum("hij,ij->h", R, Rq) - 1.0) / 2.0
        worst = max(worst, float(np.rad2deg(np.arccos(np.clip(c.max(), -1, 1)))))
    assert worst < 16.0


def test_realistic_dataset_is_deterministic(tmp_path):
    from spacepose.render.realism import Realism, make_realistic_dataset

    cam = load_camera("prisma")
    idx = make_realistic_dataset(2, tmp_path / "a", cam, earth_fraction=0.5, seed=3)
    make_realistic_dataset(2, tmp_path / "b", cam, earth_fraction=0.5, seed=3)
    for lab in idx["images"]:
        a = cv2.imread(str(tmp_path / "a" / lab["image"]), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(tmp_path / "b" / lab["image"]), cv2.IMREAD_UNCHANGED)
        assert a.shape == (580, 752) and np.array_equal(a, b)
        assert {"mli_strength", "exposure", "cables", "bolts"} <= set(lab["realism"])
    assert json.loads((Path(tmp_path) / "a" / "labels.json").read_text())["realism"]
    with pytest.raises(Exception, match="p_front"):
        Realism(p_front=2.0)


def test_view_scan_finds_the_pose_without_group_candidates():
    """The view-sphere scan over target centres and depths (no group candidate to start from)
    puts its best-scored pose within 12 deg and 5 % of the truth."""
    from spacepose.render import render
    from spacepose.vision.groups import model_features
    from spacepose.vision.pose_init import _search
    from spacepose.vision.view_scan import _view_scan_candidates

    cam = load_camera("prisma")
    model = load_wireframe("tango")
    img = render(load_mesh("tango"), cam, Q, T, np.array([0.3, -0.4, -0.85]), rng=4).image
    params = InitParams(n_view_refine=4)
    sr = _search(img, cam, model, params)
    feats = model_features(model, params.model_groups)
    view = _view_scan_candidates(model, cam, sr.segments, sr.image, sr.evidence, feats, [], params)
    assert view and all(c.source == "view" for c in view)
    best = max(view, key=lambda c: c.score)
    a, d = _pose_distance(best.R_c_t, best.t_c, dcm_from_quat(Q), T)
    assert np.rad2deg(a) < 12.0 and d < 0.05
    # without its symmetric alternatives the scan offers fewer poses
    fewer = _view_scan_candidates(
        model,
        cam,
        sr.segments,
        sr.image,
        sr.evidence,
        feats,
        [],
        replace(params, view_symmetric=False),
    )
    assert len(fewer) < len(view)


def test_view_fallback_runs_without_an_answer_or_with_space_behind():
    """Over a bright background the fallback is skipped when the groups give an answer (same
    answer, no time spent) and runs when forced (`view_fallback_below`); with space behind the
    target (`view_check_dark`, the default) it runs whatever the groups found, and the right
    answer stays the answer."""
    from spacepose.render import render

    cam = load_camera("prisma")
    img = render(load_mesh("tango"), cam, Q, T, np.array([0.3, -0.4, -0.85]), rng=4).image
    model = load_wireframe("tango")
    R_true = dcm_from_quat(Q)
    off = initialize_pose(img, cam, model, InitParams(n_view_refine=0))
    unchecked = initialize_pose(img, cam, model, InitParams(n_view_refine=4, view_check_dark=False))
    assert unchecked.timings["view_sphere"] == 0.0
    assert np.allclose(unchecked.q_c_t, off.q_c_t) and np.allclose(unchecked.t_c, off.t_c)
    checked = initialize_pose(img, cam, model, InitParams(n_view_refine=4))
    assert checked.timings["view_sphere"] > 0.0  # the black sky: the scan checks the answer
    a, d = _pose_distance(checked.R_c_t, checked.t_c, R_true, T)
    assert np.rad2deg(a) < 3.0 and d < 0.02
    bright = img.copy()
    bright[:, :60] = 180  # a bright band on the left border: not space behind the target
    over = initialize_pose(bright, cam, model, InitParams(n_view_refine=4))
    assert over.timings["view_sphere"] == 0.0
    forced = initialize_pose(
        bright, cam, model, InitParams(n_view_refine=4, view_fallback_below=2.0)
    )
    assert forced.timings["view_sphere"] > 0.0
    a, d = _pose_distance(forced.R_c_t, forced.t_c, R_true, T)
    assert np.rad2deg(a) < 3.0 and d < 0.02


LIGHTBOX = next(
    (
        p
        for p in (
            Path("/work/shared/data/speedplus-lightbox"),
            Path(__file__).resolve().parents[2] / "shared" / "data" / "speedplus-lightbox",
        )
        if (p / "labels.json").is_file()
    ),
    None,
)


@pytest.mark.shared
@pytest.mark.slow
def test_lightbox_photographs_report(record_property):
    """The three SPEED+ lightbox photographs (real camera, Tango mock-up): report, do not tune.
    Every answer carries a confidence, a 6x6 covariance and alternatives; a refusal a reason."""
    if LIGHTBOX is None:
        pytest.skip("../shared/data/speedplus-lightbox is absent")
    from spacepose.vision.evaluate import pose_from_speed, speed_score

    cam = load_camera(LIGHTBOX / "camera.json")
    model = load_wireframe("tango-speed")
    labels = json.loads((LIGHTBOX / "labels.json").read_text())["images"]
    for name, lab in labels.items():
        q, t = pose_from_speed(lab["q_vbs2tango_true"], lab["r_Vo2To_vbs_true"])
        try:
            est = initialize_pose(LIGHTBOX / name, cam, model)
        except NoPoseFound as exc:
            assert str(exc)
            record_property(name, f"NoPoseFound: {exc}")
            continue
        assert est.covariance.shape == (6, 6) and 0.0 <= est.confidence <= 1.0
        s = speed_score(est.q_c_t, est.t_c, q, t)
        record_property(name, f"SPEED+ {s[2]:.4f} confidence {est.confidence:.2f}")


def test_shadowed_model_edges_do_not_count_against_the_pose(scene):
    """Half of the target in shadow against the black sky: its model edges cannot show, so the
    lit-edge score leaves them out (the plain score loses their weight), and wrong poses still
    score well below the true one."""
    cam, model, img, _ = scene
    R = dcm_from_quat(Q)
    uc = int(round(cam.K[0, 0] * T[0] / T[2] + cam.K[0, 2]))
    dark = img.copy()
    dark[:, :uc] = np.minimum(dark[:, :uc], 3)  # left half unlit
    seg = detect_segments(dark, cam)
    crop = (max(0, seg.roi[0] - 60), max(0, seg.roi[1] - 60), 752, 580)
    lit = build_evidence(seg.debug["smooth"], cam.K, crop, 1.0)
    from spacepose.vision.verify import VerifyParams

    plain_p = VerifyParams(dark_fraction=0.0)
    plain = build_evidence(seg.debug["smooth"], cam.K, crop, 1.0, plain_p)
    v_lit, parts = verification_score(model, cam, lit, R, T)
    v_plain, _ = verification_score(model, cam, plain, R, T, plain_p)
    assert parts["observable"] < 0.85 and v_lit > v_plain + 0.1 and v_lit > 0.5
    for wrong in ([10, 0, 0], [0, 0, 12], [0, 180, 0]):
        v, _ = verification_score(model, cam, lit, _rot(wrong) @ R, T)
        assert v < v_lit - 0.1, wrong


def test_discriminative_evidence_separates_the_true_pose_from_its_flips(scene):
    """On the edges where the true pose and a symmetric alternative (model symmetry or the
    weak-perspective mirror) differ, the true pose has the net evidence; the same-pose pair
    has no distinguishing edges at all."""
    from spacepose.vision.groups import model_features
    from spacepose.vision.verify import discriminative_scores

    cam, model, _, ev = scene
    R = dcm_from_quat(Q)
    feats = model_features(model)
    c_t = feats.symmetry_centre_m
    centre = R @ c_t + T
    v = centre / np.linalg.norm(centre)
    F = np.eye(3) - 2.0 * np.outer(v, v)
    assert feats.symmetries
    for A, proper in feats.symmetries:
        Ra = R @ A if proper else F @ R @ A
        ta = centre - Ra @ c_t
        sa, sb, wa, wb = discriminative_scores(model, cam, ev, (R, T), (Ra, ta))
        assert wa + wb > 20.0
        net_a, net_b = wa * (2 * sa - 1), wb * (2 * sb - 1)
        assert (net_a - net_b) / (wa + wb) > 0.2, (sa, sb, wa, wb)
    same = discriminative_scores(model, cam, ev, (R, T), (R, T))
    assert same[2] == 0.0 and same[3] == 0.0


def _flip_and_truth(model, flip_score: float):
    """Two verified candidates: the first model symmetry of the true pose (scoring
    `flip_score`) and the true pose (scoring 0.5)."""
    from dataclasses import replace

    from spacepose.vision.groups import model_features
    from spacepose.vision.pose_init import PoseCandidate

    R = dcm_from_quat(Q)
    feats = model_features(model)
    A, proper = feats.symmetries[0]
    c_t = feats.symmetry_centre_m
    centre = R @ c_t + T
    v = centre / np.linalg.norm(centre)
    Ra = R @ A if proper else (np.eye(3) - 2.0 * np.outer(v, v)) @ R @ A
    flip = PoseCandidate(
        quat_from_dcm(Ra), centre - Ra @ c_t, 1.0, 0.6, 0.6, flip_score, "x", verification=0.8
    )
    return flip, replace(flip, q_c_t=Q, t_c=T, score=0.5)


def test_pairwise_test_puts_the_true_pose_ahead_of_a_higher_scoring_flip(scene):
    """A flip that scores a little higher on the whole image loses to the true pose on the
    edges where they differ (`_pairwise_resolve`), and the discriminative margin raises the
    confidence; a 3-coefficient confidence ignores it (as before issue 12)."""
    from dataclasses import replace

    from spacepose.vision.init_decision import _pairwise_resolve, confidence

    cam, model, _, ev = scene
    flip, true = _flip_and_truth(model, 0.55)
    params = InitParams()
    cands, margin = _pairwise_resolve(model, cam, ev, [flip, true], params)
    assert cands[0] is true and margin is not None and margin > 0.2
    assert confidence(true, flip, params, margin) > 10.0 * confidence(true, flip, params)
    old = replace(params, confidence_coefficients=(-4.6, 5.4, 15.7))
    assert confidence(true, flip, old, margin) == confidence(true, flip, old)


def test_fallback_answer_must_not_trail_another_pose_on_their_differing_edges(scene):
    """A new answer from the view-sphere fallback is vetoed when another candidate that is a
    different answer leads it on the edges where they differ (`_fallback_accepted`): a flip
    ahead on the whole image but behind the true pose there is no answer; the true pose
    ahead is; still-refused pools and answers that were there before are always accepted."""
    from dataclasses import replace

    from spacepose.vision.init_decision import _fallback_accepted

    cam, model, _, ev = scene
    flip, true = _flip_and_truth(model, 0.9)
    # answer whatever the scores (only the veto decides here); no pairwise re-ordering
    params = InitParams(min_confidence=0.0, min_score_final=0.0, n_pairwise=0)
    assert not _fallback_accepted(model, cam, ev, [flip, true], [], params)
    assert _fallback_accepted(model, cam, ev, [flip, true], [flip], params)
    assert _fallback_accepted(model, cam, ev, [flip, true], [], replace(params, view_min_margin=-1))
    assert _fallback_accepted(model, cam, ev, [replace(true, score=0.95), flip], [], params)
    refused = replace(params, min_confidence=1.01)
    assert _fallback_accepted(model, cam, ev, [flip, true], [], refused)


def _candidate_with(cov):
    from spacepose.vision.pose_estimate import PoseCandidate

    return PoseCandidate(Q, np.array([0.0, 0.0, 20.0]), 0.5, 0.8, 0.8, 0.7, "k", covariance=cov)


def test_an_answer_its_fit_leaves_loose_is_named_undetermined():
    """`init_decision._undetermined`: the range 1-sigma along the line of sight (here z) beyond
    2.5 % of the range, or the worst attitude 1-sigma beyond 3.33 deg, is a reason to refuse;
    a tight fit, a loose lateral position or no covariance is none."""
    from spacepose.vision.init_decision import _undetermined

    P = InitParams()

    def cov(sx, sz, s_att_deg):
        return np.diag(np.r_[sx, sx, sz, [np.deg2rad(s_att_deg)] * 3] ** 2)

    assert _undetermined(_candidate_with(cov(0.01, 0.2, 0.5)), P) == []  # 1 % of 20 m
    assert _undetermined(_candidate_with(cov(0.9, 0.2, 0.5)), P) == []  # lateral only
    assert _undetermined(_candidate_with(None), P) == []
    assert _undetermined(_candidate_with(np.full((6, 6), np.nan)), P) == [
        "the fit's covariance is not finite"
    ]
    (why,) = _undetermined(_candidate_with(cov(0.01, 0.6, 0.5)), P)  # 3 % of the range
    assert "range free" in why and "3.0 %" in why
    (why,) = _undetermined(_candidate_with(cov(0.01, 0.2, 4.0)), P)
    assert "attitude free" in why and "4.0 deg" in why
    off = InitParams(max_sigma_range_fraction=0.0, max_sigma_att_deg=0.0)
    assert _undetermined(_candidate_with(cov(0.01, 5.0, 40.0)), off) == []
    with pytest.raises(Exception, match="max_sigma_range_fraction"):
        InitParams(max_sigma_range_fraction=-1.0)


def test_the_covariance_test_refuses_in_initialize_pose(tango_frame):
    """Wired into the decision: with a range tolerance no fit meets, a right answer becomes
    "no pose" naming the range; with the defaults it is answered, within them."""
    cam, model, img = tango_frame
    est = initialize_pose(img, cam, model, InitParams())
    a, d = _pose_distance(est.R_c_t, est.t_c, dcm_from_quat(Q), T)
    assert np.rad2deg(a) < 3.0 and d < 0.02
    with pytest.raises(NoPoseFound, match="leaves the range free"):
        initialize_pose(img, cam, model, InitParams(max_sigma_range_fraction=1e-6))
