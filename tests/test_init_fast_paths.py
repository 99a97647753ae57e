"""The pose search's fast paths give what their plain forms give: the batched pose transform,
the padded distance-transform lookup, the per-component coverage, the remembered visibility,
the cached rotation of a candidate and the dark level's histogram percentiles (each checked
against the plain formula, written out here as the reference)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import TANGO_Q, TANGO_T
from spacepose.camera import load_camera, project_ideal
from spacepose.models import load_wireframe, visible_segments, visible_segments_recent
from spacepose.rotations import dcm_from_quat, rot_exp
from spacepose.vision.init_features import (
    _coverage_lite,
    _dt_lookup,
    _edge_visible,
    _model_samples,
    _transform,
    truncated_table,
)
from spacepose.vision.pose_estimate import PoseCandidate
from spacepose.vision.verify import dark_level, uint8_percentiles


def _poses(rng, n, depth=8.0):
    R = rot_exp(rng.normal(size=(n, 3)))
    t = np.column_stack([rng.normal(0, 0.4, n), rng.normal(0, 0.3, n), rng.uniform(3, depth, n)])
    return R, t


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 40), st.integers(1, 30), st.integers(0, 2**31 - 1))
def test_batched_transform_is_the_stacked_product(n_poses, n_points, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n_points, 3))
    R, t = _poses(rng, n_poses)
    ref = np.matmul(X[None], np.swapaxes(R, 1, 2)) + t[:, None, :]
    np.testing.assert_allclose(_transform(X, R, t), ref, rtol=0, atol=1e-12)


def _reference_lookup(dt, crop, tau, uv, b):
    """Plain form: nearest pixel, tau outside the crop, distances truncated at tau."""
    nb, ch, cw = dt.shape
    u = np.rint(uv[..., 0]).astype(np.int64) - crop[0]
    v = np.rint(uv[..., 1]).astype(np.int64) - crop[1]
    out = np.full(u.shape, np.float32(tau), np.float32)
    inside = (u >= 0) & (u < cw) & (v >= 0) & (v < ch)
    out[inside] = dt[np.clip(b, 0, nb - 1)[inside], v[inside], u[inside]]
    return np.minimum(out, np.float32(tau))


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast")
def test_padded_lookup_matches_the_plain_one_inside_outside_and_on_the_border():
    rng = np.random.default_rng(3)
    dt = rng.uniform(0, 12, size=(8, 37, 53)).astype(np.float32)
    crop, tau = (100, 40, 153, 77), 6.5
    img = SimpleNamespace(crop=crop, tau=tau, table=truncated_table(dt, tau))
    # pixels inside, outside on every side, far away, exactly on the border and NaN
    uv = np.column_stack([rng.uniform(60, 200, 5000), rng.uniform(0, 120, 5000)])
    uv = np.vstack([uv, [[99.5, 50], [100.49, 50], [152.49, 76.49], [153.5, 60], [1e6, -1e6]]])
    b = rng.integers(-1, 9, len(uv))  # bins out of range are clipped, as before
    got = _dt_lookup(img, uv, b)
    np.testing.assert_array_equal(got, _reference_lookup(dt, crop, tau, uv, b))
    assert got[-1] == np.float32(tau) and got[-2] == np.float32(tau)
    assert got.dtype == np.float32
    nan = _dt_lookup(img, np.array([[np.nan, 50.0]]), np.array([0]))
    assert nan[0] == np.float32(tau)  # a non-finite pixel reads "no edge"


def _reference_coverage_lite(ms, img, R, t, tol):
    """Plain form of `_coverage_lite`: (h, M, E, 2) arrays, one pose batch."""
    L = img.lengths
    ts = np.array([0.15, 0.5, 0.85])
    pts = img.seg[:, None, :2] + ts[None, :, None] * (img.seg[:, None, 2:] - img.seg[:, None, :2])
    pts = pts.reshape(-1, 2)
    w = np.repeat(L, len(ts))
    vis = _edge_visible(ms, R, t)
    RT = np.swapaxes(R, 1, 2)
    e1 = project_ideal(img.K, np.matmul(ms.e1[None], RT) + t[:, None, :])
    e2 = project_ideal(img.K, np.matmul(ms.e2[None], RT) + t[:, None, :])
    d = e2 - e1
    L2 = np.maximum((d**2).sum(-1), 1e-12)
    rel = pts[None, :, None, :] - e1[:, None, :, :]
    sp = np.clip((rel * d[:, None]).sum(-1) / L2[:, None], 0.0, 1.0)
    dist2 = ((rel - sp[..., None] * d[:, None]) ** 2).sum(-1)
    dist2 = np.where(vis[:, None, :], dist2, np.inf)
    ok = dist2.min(axis=2) < tol * tol
    lo = np.minimum(e1.min(axis=1), e2.min(axis=1))
    hi = np.maximum(e1.max(axis=1), e2.max(axis=1))
    pad = 0.3 * np.linalg.norm(hi - lo, axis=1)[:, None]
    near = np.all((pts[None] >= (lo - pad)[:, None]) & (pts[None] <= (hi + pad)[:, None]), axis=2)
    wn = w[None, :] * near
    return (ok * wn).sum(axis=1) / np.maximum(wn.sum(axis=1), 1e-12)


def test_coverage_lite_per_component_matches_the_plain_form():
    cam = load_camera("prisma")
    model = load_wireframe("tango-speed")
    ms = _model_samples(model, 240)
    rng = np.random.default_rng(5)
    R, t = _poses(rng, 30)
    # detected segments: the front edges of pose 0 plus clutter
    front = _edge_visible(ms, R[:1], t[:1])[0]
    e1 = project_ideal(cam.K, model.segments()[front, 0] @ R[0].T + t[0])
    e2 = project_ideal(cam.K, model.segments()[front, 1] @ R[0].T + t[0])
    seg = np.vstack([np.hstack([e1, e2]), rng.uniform(0, 600, size=(40, 4))])
    img = SimpleNamespace(
        K=cam.K,
        seg=seg,
        lengths=np.hypot(*(seg[:, 2:] - seg[:, :2]).T),
        roi=(0, 0, 752, 580),
        roi_compact=False,
    )
    got = _coverage_lite(ms, img, R, t, 3.0)
    np.testing.assert_allclose(got, _reference_coverage_lite(ms, img, R, t, 3.0), atol=1e-12)
    assert got[0] > got[1:].max()  # the pose that made the segments explains them best


def test_recent_visibility_is_the_computed_one_and_read_only():
    cam = load_camera("prisma")
    model = load_wireframe("tango-speed")
    R, t = dcm_from_quat(TANGO_Q), np.asarray(TANGO_T, float)
    a = visible_segments_recent(model, R, t, cam)
    ref = visible_segments(model, R, t, cam)
    for name in ("edge_index", "p1_c", "p2_c", "uv1", "uv2", "fraction"):
        np.testing.assert_array_equal(getattr(a, name), getattr(ref, name))
    assert visible_segments_recent(model, R.copy(), t.copy(), cam) is a  # remembered
    with pytest.raises(ValueError):
        a.p1_c[0, 0] = 0.0  # shared between callers: read-only
    b = visible_segments_recent(model, rot_exp(np.array([0.0, 0.3, 0.0])) @ R, t, cam)
    assert b is not a and not np.array_equal(b.uv1, a.uv1)
    other = load_wireframe("tango-speed")  # another model object: not mixed up
    assert visible_segments_recent(other, R, t, cam) is not a


def test_candidate_rotation_is_cached_and_read_only():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    c = PoseCandidate(q, np.array([0.0, 0.0, 5.0]), 0.5, 0.8, 0.7, 0.6, "k")
    np.testing.assert_allclose(c.R_c_t, dcm_from_quat(q))
    assert c.R_c_t is c.R_c_t
    with pytest.raises(ValueError):
        c.R_c_t[0, 0] = 1.0


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 5000),
    st.integers(0, 2**31 - 1),
    st.lists(st.floats(0.0, 100.0), min_size=1, max_size=4),
)
def test_uint8_percentiles_are_numpys(n, seed, q):
    rng = np.random.default_rng(seed)
    # dark frames (most pixels near 0), flat ones and full-range noise
    kind = seed % 3
    a = (
        np.clip(rng.normal(6, 9, n), 0, 255)
        if kind == 0
        else np.full(n, seed % 256)
        if kind == 1
        else rng.integers(0, 256, n)
    ).astype(np.uint8)
    assert uint8_percentiles(a, q) == tuple(float(x) for x in np.percentile(a, q))


def test_dark_level_of_a_uint8_frame_is_that_of_its_float_copy():
    rng = np.random.default_rng(5)
    img = np.clip(rng.normal(10, 25, (580, 752)), 0, 255).astype(np.uint8)
    assert dark_level(img, 0.08, 8.0) == dark_level(img.astype(np.float32), 0.08, 8.0)
