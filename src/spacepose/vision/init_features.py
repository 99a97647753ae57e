"""Pose initialization's image and model features and its cheap scores: model edge samples with
back-face visibility, the detected segments' orientation-binned distance transforms, the
oriented chamfer cost of many poses at once, and the segment coverage (light and
texture-aware) of a projected target."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import Camera, project_ideal
from ..models import Wireframe, silhouette_offset
from .edges import Segments
from .init_params import InitParams


@dataclass(frozen=True)
class _ModelSamples:
    X: np.ndarray  # (P, 3) sample points (target frame)
    edge: np.ndarray  # (P,) edge index
    w: np.ndarray  # (P,) length weight (m)
    e1: np.ndarray  # (E, 3) edge end-points
    e2: np.ndarray
    always: np.ndarray  # (E,) visible whatever the pose (fewer than two faces)
    adj: np.ndarray  # (E, A) adjacent faces (-1 padded)
    fn: np.ndarray  # (F, 3) face normals
    fd: np.ndarray  # (F,) face offsets
    sign: np.ndarray  # (P,) silhouette side of thick-edge samples (+-1), 0 for plain edges
    radius: np.ndarray  # (E,) edge radius (m)


_SAMPLES: OrderedDict = OrderedDict()


def _model_samples(model: Wireframe, n: int) -> _ModelSamples:
    key = (id(model), n)
    hit = _SAMPLES.get(key)
    if hit is not None and hit[0] is model:
        return hit[1]
    seg = model.segments()
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    radius = np.asarray(model.edge_radius, float)
    k = np.maximum(2, np.round(n * length / length.sum())).astype(int)
    edge = np.repeat(np.arange(len(seg)), k)
    start = np.concatenate([[0], np.cumsum(k)[:-1]])
    s = (np.arange(edge.size) - start[edge] + 0.5) / k[edge]
    sign = np.zeros(edge.size)
    # thick parts (antennae) are seen by their two silhouette lines: duplicate their samples
    thick = radius[edge] > 0
    edge = np.concatenate([edge, edge[thick]])
    s = np.concatenate([s, s[thick]])
    sign = np.concatenate([np.where(thick, 1.0, 0.0), -np.ones(int(thick.sum()))])
    X = seg[edge, 0] + s[:, None] * (seg[edge, 1] - seg[edge, 0])
    w = (length / k)[edge]
    adj = np.asarray(model.edge_faces)
    always = (adj >= 0).sum(axis=1) < 2
    out = _ModelSamples(
        X, edge, w, seg[:, 0].copy(), seg[:, 1].copy(), always, adj,
        np.asarray(model.face_normals), np.asarray(model.face_offsets), sign, radius,
    )  # fmt: skip
    _SAMPLES[key] = (model, out)
    while len(_SAMPLES) > 8:
        _SAMPLES.popitem(last=False)
    return out


def _edge_visible(ms: _ModelSamples, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(H, E) approximate visibility (back-face culling, no occlusion) for H poses."""
    cam_t = -np.einsum("hji,hj->hi", R, t)  # camera centre in the target frame
    front = cam_t @ ms.fn.T > ms.fd[None, :]  # (H, F)
    if ms.adj.size == 0 or len(ms.fn) == 0:
        return np.ones((len(R), len(ms.always)), bool)
    valid = ms.adj >= 0
    f = front[:, np.where(valid, ms.adj, 0)] & valid[None]  # (H, E, A)
    return f.any(axis=2) | ms.always[None, :]


# ---------------------------------------------------------------------------------------------
# image-side scoring structures


@dataclass
class _ImageData:
    K: np.ndarray
    seg: np.ndarray  # (N, 4) ideal pixels
    dirs: np.ndarray
    normals: np.ndarray
    lengths: np.ndarray
    crop: tuple[int, int, int, int]
    dt: np.ndarray  # (B, h, w) oriented distance transforms (crop), truncated later
    bins: int
    tau: float
    cov_pts: np.ndarray  # (M, 2) sample points of the detected segments
    cov_dir: np.ndarray  # (M, 2)
    cov_w: np.ndarray  # (M,)
    roi: tuple[int, int, int, int]
    width: int
    height: int
    scale: float
    gray: np.ndarray | None = None  # smoothed (rectified) image, crop frame
    roi_compact: bool = True  # the ROI isolates the target (no clutter-filled frame)
    beta: float = 1.0  # F-beta of inlier fraction and coverage for this image
    table: np.ndarray | None = field(default=None, repr=False)  # truncated_table(dt, tau)

    def __post_init__(self):
        if self.table is None:
            self.table = truncated_table(self.dt, self.tau)


