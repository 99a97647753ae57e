"""Pose initialization: segments, WGE, feature groups, pose recovery, bad inputs, SPEED+ check."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from spacepose.camera import Camera, load_camera
from spacepose.errors import InputError, NoPoseFound
from spacepose.models import Wireframe, load_mesh, load_wireframe
from spacepose.rotations import attitude_error_euler, dcm_from_quat, quat_from_dcm
from spacepose.vision import (
    EdgeParams,
    ImageSizeError,
    InitParams,
    PoseEstimate,
    detect_segments,
    image_groups,
    initialize_pose,
    model_features,
    model_groups,
)
from spacepose.vision.edges import (
    gradient_magnitude,
    roi_from_straight_segments,
    weak_gradient_elimination,
)
from spacepose.vision.evaluate import evaluate_folder, pose_from_speed, read_labels

REPO = Path(__file__).resolve().parents[1]
SPEEDPLUS = next(
    (
        p
        for p in (
            Path("/work/shared/data/speedplus"),
            REPO.parent / "shared" / "data" / "speedplus",
        )
        if (p / "labels.json").is_file()
    ),
    None,
)


@pytest.fixture(scope="module")
def prisma() -> Camera:
    return load_camera("prisma")


@pytest.fixture(scope="module")
def tango() -> Wireframe:
    return load_wireframe("tango")


def _box_wireframe(a=0.6, b=0.4, c=0.3) -> Wireframe:
    x, y, z = a / 2, b / 2, c / 2
    V = [[sx * x, sy * y, sz * z] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)]
    E = [(0, 1), (2, 3), (0, 2), (1, 3), (4, 5), (6, 7), (4, 6), (5, 7)]
    E += [(0, 4), (1, 5), (2, 6), (3, 7)]
    F = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return Wireframe(name="box", vertices=V, edges=E, faces=F)


def _draw_polygons(shape, polys, values, noise=2.0, blur=0.8, seed=0, background=None):
    h, w = shape
    ss = 8
    big = (
        np.zeros((h * ss, w * ss), np.float32)
        if background is None
        else cv2.resize(
            background.astype(np.float32), (w * ss, h * ss), interpolation=cv2.INTER_LINEAR
        )
    )
    for poly, val in zip(polys, values, strict=True):
        pts = np.rint((np.asarray(poly) + 0.5) * ss - 0.5).astype(np.int32)
        cv2.fillPoly(big, [pts], float(val))
    img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), blur)
    img += np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _render(camera, q, t, sun=(0.3, -0.4, -0.85), seed=0):
    from spacepose.render import render

    return render(load_mesh("tango"), camera, q, t, np.asarray(sun), rng=seed).image


# ---------------------------------------------------------------------------------------------
# image processing


def test_segments_recover_drawn_edges():
    quad = np.array([[210.0, 150.0], [520.0, 190.0], [480.0, 420.0], [180.0, 380.0]])
    tri = np.array([[560.0, 300.0], [700.0, 330.0], [610.0, 470.0]])
    img = _draw_polygons((580, 752), [quad, tri], [200, 120])
    seg = detect_segments(img)
    assert len(seg) >= 7
    ep = seg.endpoints
    for poly in (quad, tri):
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            d1 = np.maximum(
                np.linalg.norm(ep[:, :2] - a, axis=1), np.linalg.norm(ep[:, 2:] - b, axis=1)
            )
            d2 = np.maximum(
                np.linalg.norm(ep[:, :2] - b, axis=1), np.linalg.norm(ep[:, 2:] - a, axis=1)
            )
            assert np.minimum(d1, d2).min() < 2.0, f"edge {a}->{b} not recovered"
    # the ROI holds both polygons
    u0, v0, u1, v1 = seg.roi
    assert u0 <= 180 and v0 <= 150 and u1 >= 700 and v1 >= 470


def test_segments_scale_with_image_size():
    """The same scene at 752x580 and 1920x1200 (scaled) gives the same segments (scaled)."""
    quad = np.array([[210.0, 150.0], [520.0, 190.0], [480.0, 420.0], [180.0, 380.0]])
    small = detect_segments(_draw_polygons((580, 752), [quad], [200]))
    f = 1920 / 752
    big = detect_segments(
        _draw_polygons((1200, 1920), [quad * f + [0, -(580 * f - 1200) / 2]], [200])
    )
    assert len(small) == len(big) == 4
    L_small = np.sort(small.lengths) * f
    L_big = np.sort(big.lengths)
    assert np.allclose(L_small, L_big, rtol=0.03)


def test_wge_removes_smooth_textured_background():
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (580, 752)).astype(np.float32), (0, 0), 12.0)
    tex = 90 + 40 * tex / np.abs(tex).max()  # soft clouds, +-40 grey levels
    quad = np.array([[300.0, 220.0], [460.0, 240.0], [450.0, 360.0], [290.0, 340.0]])
    img = _draw_polygons((580, 752), [quad], [250], background=tex, noise=1.5)
    _, _, _, mag = gradient_magnitude(img, 0.9)
    wge, level, _ = weak_gradient_elimination(mag, 93.0, 0.06, 0.25)
    mask = np.zeros(img.shape, np.uint8)
    cv2.fillPoly(mask, [np.rint(quad).astype(np.int32)], 1)
    near = cv2.dilate(mask, np.ones((9, 9), np.uint8)) - cv2.erode(mask, np.ones((9, 9), np.uint8))
    far = near == 0
    assert np.count_nonzero(wge[far]) < 0.005 * far.sum()  # the background is gone
    assert np.count_nonzero(wge[near > 0]) > 0.3 * near.sum() / 4.5  # the edges stay
    seg = detect_segments(img)
    u0, v0, u1, v1 = seg.roi
    assert 250 < u0 <= 290 and 180 < v0 <= 220 and 460 <= u1 < 510 and 360 <= v1 < 410
    assert len(seg) == 4


def test_roi_locates_straight_target_among_saturated_clouds():
    """High-contrast, saturated cloud blobs over the whole frame survive WGE; the ROI must still
    be the compact cluster of long straight edges (the target), not the frame."""
    rng = np.random.default_rng(5)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (580, 752)).astype(np.float32), (0, 0), 6.0)
    noise /= noise.std()
    clouds = np.where(noise > 0.6, 235.0, 25.0).astype(np.float32)  # saturated, wavy borders
    clouds = cv2.GaussianBlur(clouds, (0, 0), 1.2)
    quad = np.array([[470.0, 330.0], [590.0, 350.0], [575.0, 450.0], [455.0, 430.0]])
    inner = np.array([[480.0, 340.0], [580.0, 357.0], [567.0, 440.0], [465.0, 423.0]])
    img = _draw_polygons((580, 752), [quad, inner], [60, 150], background=clouds, noise=1.5)
    params = EdgeParams()
    seg = detect_segments(img, params=params)
    u0, v0, u1, v1 = seg.roi
    assert seg.stats["clutter"]
    assert u0 <= 455 and v0 <= 330 and u1 >= 590 and v1 >= 450, seg.roi
    assert (u1 - u0) * (v1 - v0) < 0.2 * img.size, seg.roi
    # the straight target edges are found
    mids = seg.midpoints
    inside = (mids[:, 0] > 445) & (mids[:, 0] < 600) & (mids[:, 1] > 320) & (mids[:, 1] < 460)
    assert inside.sum() >= 4
    # without the straight-line ROI the clutter takes the frame (the failure this guards)
    base = detect_segments(img, params=EdgeParams(roi_straight_area=0.0))
    bu0, bv0, bu1, bv1 = base.roi
    assert (bu1 - bu0) * (bv1 - bv0) > (u1 - u0) * (v1 - v0)


def test_detect_segments_rectifies_with_distortion():
    cam = load_camera("speedplus")
    # a square of straight 3D edges, projected with distortion: straight after rectification
    X = np.array([[-0.6, -0.4, 4.0], [0.7, -0.45, 4.2], [0.75, 0.5, 4.1], [-0.55, 0.45, 3.9]])
    ss = np.linspace(0, 1, 60)[:, None]
    boundary = np.vstack([X[k] + ss * (X[(k + 1) % 4] - X[k]) for k in range(4)])
    img = _draw_polygons((1200, 1920), [cam.project(boundary)], [210])
    seg = detect_segments(img, cam)
    assert seg.rectified
    ideal = X[:, :2] / X[:, 2:] * [cam.fx, cam.fy] + cam.K[:2, 2]
    ep = seg.endpoints
    for k in range(4):
        a, b = ideal[k], ideal[(k + 1) % 4]
        d = np.minimum(
            np.maximum(
                np.linalg.norm(ep[:, :2] - a, axis=1), np.linalg.norm(ep[:, 2:] - b, axis=1)
            ),
            np.maximum(
                np.linalg.norm(ep[:, :2] - b, axis=1), np.linalg.norm(ep[:, 2:] - a, axis=1)
            ),
        )
        assert d.min() < 4.0


# ---------------------------------------------------------------------------------------------
# groups


def test_model_groups_of_a_box_are_cached():
    box = _box_wireframe()
    g = model_groups(box)
    c = g.counts()
    assert c["tetrad_closed"] == 6  # the faces
    assert c["parallel"] == 18  # 3 directions x C(4, 2)
    assert c["triad_open"] > 0 and c["tetrad_open"] > 0
    assert c["proximity"] == 0  # no antennae
    assert all(g["tetrad_closed"].planar)
    assert model_groups(box) is g  # cached
    feats = model_features(box)
    assert any(proper for _, proper in feats.symmetries)  # a box has rotational symmetries


def test_image_groups_of_a_projected_box(prisma):
    box = _box_wireframe()
    R = dcm_from_quat(np.array([0.88, 0.25, 0.35, 0.2]) / np.linalg.norm([0.88, 0.25, 0.35, 0.2]))
    t = np.array([0.05, -0.02, 3.0])
    V = box.vertices @ R.T + t
    uv = prisma.project(V)
    polys, vals = [], []
    for k, f in enumerate(box.faces):
        n = box.face_normals[k] @ R.T
        if n @ V[f].mean(axis=0) < 0:
            polys.append(uv[f])
            vals.append(80 + 50 * k)
    img = _draw_polygons((580, 752), polys, vals)
    seg = detect_segments(img, prisma)
    groups, _ = image_groups(seg)
    c = groups.counts()
    assert c["tetrad_closed"] >= 1 and c["triad_open"] >= 2 and c["parallel"] >= 2
    assert groups["tetrad_closed"].points.shape[1:] == (4, 2)


# ---------------------------------------------------------------------------------------------
# pose initialization


def _check_pose(est, q, t, max_deg=5.0, max_frac=0.05):
    assert isinstance(est, PoseEstimate)
    e_r = np.rad2deg(attitude_error_euler(est.q_c_t, q))
    e_t = t - est.t_c
    assert np.abs(e_r).max() < max_deg, e_r
    assert np.linalg.norm(e_t) < max_frac * np.linalg.norm(t), e_t


CASES = [  # (q_c_t, t_c): lit, fully in view, 8-15 m
    (quat_from_dcm(cv2.Rodrigues(np.array([2.0, 0.6, -0.4]))[0]), np.array([0.1, -0.05, 9.0])),
    (quat_from_dcm(cv2.Rodrigues(np.array([0.4, 2.4, 0.3]))[0]), np.array([-0.2, 0.1, 12.0])),
]


def test_pose_init_recovers_rendered_pose(prisma, tango):
    q, t = CASES[0]
    img = _render(prisma, q, t)
    est = initialize_pose(img, prisma, tango)
    _check_pose(est, q, t)
    assert est.reprojection_error_px < 2.0
    assert est.hypotheses_tried > 0 and len(est.candidates) >= 1
    assert set(est.timings) == {
        "image_processing",
        "hypotheses",
        "refinement",
        "verification",
        "view_sphere",
    }
    assert est.runtime_s > 0
    # deterministic: the same image gives the same pose
    est2 = initialize_pose(img, prisma, tango)
    assert np.allclose(est.q_c_t, est2.q_c_t) and np.allclose(est.t_c, est2.t_c)


@pytest.mark.slow
def test_pose_init_rendered_poses(prisma, tango):
    q, t = CASES[1]
    _check_pose(initialize_pose(_render(prisma, q, t, seed=1), prisma, tango), q, t)


def test_pose_init_from_file(tmp_path, prisma, tango):
    q, t = CASES[0]
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), _render(prisma, q, t))
    _check_pose(initialize_pose(path, prisma, tango), q, t)


# ---------------------------------------------------------------------------------------------
# bad inputs


@pytest.mark.parametrize(
    "kind, words",
    [("blank", "blank"), ("saturated", "saturated"), ("noise", "noise"), ("dark", "blank")],
)
def test_no_pose_found_for_bad_images(prisma, tango, kind, words):
    rng = np.random.default_rng(0)
    img = {
        "blank": np.zeros((580, 752), np.uint8),
        "saturated": np.full((580, 752), 255, np.uint8),
        "noise": rng.integers(0, 256, (580, 752)).astype(np.uint8),
        "dark": np.full((580, 752), 3, np.uint8),
    }[kind]
    with pytest.raises(NoPoseFound, match=words):
        initialize_pose(img, prisma, tango)


def test_no_pose_found_for_wrong_size_and_bad_files(tmp_path, prisma, tango):
    with pytest.raises(ImageSizeError, match="752x580"):
        initialize_pose(np.zeros((100, 120), np.uint8), prisma, tango)
    # ImageSizeError is both kinds of error
    with pytest.raises(NoPoseFound):
        initialize_pose(np.zeros((100, 120), np.uint8), prisma, tango)
    with pytest.raises(InputError):
        initialize_pose(np.zeros((100, 120), np.uint8), prisma, tango)
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not an image at all")
    with pytest.raises(InputError, match="not a readable image"):
        initialize_pose(bad, prisma, tango)
    with pytest.raises(InputError, match="not found"):
        initialize_pose(tmp_path / "missing.png", prisma, tango)
    with pytest.raises(InputError):
        initialize_pose(np.zeros((580, 752, 2)), prisma, tango)
    with pytest.raises(InputError):
        initialize_pose(np.zeros((580, 752), np.uint8), prisma, "tango")


def test_no_pose_found_for_few_segments(prisma, tango):
    img = _draw_polygons(
        (580, 752), [np.array([[300.0, 280.0], [420.0, 285.0], [420.0, 300.0]])], [200]
    )
    with pytest.raises(NoPoseFound, match="segment|hypothes|trustworthy|candidate"):
        initialize_pose(img, prisma, tango)


def test_no_pose_found_when_target_leaves_the_frame(prisma, tango):
    # close range, target centred near the image corner: most of it outside the frame
    q = quat_from_dcm(cv2.Rodrigues(np.array([2.0, 0.6, -0.4]))[0])
    t = np.array([0.55, 0.42, 3.2])
    img = _render(prisma, q, t)
    with pytest.raises(NoPoseFound):
        initialize_pose(img, prisma, tango)


def test_init_params_validation():
    with pytest.raises(InputError):
        InitParams(range_m=(30.0, 3.0))
    with pytest.raises(InputError):
        InitParams(kinds=("nonsense",))
    with pytest.raises(InputError):
        EdgeParams(wge_percentile=100.0)


# ---------------------------------------------------------------------------------------------
# evaluation


def test_evaluate_folder_project_and_speed_labels(tmp_path, prisma, tango):
    data = tmp_path / "data"
    data.mkdir()
    q, t = CASES[0]
    cv2.imwrite(str(data / "a.png"), _render(prisma, q, t))
    (data / "a.json").write_text(json.dumps({"q_c_t": list(q), "t_c_m": list(t)}))
    cv2.imwrite(str(data / "b.png"), np.zeros((580, 752), np.uint8))  # unlabelled, no pose
    res = evaluate_folder(data, prisma, tango, out_dir=tmp_path / "out")
    by = {r.file: r for r in res.results}
    assert by["a.png"].labelled and by["a.png"].success
    assert np.abs(by["a.png"].E_R_deg).max() < 5
    assert not by["b.png"].labelled and not by["b.png"].found and by["b.png"].reason
    assert res.summary["all"]["success_rate"] == 1.0
    assert res.csv_path.is_file() and res.markdown_path.is_file()
    assert "Table 1" in res.markdown_path.read_text()
    assert (res.overlay_dir / "a.png").is_file() and (res.overlay_dir / "b.png").is_file()
    # SPEED-style labels.json: q_vbs2tango_true is q_c_t numerically (R_c_t = dcm(q)^T)
    (data / "labels.json").write_text(
        json.dumps(
            {
                "images": {
                    "a.png": {"q_vbs2tango_true": list(q), "r_Vo2To_vbs_true": list(t)},
                    "b.png": None,
                }
            }
        )  # fmt: skip
    )
    labels = read_labels(data)
    assert np.allclose(np.abs(labels["a.png"][0] @ q), 1.0) and labels["b.png"] is None
    qs, ts = pose_from_speed(q, t)
    assert np.allclose(dcm_from_quat(qs), dcm_from_quat(q))


def test_speed_labels_choose_the_speed_body_frame_model(tmp_path, monkeypatch):
    """SPEED/SPEED+ labels are poses of the SPEED body frame: with no model given the folder is
    evaluated with `tango-speed` (with `tango` every answer would be off by the frames'
    difference, or refused); other labels keep `tango`."""
    import spacepose.vision.evaluate as ev

    speed, own = tmp_path / "speed", tmp_path / "own"
    for d in (speed, own):
        d.mkdir()
        cv2.imwrite(str(d / "a.png"), np.zeros((580, 752), np.uint8))
    lab = {"q_vbs2tango_true": [1.0, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 8.0]}
    (speed / "labels.json").write_text(json.dumps({"images": {"a.png": lab}}))
    (own / "a.json").write_text(json.dumps({"q_c_t": [1.0, 0, 0, 0], "t_c_m": [0, 0, 8.0]}))
    assert ev.speed_style_labels(speed) and not ev.speed_style_labels(own)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "labels.json").write_text("{not json")
    assert not ev.speed_style_labels(tmp_path / "bad")  # read_labels names that error
    used = []

    def record_model(folder, names, labels, cam, mdl, *rest):
        used.append(mdl.name)
        raise RuntimeError("stop")  # the model is all this test needs

    monkeypatch.setattr(ev, "_evaluate", record_model)
    for d in (speed, own):
        with pytest.raises(RuntimeError, match="stop"):
            ev.evaluate_folder(d, out_dir=tmp_path / f"out_{d.name}")
    assert used == ["tango-speed", "tango"]
    # and the folder's own camera.json, when it has one (SPEED+ folders do)
    (speed / "camera.json").write_text("{}")
    asked = []
    real_load = ev.load_camera
    monkeypatch.setattr(ev, "load_camera", lambda c: asked.append(c) or real_load("prisma"))
    for d in (speed, own):
        with pytest.raises(RuntimeError, match="stop"):
            ev.evaluate_folder(d, out_dir=tmp_path / f"cam_{d.name}")
    assert asked == [speed / "camera.json", "prisma"]


# ---------------------------------------------------------------------------------------------
# SPEED+ sample images (real evidence, not tuned on): report, do not require success


@pytest.mark.shared
@pytest.mark.slow
def test_speedplus_labelled_images(tmp_path, record_property):
    if SPEEDPLUS is None:
        pytest.skip("../shared/data/speedplus is absent")
    cam = load_camera(SPEEDPLUS / "camera.json")
    model = load_wireframe("tango-speed")
    labels = json.loads((SPEEDPLUS / "labels.json").read_text())["images"]
    done = 0
    for name, lab in labels.items():
        if lab is None:
            continue
        q, t = pose_from_speed(lab["q_vbs2tango_true"], lab["r_Vo2To_vbs_true"])
        try:
            est = initialize_pose(SPEEDPLUS / name, cam, model)
        except NoPoseFound as exc:
            assert str(exc)
            record_property(name, f"NoPoseFound: {exc}")
            print(f"{name}: NoPoseFound: {exc}")
        else:
            e_r = np.rad2deg(attitude_error_euler(est.q_c_t, q))
            e_t = t - est.t_c
            record_property(
                name, f"E_R={np.round(e_r, 2).tolist()} E_T={np.round(e_t, 3).tolist()}"
            )
            print(
                f"{name}: E_R {np.round(e_r, 2)} deg, E_T {np.round(e_t, 3)} m, "
                f"{est.runtime_s:.2f} s"
            )
            assert np.all(np.isfinite(e_r)) and np.all(np.isfinite(e_t))
        done += 1
    assert done == 5


def test_straight_roi_links_the_fragments_of_a_target_larger_than_the_frame():
    """A close target's textured face breaks its outline into straight fragments several cells
    apart: the ROI must gather them (link distance grown until the cluster holds most of the
    evidence)."""
    # the outline of a 400 x 160 px face in 40 px fragments with 50 px gaps (4 cells); one
    # piece (against the sky, long and quiet) weighs most
    segs, w = [], []
    for u in range(40, 440, 90):
        segs += [[u, 200, u + 40, 200], [u, 360, u + 40, 360]]
        w += [60.0, 60.0]
    for x in (40, 440):
        segs += [[x, 200, x, 240], [x, 290, x, 330]]
        w += [60.0, 60.0]
    segs += [[130, 199, 210, 199]]
    w += [400.0]
    seg, wt = np.array(segs, float), np.array(w)
    roi = roi_from_straight_segments((580, 752), seg, wt, 12, 8.0)
    assert roi[0] <= 40 and roi[1] <= 200 and roi[2] >= 440 and roi[3] >= 360, roi
    # one-cell links only (the behaviour before): the ROI is a fragment of one edge
    small = roi_from_straight_segments((580, 752), seg, wt, 12, 8.0, max_link_cells=1)
    assert (small[2] - small[0]) * (small[3] - small[1]) < 0.1 * (roi[2] - roi[0]) * (
        roi[3] - roi[1]
    )
    # (clouds: test_roi_locates_straight_target_among_saturated_clouds and the Earth sets)


def test_close_rendered_target_larger_than_the_frame_gives_segments(prisma):
    """The image loop's frame at 3.7 m (roe3, t = 112 s): a lit MLI face and a dark face run out
    of the frame; the clutter test fires on the texture. Before the ROI links fragments, the
    straight-line ROI kept one piece of one edge and pose initialization saw 1 segment."""
    from spacepose.render import RenderSettings, render

    q = [-0.83458519, -0.54257116, 0.06951036, -0.06521043]
    t = [-0.37372273, -0.02667827, 3.67352036]
    sun = [-0.42455558, 0.72905312, -0.53687439]
    mesh = load_mesh("tango-speed")
    img = render(mesh, prisma, q, t, sun, settings=RenderSettings(), rng=7).image
    seg = detect_segments(img, prisma)
    u0, v0, u1, v1 = seg.roi
    assert len(seg.endpoints) >= 8, (len(seg.endpoints), seg.roi, seg.stats.get("roi_mode"))
    assert (u1 - u0) * (v1 - v0) > 0.1 * img.size


def test_earth_clutter_is_not_called_a_target_beyond_the_frame(tmp_path):
    """A dark target over a bright cloud field (realistic render, seed 404 image 2, the target
    137 x 82 px well inside the frame): the straight-line evidence of the clouds reaches three
    sides of the image. The refusal says so; it used to say "target extends beyond the frame",
    which was false (15 of 100 such renders)."""
    from spacepose.render.realism import make_realistic_dataset

    cam, model = load_camera("prisma"), load_wireframe("tango-speed")
    make_realistic_dataset(3, tmp_path, cam, earth_fraction=1.0, seed=404)
    lab = json.loads((tmp_path / "img_00002.json").read_text())
    u0, v0, u1, v1 = lab["bbox_px"]
    assert lab["earth"] and u0 > 8 and v0 > 8 and u1 < cam.width - 8 and v1 < cam.height - 8
    img = cv2.imread(str(tmp_path / "img_00002.png"), cv2.IMREAD_GRAYSCALE)
    with pytest.raises(NoPoseFound, match="not isolated from the background") as exc:
        initialize_pose(img, cam, model)
    assert "beyond the frame: the region" not in str(exc.value)


def test_one_bad_image_is_its_own_row_not_the_end_of_the_folder(tmp_path, prisma, tango):
    """A 1x1 image in a labelled folder is a "no pose" row with the reason (it ended the whole
    evaluation with an InputError that did not name the file); the other images are scored."""
    data = tmp_path / "data"
    data.mkdir()
    cv2.imwrite(str(data / "a.png"), np.zeros((1, 1), np.uint8))
    cv2.imwrite(str(data / "b.png"), np.zeros((580, 752), np.uint8))
    res = evaluate_folder(data, prisma, tango, out_dir=tmp_path / "out", overlays=False)
    by = {r.file: r for r in res.results}
    assert not by["a.png"].found and "(1, 1)" in by["a.png"].reason
    assert not by["b.png"].found and by["b.png"].reason


def test_evaluate_image_raises_for_a_camera_or_model_of_the_wrong_type(tmp_path, prisma, tango):
    """Only the image's own problems become a "no pose" row: a wrong camera or model would
    otherwise turn every row of a folder into a refusal."""
    from spacepose.vision.evaluate import evaluate_image

    f = tmp_path / "a.png"
    cv2.imwrite(str(f), np.zeros((580, 752), np.uint8))
    with pytest.raises(InputError, match="camera must be a Camera"):
        evaluate_image(f, "prisma", tango)
    with pytest.raises(InputError, match="model must be a Wireframe"):
        evaluate_image(f, prisma, "tango")
    res, est, _ = evaluate_image(f, prisma, tango)
    assert est is None and not res.found and res.reason
