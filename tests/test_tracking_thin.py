"""Thin edges (the whips) in tracking: matched by their axis, moved to the silhouette on the side
where the detected line lies (TrackParams.thin_edges = "sides")."""

from __future__ import annotations

import numpy as np
import pytest

from spacepose.camera import load_camera
from spacepose.errors import InputError
from spacepose.models import load_mesh, load_wireframe
from spacepose.render import render
from spacepose.rotations import dcm_from_quat
from spacepose.vision.tracking import TrackParams, associate, detect_lines, model_lines
from test_images_loop import Q_C_T, SUN_C, T_C, _background_earth, _truth_line_errors


@pytest.fixture(scope="module")
def setup():
    return load_camera("prisma"), load_wireframe("tango")


def _thin_rows(ml, model):
    return np.flatnonzero(np.asarray(model.edge_radius)[ml.edge_index] > 0)


def test_thin_silhouette_offset_is_the_radius_in_pixels(setup):
    cam, model = setup
    R = dcm_from_quat(Q_C_T)
    ml = model_lines(model, cam, R, T_C)
    rows = _thin_rows(ml, model)
    assert len(rows) >= 1
    for j in rows:
        r = model.edge_radius[ml.edge_index[j]]
        off = ml.thin_off_t[j]
        assert np.linalg.norm(off) == pytest.approx(r, rel=1e-9)
        # perpendicular to the axis and to the line of sight (a silhouette generator)
        axis = R @ (ml.p2_t[j] - ml.p1_t[j])
        mid = R @ (0.5 * (ml.p1_t[j] + ml.p2_t[j])) + T_C
        assert abs(axis @ (R @ off)) < 1e-9 and abs(mid @ (R @ off)) < 1e-9
        # its image offset: the projection of the offset end-points, ~ r f / z
        z = mid[2]
        assert abs(ml.thin_shift_px[j]) == pytest.approx(r * cam.fx / z, rel=0.15)
        assert ml.extra_px[j] == pytest.approx(r * cam.fx / z, rel=0.15)
    others = np.setdiff1d(np.arange(len(ml)), rows)
    assert np.all(ml.thin_shift_px[others] == 0) and np.all(ml.thin_off_t[others] == 0)


def _segments_with_thin_at(ml, model, s):
    """Exact segments of every model line, the thin ones moved by s times their silhouette
    offset along the image normal."""
    d = ml.uv2 - ml.uv1
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
    rows = _thin_rows(ml, model)
    shift = np.zeros(len(ml))
    shift[rows] = s * ml.thin_shift_px[rows]
    a, b = ml.uv1 + shift[:, None] * n, ml.uv2 + shift[:, None] * n
    # trim 10 % at both ends: detected segments are rarely the full edge
    return np.hstack([a + 0.1 * (b - a), b - 0.1 * (b - a)]), rows


@pytest.mark.parametrize("s, side", [(1.0, 1), (-1.0, -1), (0.0, 0), (0.3, 0)])
def test_association_moves_a_thin_edge_to_the_side_it_is_seen_on(setup, s, side):
    cam, model = setup
    ml = model_lines(model, cam, dcm_from_quat(Q_C_T), T_C)
    seg, rows = _segments_with_thin_at(ml, model, s)
    p = TrackParams(refine_iterations=0)
    A = associate(seg, model, cam, Q_C_T, T_C, None, p)
    thin = np.asarray(model.edge_radius)[A.edge_index] > 0
    assert thin.sum() == len(rows)
    assert np.all(A.side[thin] == side)
    err = _truth_line_errors(A, model, cam, Q_C_T, T_C)
    sh = np.abs(ml.thin_shift_px[rows])
    if side:
        assert np.all(err[thin] < 0.05)  # on the silhouette (the shift varies along the line)
        # extra_px is r f / z at the line's middle, sh the mean projected offset: they differ
        # by the perspective along the whip (3.5 % here)
        np.testing.assert_allclose(A.extra_px[thin], p.thin_side_extra * sh, rtol=0.1)
    else:
        np.testing.assert_allclose(err[thin], abs(s) * sh, atol=0.05)  # left on the axis
        np.testing.assert_allclose(A.extra_px[thin], sh, rtol=0.1)
    assert np.all(err[~thin] < 1e-6)
    # the former model keeps every match on the axis
    B = associate(
        seg, model, cam, Q_C_T, T_C, None, TrackParams(refine_iterations=0, thin_edges="axis")
    )
    assert np.all(B.side[np.asarray(model.edge_radius)[B.edge_index] > 0] == 0)


@pytest.mark.parametrize("earth", [False, True])
def test_rendered_whip_is_measured_on_its_silhouette(setup, earth):
    """The rendered whip (1.5 mm, ~1.3 px at 2.9 m) is detected on one side: off its axis by
    r f / z, within 0.5 px of the silhouette it is moved to."""
    cam, model = setup
    kw = {"earth": _background_earth(SUN_C)} if earth else {}
    res = render(load_mesh("tango"), cam, Q_C_T, T_C, SUN_C, rng=3, **kw)
    seg, _ = detect_lines(res.image, cam)
    out = {}
    for mode in ("axis", "sides"):
        A = associate(seg, model, cam, Q_C_T, T_C, None, TrackParams(thin_edges=mode))
        thin = np.asarray(model.edge_radius)[A.edge_index] > 0
        assert thin.any()
        out[mode] = _truth_line_errors(A, model, cam, Q_C_T, T_C)[thin], A.side[thin]
    assert np.all(out["axis"][0] > 0.9) and np.all(out["axis"][1] == 0)
    assert np.all(out["sides"][0] < 0.5) and np.all(out["sides"][1] != 0)


def test_thin_edges_option_is_checked():
    with pytest.raises(InputError, match="thin_edges"):
        TrackParams(thin_edges="centre")
    with pytest.raises(InputError, match="thin_side_extra"):
        TrackParams(thin_side_extra=-1.0)


def test_one_silhouette_offset_serves_every_caller():
    """`models.silhouette_offset` (used by the tracker's model lines, pose initialization's
    samples and the verification): |offset| = r, perpendicular to the axis and to the line of
    sight to the middle; zero below min_px of half-width; batched over leading axes."""
    from spacepose.models import silhouette_offset

    rng = np.random.default_rng(4)
    p1 = rng.normal(size=(2, 5, 3)) * 0.5 + [0, 0, 3.0]
    p2 = p1 + rng.normal(size=(2, 5, 3)) * 0.3
    r = np.array([0.001, 0.002, 0.0015, 0.01, 0.003])
    off = silhouette_offset(p1, p2, r)
    np.testing.assert_allclose(np.linalg.norm(off, axis=-1), np.broadcast_to(r, (2, 5)))
    mid = 0.5 * (p1 + p2)
    assert np.abs(np.sum(off * (p2 - p1), axis=-1)).max() < 1e-12
    assert np.abs(np.sum(off * mid, axis=-1)).max() < 1e-12
    np.testing.assert_allclose(silhouette_offset(p1[1], p2[1], r), off[1])
    fx, min_px = 500.0, 1.5
    masked = silhouette_offset(p1, p2, r, fx, min_px)
    wide = r * fx / mid[..., 2] >= min_px
    assert wide.any() and (~wide).any()
    np.testing.assert_allclose(masked[wide], off[wide])
    assert np.all(masked[~wide] == 0)