def _angle_bin(dx, dy, bins: int):
    ang = np.mod(np.arctan2(dy, dx), np.pi)
    return np.floor(ang / (np.pi / bins)).astype(np.int64) % bins


def _image_data(segments: Segments, camera: Camera, params: InitParams, scale: float) -> _ImageData:
    h, w = segments.image_shape
    seg = segments.endpoints
    d = seg[:, 2:] - seg[:, :2]
    L = np.hypot(d[:, 0], d[:, 1])
    dirs = d / np.maximum(L, 1e-12)[:, None]
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    u0, v0, u1, v1 = segments.roi
    diag = segments.roi_diagonal_px
    pad = int(0.3 * diag + 10 * scale)
    crop = (max(0, u0 - pad), max(0, v0 - pad), min(w, u1 + pad), min(h, v1 + pad))
    cw, ch = crop[2] - crop[0], crop[3] - crop[1]
    B = params.dt_bins
    sbin = _angle_bin(dirs[:, 0], dirs[:, 1], B)
    canv = np.full((B, ch, cw), 255, np.uint8)
    pts = np.rint(seg - np.array([crop[0], crop[1], crop[0], crop[1]])).astype(np.int32)
    for k in range(len(seg)):
        for b in (sbin[k] - 1, sbin[k], sbin[k] + 1):
            cv2.line(
                canv[b % B],
                (int(pts[k, 0]), int(pts[k, 1])),
                (int(pts[k, 2]), int(pts[k, 3])),
                0,
                1,
            )
    dt = np.stack([cv2.distanceTransform(canv[b], cv2.DIST_L2, 3) for b in range(B)])
    tau = max(params.tau_px * scale, params.tau_fraction * diag)
    # coverage samples along the detected segments (every ~2 px, at most 60 per segment)
    spacing = 2.0 * scale
    ns = np.clip(np.ceil(L / spacing).astype(int), 2, 60)
    sid = np.repeat(np.arange(len(seg)), ns)
    start = np.concatenate([[0], np.cumsum(ns)[:-1]]) if len(ns) else np.zeros(0, int)
    frac = (np.arange(sid.size) - start[sid] + 0.5) / ns[sid] if len(ns) else np.zeros(0)
    cov_pts = seg[sid, :2] + d[sid] * frac[:, None] if len(ns) else np.zeros((0, 2))
    compact = bool(segments.stats.get("roi_area_fraction", 0.0) <= params.compact_roi_fraction)
    return _ImageData(
        K=camera.K, seg=seg, dirs=dirs, normals=normals, lengths=L, crop=crop, dt=dt, bins=B,
        tau=tau, cov_pts=cov_pts, cov_dir=dirs[sid] if len(ns) else np.zeros((0, 2)),
        cov_w=(L / ns)[sid] if len(ns) else np.zeros(0), roi=segments.roi, width=w, height=h,
        roi_compact=compact, beta=_beta(segments, params),
        scale=scale, gray=segments.debug.get("smooth", np.zeros((h, w), np.uint8))[
            crop[1] : crop[3], crop[0] : crop[2]
        ],
    )  # fmt: skip


def _beta(segments: Segments, params: InitParams) -> float:
    """F-beta weight of the coverage for this image (see `InitParams.clutter_coverage_beta`)."""
    if segments.stats.get("clutter", False) and params.clutter_coverage_beta > 0:
        return float(params.clutter_coverage_beta)
    return float(params.coverage_beta)


def truncated_table(dt: np.ndarray, tau: float) -> np.ndarray:
    """The oriented distance transforms dt (B, h, w) truncated at tau, with a 1-pixel border
    of tau around each bin (B, h + 2, w + 2) float32: `_dt_lookup` clips its indices into the
    border, so a pixel outside the crop reads tau without a test."""
    nb, ch, cw = dt.shape
    tab = np.full((nb, ch + 2, cw + 2), np.float32(tau), np.float32)
    np.minimum(dt, np.float32(tau), out=tab[:, 1:-1, 1:-1])
    return tab


