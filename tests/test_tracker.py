"""The tracker surface (vision.tracker): track() and initialize() on a rendered image."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from spacepose.camera import load_camera
from spacepose.errors import AmbiguousPose, InputError, NoPoseFound
from spacepose.models import load_mesh, load_wireframe
from spacepose.render import render
from spacepose.rotations import (
    dcm_from_quat,
    quat_from_dcm,
    quat_from_rotvec,
    quat_multiply,
)
from spacepose.vision.line_detection import DetectParams
from spacepose.vision.tracker import (
    Detections,
    TrackerParams,
    _line_information,
    detect,
    detection_roi,
    detections_in_box,
    discriminate,
    initialize,
    pose_distance,
    track,
)

Q_C_T = np.array([0.14182, -0.2032, -0.60846, -0.75391])
Q_C_T = Q_C_T / np.linalg.norm(Q_C_T)
T_C = np.array([0.0049, -0.0991, 2.9039])
SUN_C = np.array([0.6373, 0.729, 0.2498])
P_PRIOR = np.diag([0.03**2] * 3 + [np.deg2rad(1.5) ** 2] * 3)


@pytest.fixture(scope="module")
def scene():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    image = render(load_mesh("tango"), cam, Q_C_T, T_C, SUN_C, rng=3).image
    return cam, model, image, detect(image, cam)


def _perturbed(deg=1.5, m=0.03):
    dq = quat_from_rotvec(np.deg2rad(deg) * np.array([0.6, -0.48, 0.64]))
    return quat_multiply(dq, Q_C_T), T_C + m * np.array([0.6, 0.8, 0.0])


def test_track_refines_a_perturbed_prediction(scene):
    cam, model, image, det = scene
    q, t = _perturbed()
    res = track(det, q, t, P_PRIOR, cam, model)
    assert res.n_associated >= 6 and res.n_model >= res.n_associated
    ang0, d0 = pose_distance(q, t, Q_C_T, T_C)
    ang1, d1 = pose_distance(res.q_c_t, res.t_c, Q_C_T, T_C)
    assert ang1 < 0.5 * ang0 and d1 < d0
    assert np.allclose(res.cov, res.cov.T) and np.all(np.linalg.eigvalsh(res.cov) > 0)
    assert np.trace(res.cov[3:, 3:]) < 0.5 * np.trace(P_PRIOR[3:, 3:])  # the lines informed it
    assert len(res.residuals_px) == res.n_associated and res.rms_px > res.refined_rms_px
    assert res.valid_fix(TrackerParams())
    meas = res.measurements(det.camera)
    assert len(meas) == res.n_associated
    # an image given directly is detected the same way
    assert track(image, q, t, P_PRIOR, cam, model).n_associated == res.n_associated


def test_the_lines_information_at_the_refined_pose_reuses_the_associations_lines(scene):
    cam, model, _, det = scene
    q, t = _perturbed()
    a = track(det, q, t, P_PRIOR, cam, model).association
    assert a.refined is not None and len(a) >= 5
    H = _line_information(a, model, cam, TrackerParams().track)
    H_plain = _line_information(replace(a, refined=None), model, cam, TrackerParams().track)
    np.testing.assert_allclose(H, H_plain, rtol=1e-9, atol=1e-9 * np.abs(H_plain).max())


def test_track_covariance_is_left_camera_axes(scene):
    """The refined attitude covariance is about camera axes: the attitude sigma about the
    boresight (the range axis is weakest for lines at 3 m) maps into target axes by R_c_t."""
    cam, model, _, det = scene
    res = track(det, Q_C_T, T_C, P_PRIOR, cam, model)
    R = dcm_from_quat(res.q_c_t)
    P_body = R.T @ res.cov[3:, 3:] @ R  # the right (body-frame) convention of the MEKF error
    assert not np.allclose(P_body, res.cov[3:, 3:], rtol=0.05)  # the two really differ here
    # the covariance shrinks most along directions the pixel Jacobians constrain: position
    # along the boresight (range) stays the least certain
    sig_t = np.sqrt(np.diag(res.cov[:3, :3]))
    assert sig_t[2] == sig_t.max()


def test_log_likelihood_prefers_the_true_pose(scene):
    cam, model, _, det = scene
    true = track(det, Q_C_T, T_C, P_PRIOR, cam, model)
    q_far = quat_multiply(Q_C_T, quat_from_rotvec([0.0, 0.0, 0.5]))
    far = track(det, q_far, T_C, P_PRIOR, cam, model)
    assert true.log_likelihood > far.log_likelihood
    # the track score: matched lines gain 0.5 (g - nis), misses cost log(1 - P_d)
    p = TrackerParams()
    a = true.association
    expect = 0.5 * float((p.ll_gate_nis - np.minimum(a.nis, p.ll_gate_nis)).sum())
    expect += math.log1p(-p.detection_probability) * (a.n_model - len(a))
    assert true.log_likelihood == pytest.approx(expect) and true.log_likelihood > 0


def test_log_likelihood_does_not_favour_fewer_visible_lines(scene):
    """A pose that explains part of the detections with fewer visible model lines must not
    outscore the true pose (the bias of a score that charges every visible line a miss)."""
    cam, model, _, det = scene
    true = track(det, Q_C_T, T_C, P_PRIOR, cam, model)
    keep = np.arange(len(det.segments)) % 2 == 0  # half of the detections lost (shadow, glint)
    half = Detections(det.segments[keep], cam)
    res = track(half, Q_C_T, T_C, P_PRIOR, cam, model)
    assert res.n_associated < true.n_associated
    # every matched line adds, every miss costs little: the true pose still scores above a
    # pose that saw nothing
    assert res.log_likelihood > math.log1p(-TrackerParams().detection_probability) * res.n_model
    with pytest.raises(InputError, match="detection_probability"):
        TrackerParams(detection_probability=1.0)


def test_track_on_an_empty_image_returns_the_prediction(scene):
    cam, model, image, _ = scene
    empty = Detections(np.zeros((0, 4)), cam)
    res = track(empty, Q_C_T, T_C, P_PRIOR, cam, model)
    assert res.n_associated == 0 and np.array_equal(res.cov, P_PRIOR)
    assert np.allclose(res.t_c, T_C) and res.log_likelihood == pytest.approx(
        math.log(0.5) * res.n_model
    )
    assert not res.valid_fix(TrackerParams())
    with pytest.raises(InputError):
        track(empty, Q_C_T, T_C, np.eye(5), cam, model)
    with pytest.raises(InputError):
        track(empty, Q_C_T, T_C, np.triu(np.ones((6, 6))), cam, model)


@dataclass(frozen=True)
class _Cand:
    q_c_t: np.ndarray
    t_c: np.ndarray
    score: float = 0.5
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class _Est(_Cand):
    alternatives: tuple = ()
    confidence: float = 0.9


def test_initialize_returns_validated_hypotheses_with_flips_flagged(scene):
    cam, model, image, det = scene
    flip = quat_multiply(Q_C_T, quat_from_rotvec([0.0, 0.0, np.pi]))  # Tango's near-symmetry
    near = _perturbed(2.0, 0.0)[0]
    junk = quat_multiply(Q_C_T, quat_from_rotvec([1.2, 0.0, 0.0]))
    alts = (_Cand(junk, T_C + [0.5, 0, 0], 0.7), _Cand(flip, T_C, 0.6), _Cand(near, T_C, 0.4))
    P_left = np.diag([1e-4] * 3 + [1e-2, 1e-6, 1e-6])  # [dt, dw], as initialize_pose gives

    def stand_in(image_, camera, model_, params):  # STAND-IN for initialize_pose
        return _Est(Q_C_T, T_C, 1.0, P_left, alts)

    out = initialize(image, cam, model, TrackerParams(max_hypotheses=3), det, stand_in)
    assert out.reason == "ok"
    ranks = [h.rank for h in out.hypotheses]
    assert ranks == [0, 2, 3]  # the answer first; the junk pose rejected
    assert [h.flip for h in out.hypotheses] == [False, True, False]
    by_rank = {h.rank: h for h in out.hypotheses}
    assert by_rank[0].score == 0.9 and by_rank[2].score == 0.6  # confidence, then scores
    assert all(h.fit.valid_fix(TrackerParams()) for h in out.hypotheses)
    # the initialiser's covariance is in the tracker's convention already: passed on as is
    assert np.allclose(by_rank[0].cov, P_left)
    assert np.allclose(by_rank[2].cov, TrackerParams().init_covariance)  # none given
    # at most max_hypotheses
    one = initialize(image, cam, model, TrackerParams(max_hypotheses=1), det, stand_in)
    assert len(one.hypotheses) == 1


def test_initialize_failures_say_why(scene):
    cam, model, image, det = scene

    def fails(*_):
        raise NoPoseFound("too few segments: 2")

    out = initialize(image, cam, model, TrackerParams(), det, fails)
    assert out.hypotheses == () and out.reason.startswith("no_pose: too few segments")

    def wrong(*_):  # a pose that does not explain the image
        return _Est(quat_multiply(Q_C_T, quat_from_rotvec([1.0, 0, 0])), T_C + [0.3, 0, 0])

    out = initialize(image, cam, model, TrackerParams(), det, wrong)
    assert out.hypotheses == () and out.reason.startswith("rejected")
    with pytest.raises(InputError):
        replace(TrackerParams(), max_hypotheses=0)


def test_an_ambiguous_initialisation_gives_both_poses(scene):
    """AmbiguousPose (the best pose and its flip score alike): its two poses become the
    hypotheses, the best first, the flip flagged; with init_ambiguous off, none."""
    cam, model, image, det = scene
    flip = quat_multiply(Q_C_T, quat_from_rotvec([0.0, 0.0, np.pi]))  # Tango's near-symmetry
    hyp = (
        {"q_c_t": list(Q_C_T), "t_c_m": list(T_C), "score": 0.52},
        {"q_c_t": list(flip), "t_c_m": list(T_C), "score": 0.50},
    )

    def ambiguous(*_):  # STAND-IN for initialize_pose
        raise AmbiguousPose("ambiguous: the best pose or its flip 180 deg away", hyp)

    out = initialize(image, cam, model, TrackerParams(), det, ambiguous)
    assert out.reason == "ok" and [h.rank for h in out.hypotheses] == [0, 1]
    assert [h.flip for h in out.hypotheses] == [False, True]
    assert np.allclose(out.hypotheses[0].q_c_t, Q_C_T)
    assert np.allclose(out.hypotheses[0].cov, TrackerParams().init_covariance)
    off = initialize(image, cam, model, TrackerParams(init_ambiguous=False), det, ambiguous)
    assert off.hypotheses == () and off.reason == "no_pose: ambiguous"


def _flip(q, t, model, axis):
    """The pose rotated 180 deg about body axis `axis` through the model's box centre."""
    v = np.asarray(model.vertices, float)
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    R = dcm_from_quat(q)
    F = -np.eye(3)
    F[axis, axis] = 1.0
    return quat_from_dcm(R @ F), t + R @ c - R @ F @ c


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_discriminate_prefers_the_true_pose_over_its_flips(scene, axis):
    """On the edges where a pose and its flip differ the image decides for the truth, both
    ways round, with and without the Sun direction; a pose against itself weighs nothing."""
    cam, model, image, _ = scene
    q, t = _perturbed(1.0, 0.01)
    flip = _flip(q, t, model, axis)
    for sun in (None, SUN_C):
        d = discriminate(image, cam, model, (q, t), flip, sun_c=sun)
        assert d.weight > 100 and d.margin > 0.2, (sun, d)
        r = discriminate(image, cam, model, flip, (q, t), sun_c=sun)
        assert r.margin < -0.2
    same = discriminate(image, cam, model, (q, t), (q, t))
    assert same.weight == 0.0 and same.margin == 0.0


