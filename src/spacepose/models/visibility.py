"""Visible model edges for a pose: field-of-view clipping, back-face culling, hidden-line removal.

`visible_segments(model, R_c_t, t_c, camera)` returns, for every edge of which some part is seen,
its longest visible run: clipped 3D end-points in the camera frame, their pixels and the visible
fraction of the edge. An edge is a candidate when at least one adjacent face is front-facing, or it
has fewer than two adjacent faces (antennae, open-surface boundaries). Candidates are sampled
(`n_samples` points, end-points included); a sample is visible when it is in front of the camera
(z > near), projects inside the image, and the ray from the camera centre to it crosses no model
face before it (vectorised ray/triangle test: sign of the three triple products of the ray with the
triangle's vertex cones + the plane intersection depth; for a closed model only front-facing
triangles can hide). The boundaries of the longest visible run are then refined (`refine` passes,
each sampling the bracketing interval at 16 sub-steps, i.e. 1/256 of the sample spacing after
the default 2 passes), which clips the end-points to the image border, the near plane and
occlusion boundaries alike.

Antennae do not hide anything (they have no faces). Faces seen exactly edge-on count as back-facing.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..camera import Camera, load_camera
from ..errors import InputError, as_array
from ..rotations import cross
from .wireframe import Wireframe

_T_TOL = 1e-6  # an occluder must be nearer than (1 - _T_TOL) * distance to the sample
_ORTHO_TOL = 1e-6
_REFINE_SPLIT = 16  # sub-intervals per refinement pass (2 passes: 1/256 of the sample spacing)

_bounds_cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass(frozen=True, eq=False)
class VisibleSegments:
    """Visible part (longest visible run) of each seen edge, K rows sorted by edge index.

    edge_index (K,) model edge; p1_c, p2_c (K,3) clipped end-points in the camera frame (m);
    uv1, uv2 (K,2) their pixels (distortion applied); fraction (K,) visible fraction of the edge
    length. p1 is on the side of the edge's first vertex.
    """

    edge_index: np.ndarray
    p1_c: np.ndarray
    p2_c: np.ndarray
    uv1: np.ndarray
    uv2: np.ndarray
    fraction: np.ndarray

    def __len__(self) -> int:
        return len(self.edge_index)

    @property
    def length_px(self) -> np.ndarray:
        """Pixel length (chord) of each visible segment (K,)."""
        return np.linalg.norm(self.uv2 - self.uv1, axis=1)

    @classmethod
    def empty(cls) -> VisibleSegments:
        z3, z2 = np.zeros((0, 3)), np.zeros((0, 2))
        return cls(np.zeros(0, np.int64), z3, z3.copy(), z2, z2.copy(), np.zeros(0))


def silhouette_offset(p1_c, p2_c, radius, fx: float | None = None, min_px: float = 0.0):
    """The offset (..., 3) (camera frame) from a cylinder's axis p1_c -> p2_c (..., 3) to its +
    silhouette line: r (d x v) / |d x v|, d the axis, v the line of sight to its middle (the
    - silhouette is the negative). With min_px > 0 the offset is zero where the half-width
    r fx / z of the middle is under min_px pixels (too thin to show two lines)."""
    p1_c, p2_c = np.asarray(p1_c, float), np.asarray(p2_c, float)
    mid = 0.5 * (p1_c + p2_c)
    o = cross(p2_c - p1_c, mid)
    o /= np.maximum(np.linalg.norm(o, axis=-1, keepdims=True), 1e-12)
    r = np.asarray(radius, float)
    if min_px > 0:
        r = np.where(r * float(fx) / np.maximum(mid[..., 2], 1e-9) >= min_px, r, 0.0)
    return o * r[..., None]


def _normalized_bounds(camera) -> np.ndarray:
    """Box [xmin, xmax, ymin, ymax] in undistorted normalised coordinates enclosing the image (5%
    margin): points outside it are outside the image, whatever the distortion polynomial says
    far from the valid field (it may fold back)."""
    try:
        return _bounds_cache[camera]
    except (KeyError, TypeError):
        pass
    w, h = camera.width, camera.height
    s = np.linspace(0.0, 1.0, 65)
    border = np.vstack(
        [
            np.column_stack([s * w - 0.5, np.full_like(s, -0.5)]),
            np.column_stack([s * w - 0.5, np.full_like(s, h - 0.5)]),
            np.column_stack([np.full_like(s, -0.5), s * h - 0.5]),
            np.column_stack([np.full_like(s, w - 0.5), s * h - 0.5]),
        ]
    )
    xy = camera.normalized(border)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.05 * (hi - lo)
    b = np.array([lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]])
    try:
        _bounds_cache[camera] = b
    except TypeError:
        pass
    return b


class _Scene:
    """Model faces in the camera frame, prepared for batched visibility queries of points."""

    def __init__(self, model: Wireframe, R, t, camera, near: float, front: np.ndarray):
        tri_idx, owner = model.face_triangles
        if model.is_closed:
            # a ray from outside entering a closed solid crosses a front-facing face first
            tri_idx = tri_idx[front[owner]]
        tri = model.vertices[tri_idx] @ R.T + t  # (T,3,3)
        v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
        self.c12 = cross(v1, v2)  # sign of P . (v1 x v2) ~ barycentric weight of v0
        self.c20 = cross(v2, v0)
        self.c01 = cross(v0, v1)
        self.n = cross(v1 - v0, v2 - v0)
        self.d0 = np.einsum("ij,ij->i", self.n, v0)
        self.stack = np.vstack([self.c12, self.c20, self.c01, self.n]).T  # (3, 4T)
        self.nt = len(tri)
        self.camera = camera
        self.K = camera.K
        self.distorted = camera.has_distortion
        self.near = near
        self.bounds = _normalized_bounds(camera)
        self.u_max, self.v_max = camera.width - 0.5, camera.height - 0.5

    def _pixels(self, P: np.ndarray) -> np.ndarray:
        """`Camera.project` of points known to be in front of the camera (no checks)."""
        x = P[:, 0] / P[:, 2]
        y = P[:, 1] / P[:, 2]
        if self.distorted:
            x, y = self.camera._distort(x, y)
        K = self.K
        uv = np.empty((len(P), 2))
        uv[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        uv[:, 1] = K[1, 1] * y + K[1, 2]
        return uv

    def occluded(self, P: np.ndarray) -> np.ndarray:
        """(N,) True where a face crosses the open segment camera centre -> P (P: (N,3))."""
        if self.nt == 0 or len(P) == 0:
            return np.zeros(len(P), bool)
        m = P @ self.stack  # (N, 4T)
        T = self.nt
        a, b, c, dp = m[:, :T], m[:, T : 2 * T], m[:, 2 * T : 3 * T], m[:, 3 * T :]
        # all three of one sign (NaN: neither)
        inside = (np.minimum(np.minimum(a, b), c) >= 0) | (np.maximum(np.maximum(a, b), c) <= 0)
        # ray X = s P meets the plane n.X = d0 at s = d0 / (n.P); occluder if 0 < s < 1 - tol
        d0 = self.d0
        with np.errstate(divide="ignore", invalid="ignore"):
            s = d0 / dp
        hit = inside & (dp != 0) & (s > 0) & (s < 1.0 - _T_TOL)
        return hit.any(axis=1)

    def visible(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Visibility mask (N,) of camera-frame points and their pixels (NaN where not visible)."""
        n = len(P)
        uv = np.full((n, 2), np.nan)
        z = P[:, 2]
        ok = z > self.near
        with np.errstate(divide="ignore", invalid="ignore"):
            x = P[:, 0] / z
            y = P[:, 1] / z
        b = self.bounds
        ok &= (x >= b[0]) & (x <= b[1]) & (y >= b[2]) & (y <= b[3])
        idx = np.flatnonzero(ok)
        if len(idx):
            uvk = self._pixels(P[idx])
            inside = (
                (uvk[:, 0] >= -0.5)
                & (uvk[:, 0] <= self.u_max)
                & (uvk[:, 1] >= -0.5)
                & (uvk[:, 1] <= self.v_max)
            )  # Camera.in_image
            idx = idx[inside]
            uvk = uvk[inside]
            if len(idx):
                occ = self.occluded(P[idx])
                idx = idx[~occ]
                uv[idx] = uvk[~occ]
        mask = np.zeros(n, bool)
        mask[idx] = True
        return mask, uv


