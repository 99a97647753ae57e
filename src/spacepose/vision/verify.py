"""Whole-image verification and robust dense-edge refinement of pose hypotheses.

The feature-group search (`pose_init`) scores a hypothesis against the *line segments* it
detected; on real photographs half of the body is in shadow, cables, blankets and screws make
segments the wireframe lacks, and the Earth fills the rest, so that score is a poor judge. This
module looks at the image itself:

- `EdgeEvidence` (once per image): Canny edge pixels of the smoothed, rectified image around
  the target (thresholds from the crop's own gradient statistics, not tuned per image), their
  gradient orientation, and one distance transform per orientation bin (each edge pixel is
  written into its own bin and the two neighbours, i.e. +-1.5 bins of tolerance). This is the
  oriented chamfer / directional distance transform of Liu et al. ("Fast directional chamfer
  matching", CVPR 2010) and of the edge-template matchers surveyed in docs/pose_init.md.
- `verification_score`: for the visible model edges (hidden-line removal) of a pose, each
  sample's evidence is the truncated quadratic match e(d) = max(0, 1 - (d / tau)^2) of its
  oriented distance d, *minus* the smaller of the same matches at two points offset by
  +-`offset_factor * tau` along the edge normal (clutter on both sides). A model edge lying on
  a real, isolated image edge scores ~1; one on nothing scores 0 (a model edge in shadow costs
  its weight but never more: robust to missing edges); one lying in dense clutter (clouds, MLI
  wrinkles, edges of every orientation everywhere) scores less because the probes match as
  well: accidental alignment with clutter is discounted (in random strokes covering 13 % of
  the pixels a pose scores 0.6 of its matched fraction, see the tests). Extra image edges
  that the model lacks (cables, bolts) cost nothing. The score is the length-weighted mean
  over the visible samples (0..1), with the silhouette (outline) samples weighted
  `silhouette_weight` times: the outline is seen against the background where a face is unlit.
  Samples that cannot show (both sides dark: a shadowed face against the black sky, `observable`)
  are left out of the mean, which is taken over at least `min_observable` of the visible length.
- `discriminative_scores`: the same evidence of two poses on the edges where they differ only
  (a pose and its flip share most edges, which then say nothing).
- `refine_dense`: a robust Gauss-Newton / Levenberg-Marquardt fit of the pose to *all* edge
  pixels near the projected model (ViSP's moving-edges idea: for each visible sample, search
  along the projected normal for the nearest edge pixel of compatible orientation), Tukey
  biweight on the point-to-tangent residuals with a MAD scale, shrinking search ranges. It
  returns the pose, the fit RMS and the 6x6 covariance of the last step.

Pose perturbation of the refinement and of its covariance (docs/conventions.md, "Pose
perturbations and Jacobians"): R <- exp([dw]x) R, t <- t + dt, state [dt (m), dw (rad)], both
in camera axes: the order and axes of `navigation.mekf.pose_covariance_camera`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..camera import Camera, line_pose_jacobian, project_ideal
from ..models import Wireframe, lit_edges, silhouette_offset, visible_segments_recent
from ..rotations import rot_exp

__all__ = [
    "DenseFit",
    "EdgeEvidence",
    "VerifyParams",
    "build_evidence",
    "discriminative_scores",
    "refine_dense",
    "verification_score",
]


@dataclass(frozen=True)
class VerifyParams:
    """Parameters of the verification and dense refinement (pixel values at the 752x580
    reference diagonal; they scale with the image diagonal).

    bins: orientation bins of the distance transforms; tau_px: match tolerance; offset_factor:
    the clutter probes sit at +-offset_factor * tau along the normal; spacing_px: model sample
    spacing; silhouette_weight: weight of outline samples; canny_high_fraction: Canny high
    threshold as a fraction of the 99th percentile of the gradient in the crop (low = half of
    it), floored at `canny_noise_factor` times the median gradient (the noise floor);
    search_px: successive normal search ranges of the dense refinement; iterations: Gauss-Newton
    steps per range; tukey_c: Tukey constant in MAD-sigmas; min_sigma_px: floor of the robust
    scale; correlation_px: residual correlation length along an edge (the covariance is inflated
    by correlation_px / spacing_px, as neighbouring samples are not independent);
    dark_fraction / observe_probe_factor / min_observable: edges that cannot show (see
    `observable`) are left out of the score; a sample is observable when the brighter of two
    probes at +-observe_probe_factor * tau along its normal is above the dark level
    (`EdgeEvidence.dark`: dark_fraction of the way from the crop's 2nd to its 99.5th intensity
    percentile); dark_fraction = 0 scores every visible edge. The score's denominator is at
    least min_observable of the visible length, so a pose lying on the dark sky scores low.
    model_error_inflation: a further factor for what the residuals do not show (wireframe vs.
    real shape, edge biases of shading and blur): with 1 the NEES of the 6-D pose error on 18
    correct answers of the development renders was 35 on average (median 10.5, 6 expected);
    4 makes the covariance a safe initial covariance for the filter.
    """

    bins: int = 8
    tau_px: float = 2.0
    offset_factor: float = 3.0
    spacing_px: float = 2.0
    silhouette_weight: float = 1.5
    canny_high_fraction: float = 0.25
    canny_noise_factor: float = 4.0
    search_px: tuple[float, ...] = (10.0, 4.0)
    iterations: int = 4
    tukey_c: float = 4.685
    min_sigma_px: float = 0.5
    correlation_px: float = 6.0
    model_error_inflation: float = 4.0
    dark_fraction: float = 0.08
    observe_probe_factor: float = 2.0
    min_observable: float = 0.5


@dataclass
class EdgeEvidence:
    """Dense edge evidence of one (rectified, ideal-pinhole) image, in a crop around the ROI."""

    K: np.ndarray
    crop: tuple[int, int, int, int]  # u0, v0, u1, v1 (full-image pixels)
    edges: np.ndarray  # (h, w) bool Canny edge pixels (crop)
    ebin: np.ndarray  # (h, w) int orientation bin of each pixel's edge direction
    dt: np.ndarray  # (B, h, w) float32 oriented distance transforms
    bins: int
    scale: float
    width: int
    height: int
    gray: np.ndarray | None = None  # (h, w) uint8 smoothed intensity of the crop
    dark: float = -1.0  # intensity at or below which neither side of an edge is lit

    def tau(self, params: VerifyParams) -> float:
        return params.tau_px * self.scale


def _bin_of(dx, dy, bins: int):
    ang = np.mod(np.arctan2(dy, dx), np.pi)
    return np.floor(ang / (np.pi / bins)).astype(np.int64) % bins


def build_evidence(
    smooth: np.ndarray,
    K: np.ndarray,
    crop: tuple[int, int, int, int],
    scale: float,
    params: VerifyParams = VerifyParams(),
    valid: np.ndarray | None = None,
    max_scale: float | None = None,
    with_dt: bool = True,
) -> EdgeEvidence:
    """Edge evidence of the smoothed image `smooth` (uint8 (H, W), ideal pixels) in `crop`.

    max_scale: when the image is larger than `max_scale` times the reference diagonal, the crop
    is resampled down to it (the coarse level of a coarse-to-fine search); the evidence's `K`
    then maps camera rays straight to pixels of the resampled crop (its `crop` origin is 0, 0).
    with_dt: False skips the distance transforms (enough for `refine_dense`, not for
    `verification_score`).
    """
    H, W = smooth.shape
    u0, v0, u1, v1 = (int(c) for c in crop)
    sub = np.ascontiguousarray(smooth[v0:v1, u0:u1])
    K = np.array(K, float)
    if max_scale is not None and scale > max_scale and sub.size:
        f = max_scale / scale
        nw, nh = max(1, int(round(sub.shape[1] * f))), max(1, int(round(sub.shape[0] * f)))
        fx, fy = nw / sub.shape[1], nh / sub.shape[0]
        sub = cv2.resize(sub, (nw, nh), interpolation=cv2.INTER_AREA)
        if valid is not None:
            valid = cv2.resize(valid[v0:v1, u0:u1].astype(np.uint8), (nw, nh)) > 0
        A = np.array(
            [[fx, 0.0, 0.5 * fx - 0.5 - fx * u0], [0.0, fy, 0.5 * fy - 0.5 - fy * v0], [0, 0, 1.0]]
        )
        K = A @ K
        u0, v0, u1, v1 = 0, 0, nw, nh
        W, H = nw, nh
        scale = max_scale
    gx = cv2.Sobel(sub, cv2.CV_16S, 1, 0, ksize=3)
    gy = cv2.Sobel(sub, cv2.CV_16S, 0, 1, ksize=3)
    mag = np.hypot(gx.astype(np.float32), gy.astype(np.float32))
    if valid is not None:
        mag[~valid[v0:v1, u0:u1]] = 0.0
    if mag.size == 0 or float(mag.max()) <= 0:
        e = np.zeros(sub.shape, bool)
    else:
        p99 = float(np.percentile(mag, 99.0))
        floor = params.canny_noise_factor * float(np.median(mag))
        hi = max(params.canny_high_fraction * p99, floor, 8.0)
        e = cv2.Canny(gx, gy, 0.5 * hi, hi, L2gradient=True) > 0
        if valid is not None:
            e &= valid[v0:v1, u0:u1]
    B = params.bins
    # edge direction is perpendicular to the gradient
    eb = _bin_of(-gy.astype(np.float32), gx.astype(np.float32), B)
    h, w = sub.shape
    dark = dark_level(sub, params.dark_fraction)
    if not with_dt:
        return EdgeEvidence(K, (u0, v0, u1, v1), e, eb, np.zeros((B, 0, 0), np.float32), B,
                            scale, W, H, sub, dark)  # fmt: skip
    dt = np.empty((B, h, w), np.float32)
    for b in range(B):
        near = e & ((eb == b) | (eb == (b + 1) % B) | (eb == (b - 1) % B))
        canv = np.where(near, 0, 255).astype(np.uint8)
        dt[b] = cv2.distanceTransform(canv, cv2.DIST_L2, 3)
    return EdgeEvidence(K, (u0, v0, u1, v1), e, eb, dt, B, scale, W, H, sub, dark)


def dark_level(gray: np.ndarray, fraction: float, floor: float = -1.0) -> float:
    """Dark level of an image crop: `fraction` of the way from its 2nd to its 99.5th intensity
    percentile, at least `floor` (-1 by default: when `fraction` <= 0 or the crop is empty
    nothing is dark)."""
    if fraction <= 0 or gray.size == 0:
        return float(max(-1.0, floor))
    sub = gray[::2, ::2]
    if sub.dtype == np.uint8:
        lo, hi = uint8_percentiles(sub, (2.0, 99.5))
    else:
        lo, hi = np.percentile(sub, (2.0, 99.5))
    return float(max(lo + fraction * (hi - lo), floor))


def uint8_percentiles(a: np.ndarray, q) -> tuple[float, ...]:
    """`np.percentile(a, q)` (linear method) of a uint8 array from its histogram: the same
    numbers (numpy's interpolation, `_lerp`) at a tenth of the time of a sort."""
    cum = np.cumsum(np.bincount(np.asarray(a, np.uint8).ravel(), minlength=256))
    n = int(cum[-1])
    out = []
    for qq in np.atleast_1d(np.asarray(q, float)):
        pos = qq / 100.0 * (n - 1)
        i0 = int(np.floor(pos))
        t = pos - i0
        v0, v1 = (float(x) for x in np.searchsorted(cum, [i0, min(i0 + 1, n - 1)], side="right"))
        d = v1 - v0
        out.append(v1 - d * (1.0 - t) if t >= 0.5 else v0 + d * t)
    return tuple(out)


def observable(ev: EdgeEvidence, uv: np.ndarray, nrm: np.ndarray, probe_px: float) -> np.ndarray:
    """(P,) bool: could an image edge show at the projected samples uv (P, 2)? False where
    both sides (probes at +-probe_px along the normals nrm) are dark: a model edge between a
    shadowed face and the black sky (or two shadowed faces) leaves no trace in any image, so
    its absence says nothing about the pose (lit-edge scoring, cf. the shadow-aware edge
    selection of model-based spacecraft trackers, Petit, Marchand & Kanani 2012)."""
    if ev.gray is None or ev.dark < 0 or ev.gray.size == 0:
        return np.ones(len(uv), bool)
    h, w = ev.gray.shape

    def at(p):
        u = np.clip(np.rint(p[:, 0]).astype(np.int64) - ev.crop[0], 0, w - 1)
        v = np.clip(np.rint(p[:, 1]).astype(np.int64) - ev.crop[1], 0, h - 1)
        return ev.gray[v, u]

    side = np.maximum(at(uv + probe_px * nrm), at(uv - probe_px * nrm))
    return side > ev.dark


@dataclass(frozen=True)
class _Samples:
    X: np.ndarray  # (P, 3) target frame
    D: np.ndarray  # (P, 3) edge directions, target frame
    w: np.ndarray  # (P,) weights
    outline: np.ndarray  # (P,) bool silhouette samples
    lit: np.ndarray | None = None  # (P,) bool: predicted lit by the Sun (`sun_t` given)


def edge_samples(q1, q2, R, t, K, spacing_px: float, max_per_edge: int):
    """Samples about every `spacing_px` image pixels along the camera-frame segments q1 -> q2
    (M,3) of pose (R, t), at the middles of k equal parts (2 <= k <= max_per_edge): e (P,) the
    segment of each sample, k (M,), lpx (M,) the projected lengths (px, through K), X (P,3)
    the samples and D (P,3) the unit segment directions in the target frame, L (M,) the
    segments' lengths (m)."""
    p1 = (q1 - t) @ R  # back to the target frame: R^T (x - t)
    p2 = (q2 - t) @ R
    lpx = np.linalg.norm(project_ideal(K, q2) - project_ideal(K, q1), axis=1)
    k = np.clip(np.ceil(lpx / spacing_px).astype(int), 2, max_per_edge)
    e = np.repeat(np.arange(len(q1)), k)
    start = np.concatenate([[0], np.cumsum(k)[:-1]])
    s = (np.arange(e.size) - start[e] + 0.5) / k[e]
    X = p1[e] + s[:, None] * (p2 - p1)[e]
    d = p2 - p1
    L = np.linalg.norm(d, axis=1)
    D = (d / np.maximum(L, 1e-12)[:, None])[e]
    return e, k, lpx, X, D, L


def _samples(
    model: Wireframe, camera: Camera, R, t, spacing_px, silhouette_weight, K=None, sun_t=None
):
    """Visible model edge samples (every `spacing_px` in the image) of pose (R, t). With the
    Sun direction `sun_t` (target axes) each sample is flagged `lit` when one of its edge's
    faces is both towards the camera and towards the Sun (a thin part: when the Sun is not
    behind it, within 60 deg of the line of sight)."""
    vis = visible_segments_recent(model, R, t, camera)
    if len(vis) == 0:
        z = np.zeros((0, 3))
        return _Samples(z, z, np.zeros(0), np.zeros(0, bool), np.zeros(0, bool))
    q1, q2 = vis.p1_c, vis.p2_c
    rad = np.asarray(model.edge_radius, float)[vis.edge_index]
    adj = np.asarray(model.edge_faces)[vis.edge_index]
    # an edge with one front and one back face (or a single face) is on the outline
    cam_t = -R.T @ t
    fn, fd = np.asarray(model.face_normals), np.asarray(model.face_offsets)
    front = cam_t @ fn.T > fd
    valid = adj >= 0
    nfront = (front[np.where(valid, adj, 0)] & valid).sum(axis=1)
    outline = ((nfront == 1) & (valid.sum(axis=1) >= 1)) | (rad > 0)
    lit = None
    if sun_t is not None:
        lit = lit_edges(model, R, t, sun_t, vis.edge_index, (q1 + q2) / 2.0)
    thick = rad > 0
    if thick.any():  # thin parts: their two silhouette lines
        off = silhouette_offset(q1[thick], q2[thick], rad[thick], camera.fx, 1.5)
        q1 = np.vstack([q1[~thick], q1[thick] + off, q1[thick] - off])
        q2 = np.vstack([q2[~thick], q2[thick] + off, q2[thick] - off])
        outline = np.concatenate([outline[~thick], outline[thick], outline[thick]])
        if lit is not None:
            lit = np.concatenate([lit[~thick], lit[thick], lit[thick]])
    Kp = camera.K if K is None else K
    e, k, lpx, X, D, _ = edge_samples(q1, q2, R, t, Kp, spacing_px, 200)
    w = (lpx / k)[e] * np.where(outline[e], silhouette_weight, 1.0)
    return _Samples(X, D, w, outline[e], None if lit is None else lit[e])


def _image_geometry(K, R, t, S: _Samples):
    Xc = S.X @ R.T + t
    uv = project_ideal(K, Xc)
    uv2 = project_ideal(K, Xc + 1e-3 * (S.D @ R.T))
    tg = uv2 - uv
    tg /= np.maximum(np.linalg.norm(tg, axis=1), 1e-12)[:, None]
    nrm = np.column_stack([-tg[:, 1], tg[:, 0]])
    return Xc, uv, tg, nrm


def _dt_at(ev: EdgeEvidence, uv, b, cap):
    u = np.rint(uv[:, 0]).astype(np.int64) - ev.crop[0]
    v = np.rint(uv[:, 1]).astype(np.int64) - ev.crop[1]
    h, w = ev.edges.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(len(uv), cap, np.float32)
    out[inside] = ev.dt[b[inside], v[inside], u[inside]]
    return np.minimum(out, cap)


@dataclass(frozen=True)
class _SampleEvidence:
    S: _Samples
    uv: np.ndarray  # (P, 2) projected samples (evidence pixels)
    evid: np.ndarray  # (P,) clutter-discounted match (0..1)
    obs: np.ndarray  # (P,) bool observable
    d0: np.ndarray  # (P,) oriented distance (px, capped)
    clutter: np.ndarray  # (P,) match at the clutter probes


def _sample_evidence(
    model, camera, ev: EdgeEvidence, R, t, params: VerifyParams, samples=None, sun_c=None
):
    """Per-sample evidence of pose (R, t) (module docstring); None when nothing is visible.
    With the Sun direction `sun_c` (camera axes) a sample predicted lit is observable whatever
    the image shows there."""
    sun_t = None if sun_c is None else np.asarray(R, float).T @ np.asarray(sun_c, float)
    S = samples or _samples(
        model, camera, R, t, params.spacing_px * ev.scale, params.silhouette_weight, ev.K, sun_t
    )
    if len(S.X) < 4:
        return None
    Xc, uv, tg, nrm = _image_geometry(ev.K, R, t, S)
    if np.any(Xc[:, 2] <= 1e-3):
        return None
    tau = ev.tau(params)
    b = _bin_of(tg[:, 0], tg[:, 1], ev.bins)
    cap = 3.0 * tau

    def match(p):
        d = _dt_at(ev, p, b, cap)
        return np.maximum(0.0, 1.0 - (d / tau) ** 2), d

    m0, d0 = match(uv)
    off = params.offset_factor * tau
    clutter = np.minimum(match(uv + off * nrm)[0], match(uv - off * nrm)[0])
    evid = np.maximum(0.0, m0 - clutter)
    obs = observable(ev, uv, nrm, params.observe_probe_factor * tau)
    if S.lit is not None:
        obs = obs | S.lit
    return _SampleEvidence(S, uv, evid, obs, d0, clutter)


def discriminative_scores(
    model, camera, ev: EdgeEvidence, pose_a, pose_b, params=VerifyParams(), sun_c=None
):
    """Evidence of two poses (R, t) on the edges where they differ: each pose's observable
    samples farther than `offset_factor * tau` from every sample of the other pose, scored as
    in `verification_score` (length-weighted mean). Two poses of a near-symmetric body (a flip)
    share most edges, which then say nothing; the antennae and the few asymmetric edges decide.
    Returns (score_a, score_b, weight_a, weight_b), weights the discriminative length in
    pixels (0 where the poses look the same). Cf. the pairwise disambiguation of symmetric
    objects by their distinguishing features (e.g. Ulrich, Wiedemann & Steger, PAMI 2012).
    With the Sun direction `sun_c` (camera axes, known on board) an edge that a pose predicts
    lit counts even where the image is dark on both sides: a flip that puts a lit antenna on
    the black sky pays for it.
    """
    ea = _sample_evidence(model, camera, ev, *pose_a, params, sun_c=sun_c)
    eb = _sample_evidence(model, camera, ev, *pose_b, params, sun_c=sun_c)
    if ea is None or eb is None:
        return 0.0, 0.0, 0.0, 0.0
    gap = params.offset_factor * ev.tau(params)
    out = []
    for x, y in ((ea, eb), (eb, ea)):
        d, _ = cKDTree(y.uv).query(x.uv, k=1)
        w = x.S.w * x.obs * (d > gap)
        W = float(w.sum())
        out.append((float((w * x.evid).sum() / W) if W > 0 else 0.0, W))
    return out[0][0], out[1][0], out[0][1], out[1][1]


_NO_PARTS = {"evidence": 0.0, "observable": 0.0, "matched": 0.0, "clutter": 0.0, "outline": 0.0}


def verification_score(
    model: Wireframe,
    camera: Camera,
    ev: EdgeEvidence,
    R,
    t,
    params: VerifyParams = VerifyParams(),
    samples: _Samples | None = None,
) -> tuple[float, dict]:
    """Whole-image score (0..1) of pose (R, t) and its parts (see the module docstring):
    {"evidence": the score, "observable": fraction of the visible length that could show
    (`observable`), "matched": fraction of the observable length within tau,
    "clutter": mean match at the offset probes, "outline": score of the outline alone}."""
    se = _sample_evidence(model, camera, ev, R, t, params, samples)
    if se is None:
        return 0.0, dict(_NO_PARTS)
    S, evid, obs, d0, clutter = se.S, se.evid, se.obs, se.d0, se.clutter
    tau = ev.tau(params)
    w_all = S.w
    W_all = max(float(w_all.sum()), 1e-12)
    w = w_all * obs
    W = max(float(w.sum()), params.min_observable * W_all, 1e-12)
    score = float((w * evid).sum() / W)
    o = S.outline
    wo = float(w[o].sum())
    parts = {
        "evidence": score,
        "observable": float(w.sum() / W_all),
        "matched": float((w * (d0 < tau)).sum() / W),
        "clutter": float((w * clutter).sum() / W),
        "outline": float((w[o] * evid[o]).sum() / wo) if wo > 0 else 0.0,
    }
    return score, parts


@dataclass(frozen=True)
class DenseFit:
    """Result of `refine_dense`: pose, fit quality and covariance.

    rms_px: robust (inlier) RMS of the point-to-tangent residuals; n_matched: samples matched
    in the last pass; matched_fraction: their share of the visible samples; covariance: 6x6 of
    [dt (m), dw (rad)], both in camera axes (module docstring; None if singular).
    """

    R: np.ndarray
    t: np.ndarray
    rms_px: float
    n_matched: int
    matched_fraction: float
    covariance: np.ndarray | None


def _nearest_edge_along_normal(ev: EdgeEvidence, uv, nrm, tg, rng_px):
    """Signed offset (P,) along the normal of the nearest compatible edge pixel within rng_px
    (nan where none)."""
    n_steps = int(np.ceil(rng_px))
    ks = np.arange(-n_steps, n_steps + 1, dtype=np.float64)
    order = np.argsort(np.abs(ks), kind="stable")
    ks = ks[order]
    P = len(uv)
    pts = uv[:, None, :] + ks[None, :, None] * nrm[:, None, :]  # (P, S, 2)
    u = np.rint(pts[..., 0]).astype(np.int64) - ev.crop[0]
    v = np.rint(pts[..., 1]).astype(np.int64) - ev.crop[1]
    h, w = ev.edges.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    uc, vc = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    e = ev.edges[vc, uc] & inside
    b = _bin_of(tg[:, 0], tg[:, 1], ev.bins)[:, None]
    pb = ev.ebin[vc, uc]
    db = np.abs(pb - b) % ev.bins
    db = np.minimum(db, ev.bins - db)
    ok = e & (db <= 1)
    has = ok.any(axis=1)
    first = np.argmax(ok, axis=1)
    off = np.full(P, np.nan)
    off[has] = ks[first[has]]
    # sub-pixel: the exact distance of the hit pixel centre along the normal
    hit = pts[np.arange(P), first] if P else np.zeros((0, 2))
    if P:
        cu = np.rint(hit[:, 0])
        cv_ = np.rint(hit[:, 1])
        exact = (cu - uv[:, 0]) * nrm[:, 0] + (cv_ - uv[:, 1]) * nrm[:, 1]
        off[has] = exact[has]
    return off


def refine_dense(
    model: Wireframe,
    camera: Camera,
    ev: EdgeEvidence,
    R,
    t,
    params: VerifyParams = VerifyParams(),
) -> DenseFit:
    """Robust LM fit of pose (R, t) to the edge pixels near the projected visible model edges."""
    s = ev.scale
    K = ev.K
    R = np.array(R, float)
    t = np.array(t, float)
    rms, n_m, frac, cov = np.inf, 0, 0.0, None
    for rng_px in params.search_px:
        S = _samples(model, camera, R, t, params.spacing_px * s, 1.0, K)
        if len(S.X) < 8:
            break
        Xc, uv, tg, nrm = _image_geometry(K, R, t, S)
        if np.any(Xc[:, 2] <= 1e-3):
            break
        off = _nearest_edge_along_normal(ev, uv, nrm, tg, rng_px * s)
        m = np.isfinite(off)
        if m.sum() < 8:
            break
        target = uv[m] + off[m, None] * nrm[m]
        Xm, nm, wm = S.X[m], nrm[m], S.w[m] / max(float(S.w[m].mean()), 1e-12)
        lam = 1e-3
        for _ in range(params.iterations):
            Xcm = Xm @ R.T + t
            if np.any(Xcm[:, 2] <= 1e-3):
                break
            r = np.sum(nm * (project_ideal(K, Xcm) - target), axis=1)
            sig = max(1.4826 * float(np.median(np.abs(r))), params.min_sigma_px * s)
            c = params.tukey_c * sig
            a = np.abs(r) / c
            wt = wm * np.where(a < 1.0, (1.0 - a * a) ** 2, 0.0)
            J = line_pose_jacobian(K, Xcm, t, nm)  # (P, 6) d r / d[dt, dw]
            A = J.T @ (J * wt[:, None])
            g = J.T @ (wt * r)
            Ad = A + lam * np.diag(np.diag(A) + 1e-9)
            try:
                delta = -np.linalg.solve(Ad, g)
            except np.linalg.LinAlgError:
                break
            R = rot_exp(delta[3:]) @ R
            t = t + delta[:3]
            inl = wt > 0
            n_m = int(inl.sum())
            rms = float(np.sqrt(np.average(r[inl] ** 2))) if n_m else np.inf
            frac = n_m / max(len(S.X), 1)
            if np.linalg.norm(delta[3:]) < 1e-7 and np.linalg.norm(delta[:3]) < 1e-7 * t[2]:
                break
        # covariance of the last pass: sigma^2 (J^T W J)^-1, inflated for correlated samples
        try:
            sig2 = max(rms, params.min_sigma_px * s) ** 2
            infl = max(1.0, params.correlation_px / params.spacing_px)
            infl *= params.model_error_inflation
            P = np.linalg.inv(A) * sig2 * infl
            cov = 0.5 * (P + P.T)
        except (np.linalg.LinAlgError, UnboundLocalError):
            cov = None
    return DenseFit(R, t, rms, n_m, frac, cov)