def test_discriminate_with_the_sun_charges_lit_edges_on_the_dark_sky(scene):
    """A pose whose lit model lies on the black sky: without the Sun its edges cannot show
    (both sides dark: not observable, no cost); with the Sun they are predicted lit and cost."""
    cam, model, image, _ = scene
    far = (Q_C_T, T_C + np.array([-0.8, 0.0, 0.0]))  # beside the target, on the black sky
    d0 = discriminate(image, cam, model, (Q_C_T, T_C), far, refine=False)
    d1 = discriminate(image, cam, model, (Q_C_T, T_C), far, refine=False, sun_c=SUN_C)
    assert d1.net_b < d0.net_b - 50.0  # the lit edges on nothing now cost
    assert d1.margin > d0.margin
    with pytest.raises(InputError):
        discriminate(np.zeros((0, 0), np.uint8), cam, model, (Q_C_T, T_C), far)


def test_lines_fix_takes_the_prediction_out(scene):
    """A refined pose's covariance holds the prediction's information; `lines_fix` keeps the
    lines' alone (the initiation's batch takes fixes as independent): with lines that measure
    4 of 6 directions, the free ones get 1/sqrt(w) times the prediction's sigma, the measured
    ones the lines' sigma, and the pose is the refined one."""
    cam, model, _, det = scene
    res = track(det, Q_C_T, T_C, P_PRIOR, cam, model)
    q0, t0 = _perturbed(0.6, 0.012)
    P = np.diag([1e-4] * 3 + [1e-5] * 3)
    H = np.diag([1e8, 1e8, 0.0, 1e9, 1e9, 0.0])  # t_z and rotation about z unmeasured
    lin = replace(res, information=H, prior_cov=P)
    w = 0.04
    ql, tl, Cl = lin.lines_fix(w)
    f = max(1.0, (lin.refined_rms_px / lin.association.sigma_px) ** 2)
    assert np.array_equal(ql, lin.q_c_t) and np.array_equal(tl, lin.t_c)
    assert np.isclose(Cl[2, 2], f * P[2, 2] / w) and np.isclose(Cl[5, 5], f * P[5, 5] / w)
    assert np.isclose(Cl[0, 0], f / (1e8 + w / 1e-4))  # measured: the lines' own variance
    assert np.all(np.linalg.eigvalsh(Cl - f * np.linalg.inv(np.linalg.inv(P) + H)) > -1e-15)
    # on the rendered frame: wider than the posterior's
    _, _, Cw = res.lines_fix()
    assert np.all(np.linalg.eigvalsh(Cw - res.fix_covariance()) > -1e-15)
    none = track(Detections(np.zeros((0, 4)), cam), q0, t0, P_PRIOR, cam, model)
    assert np.array_equal(none.lines_fix()[2], none.fix_covariance())