def _longest_runs(vis: np.ndarray):
    """Per row of a boolean (K,S) array, the longest run of True: (rows, first, last) inclusive,
    for the rows that have one (first of equally long runs)."""
    K, S = vis.shape
    pad = np.zeros((K, S + 2), np.int8)
    pad[:, 1:-1] = vis
    d = np.diff(pad, axis=1)  # (K, S+1)
    rs, starts = np.nonzero(d == 1)
    _, ends = np.nonzero(d == -1)  # run covers [start, end), same row order
    if len(rs) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    length = ends - starts
    order = np.lexsort((starts, -length, rs))
    rows_sorted = rs[order]
    keep = np.r_[True, rows_sorted[1:] != rows_sorted[:-1]]
    sel = order[keep]
    return rs[sel], starts[sel], ends[sel] - 1


def visible_segments(
    model: Wireframe,
    R_c_t,
    t_c,
    camera,
    min_length_px: float = 0.0,
    *,
    n_samples: int = 32,
    near: float = 1e-3,
    refine: int = 2,
) -> VisibleSegments:
    """Visible edges of `model` at pose (R_c_t, t_c) (x_c = R_c_t x_t + t_c) in `camera`
    (a Camera, or a preset name / camera JSON path for `load_camera`).

    Returns the longest visible run of each edge that is in the field of view (z > near, inside
    the image), on a front-facing face or a silhouette (or a thin part), and not hidden by the
    model's faces; runs shorter than `min_length_px` are dropped. A target entirely behind the
    camera gives an empty result. InputError for a model without faces, a non-finite or
    non-rotation R_c_t, a non-finite t_c or bad options.
    """
    if not isinstance(model, Wireframe):
        raise InputError(f"model must be a Wireframe, got {type(model).__name__}")
    if not isinstance(camera, Camera):
        camera = load_camera(camera)  # a preset name or a camera JSON file
    if len(model.faces) == 0:
        raise InputError("model has no faces: visibility needs faces")
    R = as_array(R_c_t, (3, 3), "R_c_t")
    t = as_array(t_c, (3,), "t_c")
    if np.abs(R @ R.T - np.eye(3)).max() > _ORTHO_TOL or np.linalg.det(R) < 0:
        raise InputError("R_c_t must be a rotation matrix (orthonormal, det +1)")
    min_length_px = float(min_length_px)
    if not np.isfinite(min_length_px) or min_length_px < 0:
        raise InputError(f"min_length_px must be finite and >= 0, got {min_length_px}")
    if int(n_samples) < 2 or int(refine) < 0:
        raise InputError("n_samples must be >= 2 and refine >= 0")
    if not (np.isfinite(near) and near > 0):
        raise InputError(f"near must be > 0, got {near}")
    n_samples = int(n_samples)

    Vc = model.vertices @ R.T + t
    if Vc[:, 2].max() <= near:
        return VisibleSegments.empty()

    # back-face culling: face k is front-facing when the camera centre is on its outer side
    n_c = model.face_normals @ R.T
    d_c = model.face_offsets + n_c @ t  # plane n_c . x = d_c in the camera frame
    front = d_c < 0
    adj = model.edge_faces
    valid = adj >= 0
    n_adj = valid.sum(axis=1)
    cand = (n_adj < 2) | (valid & front[np.where(valid, adj, 0)]).any(axis=1)
    edges = np.flatnonzero(cand)
    if len(edges) == 0:
        return VisibleSegments.empty()

    scene = _Scene(model, R, t, camera, near, front)
    p1 = Vc[model.edges[edges, 0]]
    d = Vc[model.edges[edges, 1]] - p1
    s = np.linspace(0.0, 1.0, n_samples)
    P = p1[:, None, :] + s[None, :, None] * d[:, None, :]
    vis, _ = scene.visible(P.reshape(-1, 3))
    rows, k0, k1 = _longest_runs(vis.reshape(len(edges), n_samples))
    if len(rows) == 0:
        return VisibleSegments.empty()

    # refine both run ends between the last visible and the first hidden sample
    lo_v = s[k0].copy()  # visible side
    lo_h = np.where(k0 > 0, s[np.maximum(k0 - 1, 0)], s[k0])  # hidden side (== visible: exact)
    hi_v = s[k1].copy()
    hi_h = np.where(k1 < n_samples - 1, s[np.minimum(k1 + 1, n_samples - 1)], s[k1])
    act_lo = k0 > 0
    act_hi = k1 < n_samples - 1
    if refine and (act_lo.any() or act_hi.any()):
        rr = np.concatenate([rows[act_lo], rows[act_hi]])
        vis_side = np.concatenate([lo_v[act_lo], hi_v[act_hi]])
        hid_side = np.concatenate([lo_h[act_lo], hi_h[act_hi]])
        pp, dd = p1[rr], d[rr]
        frac = np.arange(_REFINE_SPLIT + 1) / _REFINE_SPLIT  # 0 (visible) .. 1 (hidden)
        B = len(rr)
        for _ in range(int(refine)):
            # sample the bracket at once; keep the run continuing from the visible side
            par = vis_side[:, None] + (hid_side - vis_side)[:, None] * frac[None, 1:-1]
            ok, _ = scene.visible((pp[:, None, :] + par[..., None] * dd[:, None, :]).reshape(-1, 3))
            ok = np.column_stack([ok.reshape(B, -1), np.zeros(B, bool)])
            first_hidden = np.argmin(ok, axis=1) + 1  # index into frac (1.._REFINE_SPLIT)
            width = hid_side - vis_side
            vis_side, hid_side = (
                vis_side + width * frac[first_hidden - 1],
                vis_side + width * frac[first_hidden],
            )
        n_lo = int(act_lo.sum())
        lo_v[act_lo] = vis_side[:n_lo]
        hi_v[act_hi] = vis_side[n_lo:]

    q1 = p1[rows] + lo_v[:, None] * d[rows]
    q2 = p1[rows] + hi_v[:, None] * d[rows]
    uv = camera.project(np.vstack([q1, q2]))
    uv1, uv2 = uv[: len(rows)], uv[len(rows) :]
    fraction = hi_v - lo_v
    keep = np.linalg.norm(uv2 - uv1, axis=1) >= min_length_px
    if min_length_px == 0.0:
        keep[:] = True
    return VisibleSegments(
        edge_index=edges[rows][keep],
        p1_c=q1[keep],
        p2_c=q2[keep],
        uv1=uv1[keep],
        uv2=uv2[keep],
        fraction=fraction[keep],
    )


