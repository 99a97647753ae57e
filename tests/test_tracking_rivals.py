"""The rival-detection test of the association (`TrackParams.rival_offset_px`).

A wireframe lacks some of the edges a camera sees: a panel's second face a few px from its
first, a material boundary on a flat face. When such an edge lies beside a model line, nearer the
prediction than the true edge, the assignment takes it and the filter follows it in whatever
direction the other lines leave weak (intermediate_axis_b seed 3602: 7-8 px off at the truth,
19 deg in 45 s). The test leaves such a model line unmatched while both detections compete in its
gate, and keeps it once the gates have shrunk past the rival; fragments of one edge are never
rivals. The scene: Tango's visible edges projected at the true pose (tests/test_tracking_refine).
The test is off by default (TrackParams, and the image loop's filter updates,
`ImageLoopParams.update_rival_offset_px`): an option, measured in docs/images_loop.md.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.errors import InputError
from spacepose.models import load_wireframe, visible_segments
from spacepose.vision.tracking import TrackParams, associate
from test_tracking_refine import Q_C_T, T_C  # the same 3/4 view of Tango at 2.9 m

WIDE = np.diag([0.02**2] * 3 + [np.deg2rad(1.0) ** 2] * 3)  # gates of tens of px
TIGHT = np.diag([0.0005**2] * 3 + [np.deg2rad(0.02) ** 2] * 3)  # gates at their 4 px base
# the rival test alone (snooping would remove the rivals first)
NO_REFINE = TrackParams(refine_iterations=0, rival_offset_px=2.5, snoop_nis=0)


@pytest.fixture(scope="module")
def scene():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    vis = visible_segments(model, rot.dcm_from_quat(Q_C_T), T_C, cam, min_length_px=20)
    seg = np.hstack([vis.uv1, vis.uv2])
    # the longest edge the association matches as it is (some have a parallel model line close
    # by in this view and are left to the model-side ambiguity test)
    A = associate(seg, model, cam, Q_C_T, T_C, WIDE, NO_REFINE)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    k = max(A.det_index.tolist(), key=lambda i: length[i])
    assert length[k] > 100
    return cam, model, seg, k, int(vis.edge_index[k])


def _normal(s):
    d = s[2:] - s[:2]
    return np.array([-d[1], d[0]]) / np.linalg.norm(d)


def _with_rival(seg, k, offset_px):
    """The segments plus a copy of segment k moved offset_px along its image normal."""
    n = _normal(seg[k])
    return np.vstack([seg, seg[k] + offset_px * np.r_[n, n]])


def _matched(A, edge):
    return edge in set(A.edge_index.tolist())


def test_a_double_edge_in_a_wide_gate_leaves_the_line_unmatched(scene):
    cam, model, seg, k, edge = scene
    segs = _with_rival(seg, k, 7.0)
    off = associate(segs, model, cam, Q_C_T, T_C, WIDE, replace(NO_REFINE, rival_offset_px=0.0))
    assert _matched(off, edge)  # the former behaviour: one of the two is taken
    A = associate(segs, model, cam, Q_C_T, T_C, WIDE, NO_REFINE)
    assert not _matched(A, edge)
    base = associate(seg, model, cam, Q_C_T, T_C, WIDE, NO_REFINE)
    assert A.rejected["ambiguous"] == base.rejected["ambiguous"] + 2  # the edge and its rival
    assert len(A) == len(off) - 1  # the other lines are untouched


def test_the_test_keeps_the_line_when_the_prediction_is_closer_to_the_rival(scene):
    """The failure it is for: the prediction lies nearer the rival, and without the test the
    rival is matched (7 px off at the truth)."""
    cam, model, seg, k, edge = scene
    segs = _with_rival(seg, k, 7.0)
    # shift the prediction: move the target so that edge k's projection goes ~5 px towards the
    # rival (translation in the image plane at the edge's depth)
    n = _normal(seg[k])
    t_pred = T_C + np.r_[n * 5.0 * T_C[2] / cam.fx, 0.0]
    off = associate(segs, model, cam, Q_C_T, t_pred, WIDE, replace(NO_REFINE, rival_offset_px=0))
    i = list(off.edge_index).index(edge)
    assert off.det_index[i] == len(seg)  # the rival won
    A = associate(segs, model, cam, Q_C_T, t_pred, WIDE, NO_REFINE)
    assert not _matched(A, edge)


def test_a_tight_gate_keeps_the_true_edge(scene):
    cam, model, seg, k, edge = scene
    A = associate(_with_rival(seg, k, 7.0), model, cam, Q_C_T, T_C, TIGHT, NO_REFINE)
    i = list(A.edge_index).index(edge)
    assert A.det_index[i] == k
    assert A.distance_px[i] < 0.1


def test_fragments_of_one_edge_are_not_rivals(scene):
    cam, model, seg, k, edge = scene
    s = seg[k]
    mid = 0.5 * (s[:2] + s[2:])
    n = _normal(s)
    frag = np.vstack([np.r_[s[:2], mid], np.r_[mid, s[2:]] + 0.8 * np.r_[n, n]])
    segs = np.vstack([np.delete(seg, k, axis=0), frag])
    A = associate(segs, model, cam, Q_C_T, T_C, WIDE, NO_REFINE)
    base = associate(seg, model, cam, Q_C_T, T_C, WIDE, NO_REFINE)
    assert _matched(A, edge)
    assert A.rejected["ambiguous"] == base.rejected["ambiguous"]  # the model-side test's own
    assert A.rejected["duplicate"] == base.rejected["duplicate"] + 1  # the shorter fragment


def test_a_line_left_out_is_neither_a_match_nor_a_miss_in_the_track_score(scene):
    """The hypothesis test weighs the parallel filters by their track score: counting a line the
    rival test left out as a miss would penalise a pose on real edges beside unmodelled ones
    (cell gaps) against a flip whose lines fall on nothing (tumble_c seed 3702: a symmetric
    flip won its set and was tracked 80 s)."""
    from spacepose.vision.tracker import Detections, TrackerParams, track

    cam, model, seg, k, edge = scene
    segs = _with_rival(seg, k, 7.0)
    det = Detections(segs, cam)
    tp = TrackerParams(track=NO_REFINE)
    off = track(
        det, Q_C_T, T_C, WIDE, cam, model, replace(tp, track=replace(NO_REFINE, rival_offset_px=0))
    )
    on = track(det, Q_C_T, T_C, WIDE, cam, model, tp)
    assert list(on.association.rival_edge_index) == [edge]
    i = list(off.association.edge_index).index(edge)
    gain = 0.5 * (tp.ll_gate_nis - min(off.association.nis[i], tp.ll_gate_nis))
    assert on.log_likelihood == pytest.approx(off.log_likelihood - gain, abs=1e-9)


def test_off_by_default_in_the_tracker_and_the_loop():
    """Off in both (docs/images_loop.md, "Rival detections": it ended seed 3602's wrong first
    track but hid a wrong flip's misfit from the NIS test on tumble_c)."""
    from spacepose.navigation.image_loop_params import ImageLoopParams

    assert TrackParams().rival_offset_px == 0.0
    assert ImageLoopParams().update_rival_offset_px == 0.0
    with pytest.raises(InputError, match="update_rival_offset_px"):
        ImageLoopParams(update_rival_offset_px=-1.0)


def test_rival_offset_must_be_finite_and_non_negative():
    with pytest.raises(InputError, match="rival_offset_px"):
        TrackParams(rival_offset_px=-1.0)
    with pytest.raises(InputError, match="rival_offset_px"):
        TrackParams(rival_offset_px=float("nan"))
