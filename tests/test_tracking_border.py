"""Model lines just outside the frame in the association's ambiguity test
(`TrackParams.border_margin_px`, `vision.model_lines.border_lines`).

At close range the target is larger than the frame and its edges cross the border. When the
prediction is a few pixels off, a model line predicted just outside the frame is in fact inside
it, and its detection is taken for a parallel neighbour that is predicted inside. The scene is
roe3 seed 2504 at t = 103 s with the Earth behind the target: Tango's solar panel seen edge-on at
the top of the image, its lower edge (model edge 10) 8 px from its upper edge (20). Neither edge
10 nor the bus's top edge (8) was detected; the initiation's prediction (0.09 m and 2.6 deg off,
its prior 22 mm / 3.2 deg) put edge 20 above the frame, edge 10 took edge 20's line, and the
refined fix came out 74 mm off in range under a 9 mm sigma (three such fixes in a row started
a track that the NIS test declared lost 11 s later). The detections here are the true visible
segments of the other edges, so nothing but the border decides.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.errors import InputError
from spacepose.models import load_wireframe, visible_segments
from spacepose.vision.model_lines import border_lines, model_lines
from spacepose.vision.tracking import TrackParams, associate

Q_TRUE = np.array([-0.939001, -0.332169, 0.068849, -0.056573])
T_TRUE = np.array([-0.37393, -0.02454, 3.67996])
Q_PRED = np.array([0.931453, 0.353928, -0.064058, 0.055013])  # the initiation's prediction
T_PRED = np.array([-0.37039, -0.03201, 3.59099])
PRIOR = np.diag([0.0224**2] * 3 + [np.deg2rad(3.2) ** 2] * 3)
UNSEEN = (8, 10)  # edges without a detection in that frame


@pytest.fixture(scope="module")
def scene():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    vis = visible_segments(model, rot.dcm_from_quat(Q_TRUE), T_TRUE, cam, 15.0)
    keep = ~np.isin(vis.edge_index, UNSEEN)
    seg = np.hstack([vis.uv1, vis.uv2])[keep]
    return cam, model, seg, vis.edge_index[keep]


def _edge_10_source(A, seg_edges):
    """The true edge of the detection model edge 10 was matched to, or None."""
    d = dict(zip(A.edge_index.tolist(), A.det_index.tolist(), strict=True))
    return None if 10 not in d else int(seg_edges[d[10]])


def test_the_scene_is_what_the_docstring_says(scene):
    cam, model, seg, seg_edges = scene
    R = rot.dcm_from_quat(Q_PRED)
    inside = model_lines(model, cam, R, T_PRED, PRIOR, TrackParams())
    assert 10 in inside.edge_index and 20 not in inside.edge_index  # 20 predicted off the frame
    assert 20 in seg_edges  # ... and detected inside it
    truth = visible_segments(model, rot.dcm_from_quat(Q_TRUE), T_TRUE, cam, 15.0)
    assert 20 in truth.edge_index


def test_without_the_border_edge_10_takes_edge_20s_line(scene):
    cam, model, seg, seg_edges = scene
    A = associate(seg, model, cam, Q_PRED, T_PRED, PRIOR, TrackParams(border_margin_px=0))
    assert _edge_10_source(A, seg_edges) == 20
    assert A.t_c_refined[2] - T_TRUE[2] < -0.06  # the range 6+ cm short, as the run's fix


@pytest.mark.parametrize("s_pos, s_att_deg", [(0.0224, 3.2), (0.03, 3.0), (0.05, 5.0)])
def test_with_the_border_the_fix_is_right(scene, s_pos, s_att_deg):
    cam, model, seg, seg_edges = scene
    P = np.diag([s_pos**2] * 3 + [np.deg2rad(s_att_deg) ** 2] * 3)
    A = associate(seg, model, cam, Q_PRED, T_PRED, P, TrackParams())
    assert _edge_10_source(A, seg_edges) is None
    assert set(A.edge_index.tolist()) - {10} <= set(seg_edges.tolist())
    src = dict(zip(A.edge_index.tolist(), seg_edges[A.det_index].tolist(), strict=True))
    assert all(e == s for e, s in src.items())  # every match is its own edge's line
    assert abs(A.t_c_refined[2] - T_TRUE[2]) < 0.015


def test_border_lines_lie_off_the_frame_and_are_new(scene):
    cam, model, _, _ = scene
    R = rot.dcm_from_quat(Q_PRED)
    p = TrackParams()
    inside = model_lines(model, cam, R, T_PRED, PRIOR, p)
    out = border_lines(model, cam, R, T_PRED, PRIOR, p, inside, 60.0)
    assert 20 in out.edge_index.tolist()
    known = set(zip(inside.edge_index.tolist(), inside.side.tolist(), strict=True))
    assert not known & set(zip(out.edge_index.tolist(), out.side.tolist(), strict=True))
    uv = np.vstack([out.uv1, out.uv2])
    assert uv.min() >= -61.0
    assert (uv[:, 0].max() <= cam.width + 61.0) and (uv[:, 1].max() <= cam.height + 61.0)
    # each such line has some part outside the frame (else it would be among `inside`)
    off = lambda a: (a[:, 0] < 0) | (a[:, 1] < 0) | (a[:, 0] > cam.width) | (a[:, 1] > cam.height)  # noqa: E731
    assert np.all(off(out.uv1) | off(out.uv2))
    # the same line as the widened camera sees it: the image motion of the pose (its gates)
    i = out.edge_index.tolist().index(20)
    assert out.sigma1[i] > 5.0 and np.isfinite(out.J1[i]).all()
    assert len(border_lines(model, cam, R, T_PRED, PRIOR, p, inside, 0.0)) == 0


def test_a_converged_track_keeps_its_border_lines(scene):
    """With the gates at their base (a converged track) a line outside the frame, 8 px beyond
    its neighbour, does not compete: at the true pose every detection keeps its own edge."""
    cam, model, seg, seg_edges = scene
    tight = np.diag([0.0005**2] * 3 + [np.deg2rad(0.02) ** 2] * 3)
    off, on = (
        associate(seg, model, cam, Q_TRUE, T_TRUE, tight, TrackParams(border_margin_px=m))
        for m in (0.0, 60.0)
    )
    assert on.det_index.tolist() == off.det_index.tolist()
    assert on.edge_index.tolist() == off.edge_index.tolist()
    assert {0, 1, 2, 5, 13, 20, 27} <= set(on.edge_index.tolist())
    assert np.array_equal(seg_edges[on.det_index], on.edge_index)


def test_border_margin_is_validated():
    with pytest.raises(InputError, match="border_margin_px"):
        TrackParams(border_margin_px=-1.0)
    with pytest.raises(InputError, match="border_margin_px"):
        replace(TrackParams(), border_margin_px=float("nan"))