_RECENT: OrderedDict = OrderedDict()
_RECENT_SIZE = 32


def visible_segments_recent(model: Wireframe, R_c_t, t_c, camera: Camera) -> VisibleSegments:
    """`visible_segments(model, R_c_t, t_c, camera)` (default options), remembered for the last
    32 poses: a pose search scores, fits and verifies the same pose several times. The result's
    arrays are read-only (shared between callers)."""
    R = np.ascontiguousarray(R_c_t, float)
    t = np.ascontiguousarray(t_c, float)
    key = (id(model), id(camera), R.tobytes(), t.tobytes())
    hit = _RECENT.get(key)
    if hit is not None and hit[0] is model and hit[1] is camera:
        _RECENT.move_to_end(key)
        return hit[2]
    vis = visible_segments(model, R, t, camera)
    for a in (vis.edge_index, vis.p1_c, vis.p2_c, vis.uv1, vis.uv2, vis.fraction):
        a.flags.writeable = False
    _RECENT[key] = (model, camera, vis)
    while len(_RECENT) > _RECENT_SIZE:
        _RECENT.popitem(last=False)
    return vis


def lit_edges(model: Wireframe, R_c_t, t_c, sun_t, edge_index, mid_c) -> np.ndarray:
    """(M,) bool: whether the Sun lights model edges `edge_index` (M,) on the camera's side.

    An edge is lit when one of its faces is both towards the camera and towards the Sun
    `sun_t` (unit vector, target axes); a thin part (edge radius > 0, no faces) when the Sun
    is not behind it within 60 deg of the line of sight through its point `mid_c` (M, 3,
    camera axes). An unlit edge between a shadowed face and the black sky leaves no trace in
    the image (the shadow-aware edge selection of Petit, Marchand & Kanani 2012)."""
    R = np.asarray(R_c_t, float)
    idx = np.asarray(edge_index, np.int64)
    if idx.size == 0:
        return np.zeros(0, bool)
    s = np.asarray(sun_t, float)
    s = s / max(float(np.linalg.norm(s)), 1e-12)
    cam_t = -R.T @ np.asarray(t_c, float)
    fn, fd = np.asarray(model.face_normals), np.asarray(model.face_offsets)
    lit = np.zeros(len(idx), bool)
    if len(fn):  # a face towards both the camera and the Sun
        toward = (cam_t @ fn.T > fd) & (fn @ s > 0.0)
        adj = np.asarray(model.edge_faces)[idx]
        valid = adj >= 0
        lit = (toward[np.where(valid, adj, 0)] & valid).any(axis=1)
    ray = np.asarray(mid_c, float).reshape(-1, 3)
    ray = ray / np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    rad = np.asarray(model.edge_radius, float)[idx]
    return lit | ((rad > 0) & (ray @ (R @ s) < 0.5))