def _dt_lookup(img, uv: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Truncated oriented chamfer distances (float32) at pixels uv (..., 2) with orientation bins
    b (...); `img` has crop, tau and table (`truncated_table`)."""
    tab = img.table
    nb, ph, pw = tab.shape
    u = np.rint(uv[..., 0]).astype(np.int64)
    u -= img.crop[0] - 1
    v = np.rint(uv[..., 1]).astype(np.int64)
    v -= img.crop[1] - 1
    np.clip(u, 0, pw - 1, out=u)
    np.clip(v, 0, ph - 1, out=v)
    # one flat gather with clipped indices (faster than boolean-mask fancy indexing)
    v += np.clip(b, 0, nb - 1) * ph
    v *= pw
    v += u
    return tab.reshape(-1).take(v)


def _silhouette_offsets(E1, E2, radius, fx, min_px: float = 1.5):
    """Camera-frame offsets (..., E, 3) from a thick edge's axis to its silhouette lines
    (`models.silhouette_offset`); zero where the half-width is under `min_px` pixels."""
    return silhouette_offset(E1, E2, radius, fx, min_px)


def _transform(X: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points X (P, 3) under H poses: (H, P, 3) = R[h] X[p] + t[h], as one (P, 3) x (3, 3H)
    matrix product (the same three products and two sums per element as a stacked matmul, to
    the rounding of the BLAS kernel; 7x faster for 729 poses of 266 points)."""
    H = len(R)
    Y = X @ R.transpose(2, 0, 1).reshape(3, 3 * H)  # (P, 3H): M[j, 3h + i] = R[h, i, j]
    Y += t.reshape(1, 3 * H)
    return Y.reshape(len(X), H, 3).transpose(1, 0, 2)  # a view, (H, P, 3)


def _cheap_scores(ms: _ModelSamples, img: _ImageData, R: np.ndarray, t: np.ndarray, chunk=1500):
    """Chamfer cost in [0, 1] (0 = every visible sample on a detected edge) for H poses."""
    H = len(R)
    out = np.ones(H)
    for a in range(0, H, chunk):
        Rc, tc = R[a : a + chunk], t[a : a + chunk]
        vis = _edge_visible(ms, Rc, tc)  # (h, E)
        Xc = _transform(ms.X, Rc, tc)
        E1 = _transform(ms.e1, Rc, tc)
        E2 = _transform(ms.e2, Rc, tc)
        thick = ms.sign != 0
        if thick.any():  # the thick edges' offsets only
            te, inv = np.unique(ms.edge[thick], return_inverse=True)
            off = _silhouette_offsets(E1[:, te], E2[:, te], ms.radius[te], img.K[0, 0])
            Xc[:, thick] += ms.sign[thick][None, :, None] * off[:, inv]
        uv = project_ideal(img.K, Xc)
        e1 = project_ideal(img.K, E1)
        e2 = project_ideal(img.K, E2)
        de = e2 - e1
        eb = _angle_bin(de[..., 0], de[..., 1], img.bins)  # (h, E)
        b = eb[:, ms.edge]
        d = _dt_lookup(img, uv, b) / img.tau
        wv = vis[:, ms.edge] * ms.w[None, :]
        wsum = wv.sum(axis=1)
        out[a : a + chunk] = np.where(wsum > 0, (d * wv).sum(axis=1) / np.maximum(wsum, 1e-12), 1.0)
    return out


def _coverage_lite(ms: _ModelSamples, img: _ImageData, R, t, tol: float, chunk: int = 200):
    """Fraction (H,) of a few sample points per detected segment within tol of a projected,
    back-face-culled model edge (no orientation or interior test), for H poses."""
    H = len(R)
    out = np.zeros(H)
    if H == 0 or len(img.seg) == 0:
        return out
    L = img.lengths
    ts = np.array([0.15, 0.5, 0.85])
    pts = (
        img.seg[:, None, :2] + ts[None, :, None] * (img.seg[:, None, 2:] - img.seg[:, None, :2])
    ).reshape(-1, 2)
    w = np.repeat(L, len(ts))
    for a in range(0, H, chunk):
        Rc, tc = R[a : a + chunk], t[a : a + chunk]
        vis = _edge_visible(ms, Rc, tc)  # (h, E)
        e1 = project_ideal(img.K, _transform(ms.e1, Rc, tc))  # (h, E, 2)
        e2 = project_ideal(img.K, _transform(ms.e2, Rc, tc))
        dx, dy = e2[..., 0] - e1[..., 0], e2[..., 1] - e1[..., 1]  # (h, E)
        L2 = np.maximum(dx * dx + dy * dy, 1e-12)
        # point-to-segment distances, per component: (h, M, E)
        rx = pts[None, :, 0, None] - e1[:, None, :, 0]
        ry = pts[None, :, 1, None] - e1[:, None, :, 1]
        sp = (rx * dx[:, None] + ry * dy[:, None]) / L2[:, None]
        np.clip(sp, 0.0, 1.0, out=sp)
        rx -= sp * dx[:, None]
        ry -= sp * dy[:, None]
        dist2 = rx * rx + ry * ry
        dist2[np.broadcast_to(~vis[:, None, :], dist2.shape)] = np.inf
        ok = dist2.min(axis=2) < tol * tol
        # only detected segments near the projected target count (clutter elsewhere, e.g. on
        # the Earth, says nothing about this pose)
        lo = np.minimum(e1.min(axis=1), e2.min(axis=1))  # (h, 2)
        hi = np.maximum(e1.max(axis=1), e2.max(axis=1))
        pad = 0.3 * np.linalg.norm(hi - lo, axis=1)[:, None]
        near = np.all(
            (pts[None] >= (lo - pad)[:, None]) & (pts[None] <= (hi + pad)[:, None]), axis=2
        )
        if img.roi_compact:  # a compact ROI is the target: all of its segments count
            near |= _in_roi(img, pts)[None, :]
        wn = w[None, :] * near
        out[a : a + chunk] = (ok * wn).sum(axis=1) / np.maximum(wn.sum(axis=1), 1e-12)
    return out


def _in_roi(img: _ImageData, pts: np.ndarray) -> np.ndarray:
    u0, v0, u1, v1 = img.roi
    return (pts[:, 0] >= u0) & (pts[:, 0] < u1) & (pts[:, 1] >= v0) & (pts[:, 1] < v1)


def _segments_2d_distance(pts, pdir, s1, s2, ext=0.0):
    """Distance (M, S) of points to 2D segments (S,2)-(S,2), and |cos| of the direction angle."""
    dx, dy = s2[:, 0] - s1[:, 0], s2[:, 1] - s1[:, 1]
    L2 = np.maximum(dx * dx + dy * dy, 1e-12)
    px, py = pts[:, 0:1], pts[:, 1:2]
    rx, ry = px - s1[:, 0], py - s1[:, 1]  # (M, S)
    s = np.clip((rx * dx + ry * dy) / L2, -ext, 1.0 + ext)
    ex = px - (s1[:, 0] + s * dx)
    ey = py - (s1[:, 1] + s * dy)
    dist = np.sqrt(ex * ex + ey * ey)
    cosang = np.abs(pdir[:, 0:1] * dx + pdir[:, 1:2] * dy) / np.sqrt(L2)
    return dist, cosang


_COS_ORIENT = np.cos(np.deg2rad(20.0))


def _interior_mask(model, K, R, t, img: _ImageData, erode_px: float):
    """Mask of points well inside the projected target (faces filled, eroded by erode_px),
    computed on a grid of at most ~256 px (crop frame): returns (mask, factor) with the mask
    indexed at rint(crop pixel * factor)."""
    cw, ch = img.crop[2] - img.crop[0], img.crop[3] - img.crop[1]
    fct = min(1.0, 256.0 / max(cw, ch, 1))
    mh, mw = max(1, int(np.ceil(ch * fct))), max(1, int(np.ceil(cw * fct)))
    mask = np.zeros((mh, mw), np.uint8)
    Vc = np.asarray(model.vertices) @ R.T + t
    if np.any(Vc[:, 2] <= 1e-3):
        return mask.astype(bool), fct
    uv = (project_ideal(K, Vc) - np.array([img.crop[0], img.crop[1]])) * fct
    for f in model.faces:  # one by one: fillPoly of several polygons is even-odd
        cv2.fillPoly(mask, [np.rint(uv[f]).astype(np.int32)], 1)
    k = int(2 * round(erode_px * fct) + 1)
    if k > 1:
        mask = cv2.erode(mask, np.ones((k, k), np.uint8))
    return mask.astype(bool), fct


def _region_inhomogeneity(model, img: _ImageData, R, t, band_px: float) -> float:
    """Intensity variance within the projected faces and a background band around the
    silhouette, relative to the variance over all of them (0 = every region uniform, ~1 = the
    regions explain nothing). A right pose splits the image into (nearly) uniform faces and
    background; a wrong one cuts across them. Face borders (+-1 px) are left out."""
    if img.gray is None or img.gray.size == 0:
        return 0.0
    Vc = np.asarray(model.vertices) @ R.T + t
    if np.any(Vc[:, 2] <= 1e-3):
        return 1.0
    uv = project_ideal(img.K, Vc) - np.array([img.crop[0], img.crop[1]])
    lab = np.zeros(img.gray.shape, np.int32)
    nrm = np.asarray(model.face_normals) @ R.T
    cen = np.array([Vc[f].mean(axis=0) for f in model.faces])
    front = np.einsum("ij,ij->i", nrm, cen) < 0
    order = np.argsort(-np.linalg.norm(cen, axis=1))  # painter's order: far to near
    for k in order:
        if front[k]:
            cv2.fillPoly(lab, [np.rint(uv[model.faces[k]]).astype(np.int32)], int(k) + 2)
    sil = (lab > 0).astype(np.uint8)
    if not sil.any():
        return 1.0
    k3 = np.ones((3, 3), np.uint8)
    labf = lab.astype(np.float32)
    uniform = cv2.dilate(labf, k3) == -cv2.dilate(-labf, k3)
    reg = np.where(uniform, lab, 0)
    kb = int(2 * round(band_px) + 1)
    outside = (cv2.dilate(sil, np.ones((kb, kb), np.uint8)) > 0) & (cv2.dilate(sil, k3) == 0)
    reg[outside] = 1
    sel = reg > 0
    L = reg[sel]
    I = img.gray[sel].astype(float)
    if len(I) < 20:
        return 1.0
    n = np.bincount(L)
    s1 = np.bincount(L, I)
    s2 = np.bincount(L, I * I)
    ok = n > 5
    mean = s1 / np.maximum(n, 1)
    within = float((s2 - n * mean**2)[ok].sum() / max(n[ok].sum(), 1))
    return float(np.clip(within / max(float(I.var()), 1e-9), 0.0, 1.0))


def _coverage(
    img: _ImageData, s1, s2, tol: float, interior=None, outside_penalty: float = 1.0
) -> float:
    """Fraction of the detected segment length within tol of (and parallel to) model segments.

    Detected segment samples well inside the projected target (`interior`: the (mask, factor)
    of `_interior_mask`) that no model edge explains are surface texture (solar cells, blanket
    folds, markings) and are left out of the denominator; unexplained samples outside the
    target count against it (`outside_penalty` times).
    """
    if len(s1) == 0 or len(img.cov_pts) == 0:
        return 0.0
    dist, cosang = _segments_2d_distance(img.cov_pts, img.cov_dir, s1, s2)
    ok = ((dist < tol) & (cosang > _COS_ORIENT)).any(axis=1)
    w = img.cov_w
    # only detected segments near the projected target count (clutter elsewhere says nothing)
    lo = np.minimum(s1.min(axis=0), s2.min(axis=0))
    hi = np.maximum(s1.max(axis=0), s2.max(axis=0))
    pad = 0.3 * float(np.linalg.norm(hi - lo))
    near = np.all((img.cov_pts >= lo - pad) & (img.cov_pts <= hi + pad), axis=1)
    if img.roi_compact:  # a compact ROI is the target: all of its segments count
        near |= _in_roi(img, img.cov_pts)
    w = w * near
    if interior is not None:
        mask, fct = interior
        u = np.rint((img.cov_pts[:, 0] - img.crop[0]) * fct).astype(int)
        v = np.rint((img.cov_pts[:, 1] - img.crop[1]) * fct).astype(int)
        inside = (u >= 0) & (u < mask.shape[1]) & (v >= 0) & (v < mask.shape[0])
        texture = np.zeros(len(u), bool)
        texture[inside] = mask[v[inside], u[inside]]
        w = np.where(texture & ~ok, 0.0, w)
        # detected edges outside the target that the pose does not explain (an antenna the
        # pose has elsewhere, a body edge beyond its silhouette) are the evidence that separates
        # near-symmetric poses: they count `outside_penalty` times
        w = np.where(~texture & ~ok, outside_penalty * w, w)
    return float((w * ok).sum() / max(w.sum(), 1e-12))


def _culled_projected_edges(ms: _ModelSamples, K, R, t):
    vis = _edge_visible(ms, R[None], t[None])[0]
    E1 = ms.e1[vis] @ R.T + t
    E2 = ms.e2[vis] @ R.T + t
    rad = ms.radius[vis]
    thick = rad > 0
    if thick.any():
        off = _silhouette_offsets(E1[thick], E2[thick], rad[thick], K[0, 0])
        E1 = np.vstack([E1[~thick], E1[thick] + off, E1[thick] - off])
        E2 = np.vstack([E2[~thick], E2[thick] + off, E2[thick] - off])
    return project_ideal(K, E1), project_ideal(K, E2)


# ---------------------------------------------------------------------------------------------
# hypotheses


def _f_beta(precision, recall, beta: float):
    """F-beta of the model-edge inlier fraction ("precision") and the image-edge coverage
    ("recall"); beta > 1 weights the coverage more: many model edges are legitimately invisible
    (unlit faces, a dark solar panel against space), unexplained image edges are not."""
    b2 = beta * beta
    return (1 + b2) * precision * recall / np.maximum(b2 * precision + recall, 1e-12)
