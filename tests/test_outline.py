"""The outline test of the association (`vision.outline`, `TrackParams.outline_probe_px`).

With space behind the target, a model edge on the target's outline is dark on its outer side in
the image; an edge the wireframe lacks just inside it (a solar-cell gap next to a dark panel's
faint rim) is not, and must not be matched to it (tumble_c seed 3702: a rival held 15 cm off in
range so). The scene: Tango's visible edges at the true pose of tests/test_tracking_refine,
drawn as a dark target (30 DN, a solar panel's level) on black space (2 DN).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.models import load_wireframe, visible_segments
from spacepose.vision.model_lines import model_lines
from spacepose.vision.outline import outline_sides, segment_sides
from spacepose.vision.silhouette import silhouette_mask
from spacepose.vision.tracker import Detections, TrackerParams, detect, track
from spacepose.vision.tracking import TrackParams, associate
from test_tracking_refine import Q_C_T, T_C

WIDE = np.diag([0.02**2] * 3 + [np.deg2rad(1.0) ** 2] * 3)
# the outline test alone (data snooping would remove the inner line before it is tested)
P = TrackParams(refine_iterations=0, outline_probe_px=3.0, snoop_nis=0)
INNER_PX = 6.0


@pytest.fixture(scope="module")
def scene():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    R = rot.dcm_from_quat(Q_C_T)
    vis = visible_segments(model, R, T_C, cam, min_length_px=20)
    seg = np.hstack([vis.uv1, vis.uv2])
    mask = silhouette_mask(model, cam, R, T_C, (cam.height, cam.width), 1)
    img = np.where(mask > 0, 30, 2).astype(np.uint8)
    ml = model_lines(model, cam, R, T_C, WIDE, P)
    outer = outline_sides(model, cam, R, T_C, ml, P.outline_probe_px)
    base = associate(seg, model, cam, Q_C_T, T_C, WIDE, P)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    on_outline = {int(e) for e, o in zip(ml.edge_index, outer, strict=True) if o != 0}
    cands = [i for i in base.det_index.tolist() if int(vis.edge_index[i]) in on_outline]
    k = max(cands, key=lambda i: length[i])
    assert length[k] > 60
    j = int(np.flatnonzero(ml.edge_index == vis.edge_index[k])[0])
    d = ml.uv2[j] - ml.uv1[j]
    inward = -outer[j] * np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return cam, model, seg, img, k, int(vis.edge_index[k]), inward


def _inner_line(seg, img, k, inward):
    """Segment k replaced by a bright line INNER_PX inside it (the rim itself not detected)."""
    s = seg[k] + INNER_PX * np.r_[inward, inward]
    out = img.copy()
    cv2.line(out, tuple(np.rint(s[:2]).astype(int)), tuple(np.rint(s[2:]).astype(int)), 90, 1)
    return np.vstack([np.delete(seg, k, axis=0), s]), out


def test_outline_sides_point_away_from_the_target(scene):
    cam, model, seg, img, k, edge, inward = scene
    R = rot.dcm_from_quat(Q_C_T)
    ml = model_lines(model, cam, R, T_C, WIDE, P)
    outer = outline_sides(model, cam, R, T_C, ml, 3.0)
    assert np.count_nonzero(outer) >= 4 and np.count_nonzero(outer == 0) >= 1
    for j in np.flatnonzero(outer):
        d = ml.uv2[j] - ml.uv1[j]
        n = outer[j] * np.array([-d[1], d[0]]) / np.linalg.norm(d)
        mid = 0.5 * (ml.uv1[j] + ml.uv2[j])
        (uo, vo), (ui, vi) = np.rint(mid + 4 * n).astype(int), np.rint(mid - 4 * n).astype(int)
        assert img[vo, uo] == 2 and img[vi, ui] == 30  # sky outside, the target inside


def test_segment_sides_see_the_dark_sky_beside_the_rim(scene):
    cam, model, seg, img, k, edge, inward = scene
    s = segment_sides(img, seg, 3.0)
    d = seg[k, 2:] - seg[k, :2]
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    col_out = 0 if n @ inward < 0 else 1
    assert s.dn[k, col_out] <= 3 and s.dn[k, 1 - col_out] >= 25
    assert 8.0 <= s.dark_dn < 25
    # a segment along the image border has no samples on one side
    border = segment_sides(img, np.array([[0.0, 100.0, 0.0, 300.0]]), 3.0)
    assert np.isnan(border.dn).sum() == 1


def test_an_inner_edge_is_not_taken_for_the_rim(scene):
    cam, model, seg, img, k, edge, inward = scene
    seg2, img2 = _inner_line(seg, img, k, inward)
    off = associate(seg2, model, cam, Q_C_T, T_C, WIDE, replace(P, outline_probe_px=0.0))
    assert edge in set(off.edge_index.tolist())  # without the test: the inner line is matched
    sides = segment_sides(img2, seg2, P.outline_probe_px)
    on = associate(seg2, model, cam, Q_C_T, T_C, WIDE, P, sides)
    assert edge not in set(on.edge_index.tolist())
    assert on.rejected["outline"] >= 1
    # every other match stays
    assert len(on) == len(off) - 1


def test_the_true_rim_is_kept_and_a_dark_target_changes_nothing(scene):
    cam, model, seg, img, k, edge, inward = scene
    base = associate(seg, model, cam, Q_C_T, T_C, WIDE, replace(P, outline_probe_px=0.0))
    on = associate(seg, model, cam, Q_C_T, T_C, WIDE, P, segment_sides(img, seg, 3.0))
    np.testing.assert_array_equal(on.edge_index, base.edge_index)  # every true edge kept
    # a target in shadow (below the dark level): the inner line is no longer rejected
    seg2, img2 = _inner_line(seg, img, k, inward)
    dark = np.where(img2 == 30, 5, img2).astype(np.uint8)
    dark[dark == 90] = 7
    got = associate(seg2, model, cam, Q_C_T, T_C, WIDE, P, segment_sides(dark, seg2, 3.0))
    assert edge in set(got.edge_index.tolist())


def test_the_tracker_applies_it_with_space_behind_the_target_only(scene):
    cam, model, seg, img, k, edge, inward = scene
    seg2, img2 = _inner_line(seg, img, k, inward)
    tp = TrackerParams(track=P)
    sides = segment_sides(img2, seg2, P.outline_probe_px)
    space = Detections(seg2, cam, dark_background=True, sides=sides)
    earth = Detections(seg2, cam, dark_background=False, sides=sides)
    assert edge not in set(track(space, Q_C_T, T_C, WIDE, cam, model, tp).association.edge_index)
    assert edge in set(track(earth, Q_C_T, T_C, WIDE, cam, model, tp).association.edge_index)
    # detect() samples the sides only when the test is on and the background is space
    assert detect(img2, cam, tp, dark_background=True).sides is not None
    assert detect(img2, cam, tp, dark_background=False).sides is None
    off = TrackerParams(track=replace(P, outline_probe_px=0.0))
    assert detect(img2, cam, off, dark_background=True).sides is None
    assert TrackParams().outline_probe_px == 3.0  # on by default


def test_a_sliver_of_the_target_beside_a_line_makes_it_no_outline_edge():
    """A thin face beside a model line (a panel's side face at a grazing angle, ~4 px wide):
    the sky is 6 px away, but the image 3 px away is still the target, so the line is not an
    outline edge (it was, sampled at 6 px only, and true rims were refused on tumble_d)."""
    from spacepose.models import Wireframe

    cam = load_camera("prisma")
    z = 5.0
    w = 4.0 * z / cam.fx  # 4 px
    V = [[-0.3, -0.3, 0], [0.3, -0.3, 0], [0.3, 0.3, 0], [-0.3, 0.3, 0]]
    V += [[0.3 + w, -0.3, 0], [0.3 + w, 0.3, 0]]
    E = [(0, 1), (1, 2), (2, 3), (3, 0), (1, 4), (4, 5), (5, 2)]
    F = [[0, 3, 2, 1], [1, 2, 5, 4]]
    model = Wireframe(name="plate", vertices=V, edges=E, faces=F)
    R, t = np.eye(3), np.array([0.0, 0.0, z])
    ml = model_lines(model, cam, R, t, np.eye(6) * 1e-8, TrackParams(min_model_px=5.0))
    sides = outline_sides(model, cam, R, t, ml, 3.0).tolist()
    out = dict(zip(ml.edge_index.tolist(), sides, strict=True))
    assert out[1] == 0  # the square's edge with the sliver beside it
    assert out[0] != 0 and out[2] != 0 and out[3] != 0  # the square's free edges


def test_a_halo_beside_the_rim_is_still_sky(scene):
    """Blur or blooming lifts the sky beside a lit rim a few DN over the dark level: still
    dark against the face (INNER_RATIO), so the rim is kept; a halo as bright as the face
    would not be."""
    cam, model, seg, img, k, edge, inward = scene
    mask = (img > 10).astype(np.uint8)
    ring = (cv2.dilate(mask, np.ones((9, 9), np.uint8)) > 0) & (mask == 0)
    for halo, kept in ((12, True), (28, False)):
        lit = img.copy()
        lit[ring] = halo
        sides = segment_sides(lit, seg, 3.0)
        assert sides.dark_dn < 12
        got = associate(seg, model, cam, Q_C_T, T_C, WIDE, P, sides)
        assert (edge in set(got.edge_index.tolist())) == kept


def test_sides_of_other_segments_are_refused(scene):
    from spacepose.errors import InputError

    cam, model, seg, img, k, edge, inward = scene
    with pytest.raises(InputError, match="rows for"):
        associate(seg, model, cam, Q_C_T, T_C, WIDE, P, segment_sides(img, seg[:-1], 3.0))