def test_detections_in_box_counts_midpoints_inside_the_projected_model():
    cam = load_camera("prisma")
    model = load_wireframe("tango")
    R = dcm_from_quat(Q_C_T)
    uv = (np.asarray(model.vertices) @ R.T + T_C) @ cam.K.T
    uv = uv[:, :2] / uv[:, 2:]
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    c = 0.5 * (lo + hi)
    inside = np.r_[c - 5, c + 5]  # midpoint at the box centre
    straddle = np.r_[lo - 50, hi + 40]  # end-points outside, midpoint inside
    outside = np.r_[hi + 10, hi + 30]
    det = Detections(np.array([inside, straddle, outside]), cam)
    assert detections_in_box(det, model, Q_C_T, T_C) == 2
    assert detections_in_box(Detections(np.zeros((0, 4)), cam), model, Q_C_T, T_C) == 0
    assert detections_in_box(det, model, Q_C_T, -T_C) == 0  # behind the camera


def _projected_vertices(model, cam, q, t):
    Xc = np.asarray(model.vertices) @ dcm_from_quat(q).T + t
    return Xc[:, :2] / Xc[:, 2:] * [cam.fx, cam.fy] + cam.K[:2, 2]


def test_detection_roi_holds_the_projected_model_and_grows_with_the_covariance(scene):
    cam, model, _, _ = scene
    t_far = T_C * 4.0  # the target a quarter of its size: the box is inside the frame
    roi = detection_roi(model, cam, Q_C_T, t_far, P_PRIOR, 30.0, 1.0)
    uv = _projected_vertices(model, cam, Q_C_T, t_far)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    assert roi is not None
    assert roi[0] <= lo[0] - 30 and roi[1] <= lo[1] - 30
    assert roi[2] >= hi[0] + 30 and roi[3] >= hi[1] + 30
    wide = detection_roi(model, cam, Q_C_T, t_far, 4.0 * P_PRIOR, 30.0, 1.0)
    motion = lo[0] - 30 - roi[0]  # the prediction's 3-sigma image motion
    assert motion > 5 and wide[0] == pytest.approx(roi[0] - motion)  # twice the sigma
    assert wide[3] == pytest.approx(roi[3] + motion)
    assert detection_roi(model, cam, Q_C_T, t_far, np.zeros((6, 6)), 0.0, 1.0)[0] == pytest.approx(
        lo[0]
    )
    # the whole frame: a box over most of it, a target behind the camera, a NaN covariance
    assert detection_roi(model, cam, Q_C_T, t_far, P_PRIOR, 30.0, 0.01) is None
    assert detection_roi(model, cam, Q_C_T, -t_far, P_PRIOR, 30.0, 1.0) is None
    assert detection_roi(model, cam, Q_C_T, t_far, np.full((6, 6), np.nan), 30.0, 1.0) is None


@pytest.mark.parametrize("stretch", [8.0, 1.0])
def test_lines_detected_in_a_region_are_the_whole_frames_lines_there(scene, stretch):
    cam, model, _, _ = scene
    t_far = T_C * 3.0  # 8.7 m: the whole target inside the frame
    image = render(load_mesh("tango"), cam, Q_C_T, t_far, SUN_C, rng=3).image
    roi = detection_roi(model, cam, Q_C_T, t_far, P_PRIOR, 30.0, 1.0)
    # with the contrast stretch and without it (EDLines then sees a view of the frame)
    tp = TrackerParams(detect=DetectParams(stretch_max_gain=stretch))
    part, whole = detect(image, cam, tp, roi=roi), detect(image, cam, tp)
    assert part.roi == (*np.floor(roi[:2]).astype(int), *np.ceil(roi[2:]).astype(int))
    assert whole.roi is None and len(part) >= 10

    def matched(a, pool):  # both end-points within ~1 px of one segment of the pool
        d1 = np.hypot(*(pool[:, :2] - a[:2]).T) + np.hypot(*(pool[:, 2:] - a[2:]).T)
        d2 = np.hypot(*(pool[:, 2:] - a[:2]).T) + np.hypot(*(pool[:, :2] - a[2:]).T)
        return min(d1.min(), d2.min()) < 2.0

    def within(seg, box, m=3.0):
        u, v = seg[:, [0, 2]], seg[:, [1, 3]]
        return (
            (u.min(axis=1) > box[0] + m)
            & (u.max(axis=1) < box[2] - m)
            & (v.min(axis=1) > box[1] + m)
            & (v.max(axis=1) < box[3] - m)
        )

    # in the whole frame's pixels, the same lines as the whole frame's inside the region
    assert np.mean([matched(a, whole.segments) for a in part.segments]) > 0.95
    inside = whole.segments[within(whole.segments, roi)]
    assert len(inside) >= 10 and np.mean([matched(a, part.segments) for a in inside]) > 0.95
    # the lines the association finds at the pose are the same
    q, t = _perturbed(0.2, 0.003)
    P = P_PRIOR / 100.0
    a = track(whole, q, t_far + (t - T_C), P, cam, model).association
    b = track(part, q, t_far + (t - T_C), P, cam, model).association
    assert len(a) >= 5 and set(a.edge_index.tolist()) == set(b.edge_index.tolist())
    image = scene[2]
    for bad in ((0, 0, 1, 1), (10, 10, 5, 50), (np.nan, 0, 10, 10), "box"):
        with pytest.raises(InputError, match="roi"):
            detect(image, cam, roi=bad)


@pytest.mark.parametrize(
    "q_c_t, t_c, sun_c",
    [  # roe1 (10 m along-track, the paper's first trajectory) at 113 s and 209 s
        ([-0.82, -0.56429, 0.06934, -0.06605], [-0.0012, 0.0, 10.0097], [-0.424, 0.7291, -0.5373]),
        (
            [0.99055, -0.03162, -0.11688, 0.06444],
            [-0.0023, 0.0, 10.0089],
            [-0.3671, 0.7291, -0.5777],
        ),
    ],
)
def test_initialize_with_the_loops_defaults_finds_a_target_at_ten_metres(q_c_t, t_c, sun_c):
    """The loop's pose initialization has no scenario's range prior: with roe3's (1.5-8 m) every
    answer on roe1's frames was refused or misplaced (12-20 deg off); the answer now is the
    truth within 3 deg and 2 % of the range."""
    cam, model = load_camera("prisma"), load_wireframe("tango")
    q = np.asarray(q_c_t) / np.linalg.norm(q_c_t)
    t = np.asarray(t_c)
    image = render(load_mesh("tango"), cam, q, t, np.asarray(sun_c), rng=5).image
    params = TrackerParams()
    assert params.init.range_m[1] >= 30.0
    out = initialize(image, cam, model, params)
    assert out.reason == "ok", out.reason
    h = out.hypotheses[0]
    ang, dt = pose_distance(h.q_c_t, h.t_c, q, t)
    assert ang < 3.0 and dt < 0.02 * np.linalg.norm(t)
