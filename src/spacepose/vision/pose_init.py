"""Pose initialization from a single image (Sharma & D'Amico, "Pose initialization"; Sharma,
Ventura & D'Amico, JSR 2018): image processing -> feature groups -> hypotheses -> PnP ->
scoring -> refinement of the best few -> selection by score.

    from spacepose.vision import initialize_pose
    est = initialize_pose(image, load_camera("prisma"), load_wireframe("tango"))
    est.q_c_t, est.t_c, est.reprojection_error_px, est.timings

Pipeline (image quantities in ideal pixels: the image is rectified first when the camera has
distortion):

1. `edges.detect_segments`: WGE, ROI, Sobel/Hough + Canny/Hough streams, merging, refit.
2. `groups.image_groups` and the cached `groups.model_features` (groups, symmetries).
3. Hypotheses: every image group is paired with every model group of the same kind, in every
   admissible end-point ordering (`groups.orderings`), after a size test against the range prior
   (`InitParams.range_m`): an image group is too large/small for a model group when no range in
   the prior can project it at that size. Each hypothesis is solved on undistorted normalised
   points with IPPE (planar model groups, both solutions), SQPnP (4 points) or EPnP (5 points).
   Solutions outside the range prior or whose model centre projects outside the ROI are dropped.
4. Ranking, vectorised over all solutions: (A) oriented chamfer cost of the back-face-culled
   model edges in orientation-binned distance transforms of the detected segments; (B) for the
   best `n_prescreen`, a light coverage of the detected segments near the projected target;
   (C) for the best `n_coverage`, the F1 of chamfer fit and a texture-aware coverage (detected
   edges inside the projected target that no model edge explains are surface texture and do
   not count). Near-duplicate poses are suppressed.
5. The best `n_refine` (the paper refines five; 8 by default) are refined by Gauss-Newton /
   Levenberg-Marquardt (Huber weights) on point-to-line distances of the visible model edges
   (hidden-line removal: `models.visible_segments`; antennae as their two silhouette lines) to
   the associated detected lines, with a shrinking association gate (pose steps [dt, dw], left
   perturbation in camera axes: docs/conventions.md). The best `n_alternatives`
   are also re-tried under the model's approximate symmetries and the weak-perspective mirror
   flip. Each candidate is scored (`score_pose`): F1 of the visible-model-edge inlier fraction
   and the coverage, RMS reprojection error. The highest score wins.
6. Whole-image verification (`verify`, docs/pose_init.md): the best refined candidates are
   fitted by a robust (Tukey) LM to all Canny edge pixels near the projected model and scored
   on the whole image (oriented dense-edge evidence minus clutter probes) times the segment
   coverage; multi-starts and symmetric alternatives are verified too. When that gives no
   answer (it would be refused), the view-sphere fallback (`_view_scan_candidates`: 2880
   rotations scanned over a few target centres and depths on a coarse level) adds
   candidates to the verified pool. The winner carries a
   confidence (score and margin over the best different answer), the 6x6 covariance of the
   dense fit and the ranked alternatives (flips flagged).
7. NoPoseFound when the image is blank, saturated or noise, the target runs out of the frame,
   there are too few segments/groups, no candidate survives, or the winner is not credible
   (score, verification or confidence below the thresholds; with `n_verify = 0` the paper's
   thresholds on reprojection error, inlier fraction, coverage, F1).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..camera import Camera, line_pose_jacobian, project_ideal
from ..errors import InputError, NoPoseFound
from ..models import Wireframe, visible_segments
from ..rotations import dcm_from_quat, quat_from_dcm, rot_exp
from .edges import (
    REF_DIAG_PX,
    EdgeParams,
    ImageSizeError,
    Segments,
    check_image_size,
    detect_segments,
    load_image,
)
from .groups import (
    GROUP_KINDS,
    ImageGroupParams,
    ModelGroupParams,
    image_groups,
    model_features,
    orderings,
)
from .silhouette import bright_region, dark_where_lit, unexplained_bright
from .verify import (
    EdgeEvidence,
    VerifyParams,
    build_evidence,
    discriminative_scores,
    refine_dense,
    verification_score,
)

__all__ = [
    "ImageSizeError",
    "InitParams",
    "PoseCandidate",
    "PoseEstimate",
    "initialize_pose",
]


@dataclass(frozen=True)
class InitParams:
    """Parameters of `initialize_pose` (pixel values at the 752x580 reference diagonal; they
    scale with the image diagonal).

    range_m: range prior (m) of the target centre (z in the camera frame), widened by
        `range_slack` (fraction) on both sides.
    kinds: feature-group kinds that form hypotheses.
    max_hypotheses: cap on PnP solves (the largest image groups are kept first).
    n_prescreen: best solutions of the chamfer ranking re-scored with a light coverage term.
    n_coverage: best of those re-scored with the full coverage term (texture-aware).
    n_refine: solutions refined (the paper refines five; 8 here, see docs).
    n_model_samples: sample points on the model edges for scoring.
    dt_bins: orientation bins of the oriented distance transform.
    tau_px / tau_fraction: truncation of the chamfer distance (max of px and ROI fraction).
    inlier_px: a model sample is explained by the image within this distance.
    gates_px / gate_fraction: association gates of the successive refinement passes (the first
        is max(gate_px, gate_fraction * ROI diagonal)).
    inner_iterations: Gauss-Newton steps per refinement pass.
    huber_px: Huber threshold of the refinement.
    max_reprojection_error_px, min_inlier_fraction, min_coverage, min_score: trust thresholds.
    min_segments: fewer detected segments -> NoPoseFound.
    max_outside_fraction: more of the model outside the frame -> NoPoseFound.
    blank_std / saturated_fraction / noise_occupancy / max_border_contact: image checks.
    antenna_weight: weight of thin parts (antennae) per metre in the final score: they are
        what breaks the near-symmetry of the body and panel.
    outside_penalty: weight, in the coverage, of detected segments outside the projected target
        that the pose leaves unexplained (1 = plain coverage).
    coverage_beta: the score is the F-beta of inlier fraction and coverage (beta > 1 favours
        explaining the detected edges over seeing every model edge).
    clutter_coverage_beta: the beta used instead of `coverage_beta` when the frame is cluttered
        (`Segments.stats["clutter"]`: the Earth, clouds) and > 0: there the target's dark parts
        vanish against the dark ocean, so missing model edges say little, while the detected
        straight edges near the target are (after the straight-line ROI) mostly the target's.
    region_weight: the final score is multiplied by (1 - region_weight * H), H the intensity
        inhomogeneity of the projected faces and of a background band (0 = off).
    compact_roi_fraction: an ROI up to this fraction of the image is taken to isolate the target:
        all its detected segments count in the coverage; otherwise (clutter, the Earth) only the
        segments near each pose's projection do.
    n_alternatives: the best refined candidates whose symmetric alternatives (model symmetries,
        weak-perspective mirror flips) are refined and scored too.

    Whole-image verification (`verify`, docs/pose_init.md):
    verify: VerifyParams of the dense edge evidence and the robust dense fit.
    n_verify: refined candidates fitted densely and verified (0 = the paper's segment score).
    n_perturb / perturb_deg / perturb_below: multi-start of the best few by +-perturb_deg about
        the two out-of-plane camera axes, only when the best score is below perturb_below.
    coverage_exponent: ranking score = verification * coverage ** coverage_exponent.
    verify_max_scale: larger images are verified on a crop resampled to this scale (coarse
        level); polish_search_px: search ranges of the winner's full-resolution polish.
    View-sphere fallback (`_view_scan_candidates`; n_view_refine = 0: off), run when the
    verified candidates give no answer (it would be refused) or the best scores below
    view_fallback_below:
    view_sphere: (boresights, rolls) of the rotation grid.
    view_scan_samples / view_scan_tau_px: model samples and chamfer truncation of the coarse
        scan over target centres and depths.
    view_depth_factors: depths tried, as factors of the depth at which each template's box
        fits the detected segments' box (the lit part of the target may be smaller).
    view_scan_from_candidates / view_candidate_depth_factors: the projected centroids of that
        many best candidates are scan centres too, at these factors of their depth.
    view_scan_keep: best scan poses (spread evenly over the centres and depths) re-ranked with
        the segment coverage (two-sided);
    n_view_refine: distinct poses of that ranking refined (local chamfer descent) and verified;
    view_symmetric: their symmetric alternatives (model symmetries, mirror flip) too.
    view_min_margin: a new answer that the fallback brings must not trail any other candidate
        that is a different answer on the edges where they differ: its margin over each is at
        least this (`_fallback_accepted`; -1: no such test).
    n_alternatives_out: distinct alternatives reported with the answer.
    dim_sigma / dim_min_pixels: a dim target (that many pixels dim_sigma noise sigmas above the
        median, compactly) makes a low-contrast frame not "blank".
    min_score_final / min_verification / min_confidence: the answer is refused below any of
        them; confidence_coefficients: (b0, b1, b2[, b3]) of `confidence`.
    n_pairwise / pairwise_within / pairwise_margin / pairwise_min_px: the winner is compared
        with up to n_pairwise distinct alternatives scoring >= pairwise_within of its score on
        the edges where the two differ (`_discriminative_margin`, >= pairwise_min_px of such
        edges together); the one furthest ahead there, by more than pairwise_margin, takes its
        place (n_pairwise = 0: off).
    dark_background / max_unexplained_bright / silhouette_grow_px: the caller knows that
        nothing but the target is bright in the frame (space behind it: no Earth or Moon in
        view; in the image loop the servicer's orbit and attitude say so). Then a verified
        candidate whose silhouette (dilated by silhouette_grow_px) leaves more than
        max_unexplained_bright of the image's bright pixels outside it may not win
        (`vision.silhouette`); with none left the answer is "no pose". Off by default: with
        the Earth in view every pose leaves the Earth unexplained, and a comparison between
        poses favours the larger silhouettes (tried: it turned a refusal into a wrong answer).
    sun_c / max_dark_where_lit: the Sun direction in camera axes when known (the image loop:
        the servicer's attitude and the ephemeris); a verified candidate that shows sunlit
        faces (not of a dark material) where the image is dark, over more than
        max_dark_where_lit of their area, may not win either (`vision.silhouette`).
    """

    edges: EdgeParams = EdgeParams()
    image_groups: ImageGroupParams = ImageGroupParams()
    model_groups: ModelGroupParams = ModelGroupParams()
    range_m: tuple[float, float] = (3.0, 30.0)
    range_slack: float = 0.25
    kinds: tuple[str, ...] = GROUP_KINDS
    max_hypotheses: int = 5000
    n_prescreen: int = 800
    n_coverage: int = 80
    n_refine: int = 8
    n_model_samples: int = 240
    dt_bins: int = 12
    tau_px: float = 6.0
    tau_fraction: float = 0.02
    inlier_px: float = 2.5
    gates_px: tuple[float, ...] = (12.0, 7.0, 4.0, 3.0)
    gate_fraction: float = 0.04
    inner_iterations: int = 4
    huber_px: float = 1.5
    max_reprojection_error_px: float = 2.5
    min_inlier_fraction: float = 0.3
    min_coverage: float = 0.3
    min_score: float = 0.55
    min_segments: int = 4
    max_outside_fraction: float = 0.35
    blank_std: float = 2.0
    saturated_fraction: float = 0.5
    noise_occupancy: float = 0.6
    antenna_weight: float = 1.0
    outside_penalty: float = 2.0
    coverage_beta: float = 1.0
    clutter_coverage_beta: float = 2.0
    compact_roi_fraction: float = 0.3
    region_weight: float = 0.0
    region_in_ranking: bool = False
    n_alternatives: int = 2
    max_border_contact: float = 0.5
    verify: VerifyParams = VerifyParams()
    n_verify: int = 8
    n_perturb: int = 2
    perturb_below: float = 0.55
    perturb_deg: float = 15.0
    coverage_exponent: float = 1.0
    min_verification: float = 0.3
    verify_max_scale: float = 1.0
    polish_search_px: tuple[float, ...] = (3.0, 2.0)
    view_sphere: tuple[int, int] = (160, 18)
    view_depth_factors: tuple[float, ...] = (0.6, 0.8, 1.0)
    view_scan_samples: int = 80
    view_scan_tau_px: float = 8.0
    view_scan_from_candidates: int = 3
    view_candidate_depth_factors: tuple[float, ...] = (0.85, 1.0, 1.15)
    view_scan_keep: int = 300
    view_symmetric: bool = True
    view_min_margin: float = 0.0
    n_view_refine: int = 6
    view_fallback_below: float = 0.0
    n_alternatives_out: int = 8
    dim_sigma: float = 8.0
    dim_min_pixels: float = 40.0
    min_score_final: float = 0.3
    min_confidence: float = 0.7
    confidence_coefficients: tuple[float, ...] = (-7.25, 7.88, 27.22, 4.54)
    n_pairwise: int = 3
    pairwise_within: float = 0.8
    pairwise_margin: float = 0.2
    pairwise_min_px: float = 60.0
    dark_background: bool = False
    max_unexplained_bright: float = 0.25
    silhouette_grow_px: float = 8.0
    sun_c: tuple | None = None
    max_dark_where_lit: float = 0.6

    def __post_init__(self):
        lo, hi = self.range_m
        if not (0 < lo < hi and np.isfinite(hi)):
            raise InputError(f"InitParams.range_m must be 0 < min < max, got {self.range_m}")
        if self.sun_c is not None:
            sun = np.asarray(self.sun_c, float)
            if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) < 1e-9:
                raise InputError(
                    f"InitParams.sun_c must be a finite non-zero 3-vector, got {self.sun_c}"
                )
        for k in self.kinds:
            if k not in GROUP_KINDS:
                raise InputError(f"InitParams.kinds: unknown kind {k!r}, use {GROUP_KINDS}")
        if self.n_refine < 1 or self.max_hypotheses < 1 or self.dt_bins < 4:
            raise InputError("InitParams: n_refine, max_hypotheses >= 1 and dt_bins >= 4")


@dataclass(frozen=True)
class PoseCandidate:
    """One scored pose: x_c = R_c_t x_t + t_c.

    reprojection_error_px: RMS distance (ideal px) of the matched visible model edge samples to
    their detected lines; inlier_fraction: fraction of the visible model edge length explained
    by detected segments; coverage: fraction of the detected segment length explained by the
    model; score: F1 of the two times (1 - region_weight * region_inhomogeneity) (0..1, higher
    is better); kind: group kind of the hypothesis; cheap_score: its chamfer cost before
    refinement; outside_fraction: model vertices projecting outside the image;
    region_inhomogeneity: see `InitParams.region_weight`; fit_score: the F1 alone (the trust
    threshold `InitParams.min_score` applies to it); unexplained_bright: fraction of the bright
    image pixels outside its silhouette, dark_where_lit: fraction of its sunlit faces' area
    where the image is dark (`vision.silhouette`; NaN: not computed); silhouette_ok: False
    when either is too much for the pose to be right (it may not win).
    """

    q_c_t: np.ndarray
    t_c: np.ndarray
    reprojection_error_px: float
    inlier_fraction: float
    coverage: float
    score: float
    kind: str
    cheap_score: float = float("nan")
    outside_fraction: float = 0.0
    region_inhomogeneity: float = float("nan")
    fit_score: float = float("nan")
    verification: float = float("nan")
    verification_parts: dict = field(default_factory=dict, compare=False)
    dense_rms_px: float = float("nan")
    covariance: np.ndarray | None = field(default=None, compare=False, repr=False)
    source: str = ""
    unexplained_bright: float = float("nan")
    dark_where_lit: float = float("nan")
    silhouette_ok: bool = True

    @property
    def R_c_t(self) -> np.ndarray:
        return dcm_from_quat(self.q_c_t)


COVARIANCE_CONVENTION = (
    "6x6, state [dt_c (m), dw (rad)], both in camera axes: t_true = t_c + dt_c and "
    "R_true = exp([dw]x) R_c_t (left perturbation about the camera axes, the order and axes of "
    "navigation.mekf.pose_covariance_camera; the MEKF's body-frame error is a = R_c_t^T dw), from "
    "the final robust dense-edge fit (Gauss-Newton information, inflated for correlated samples)"
)


def alternative_dict(c: PoseCandidate, est=None) -> dict:
    """A ranked alternative of the pose file: pose, scores, and how it differs from the answer."""
    d = {
        "q_c_t": [float(x) for x in c.q_c_t],
        "t_c_m": [float(x) for x in c.t_c],
        "score": float(c.score),
        "verification_score": float(c.verification),
        "coverage": float(c.coverage),
        "source": c.source,
        "kind": c.kind,
        "unexplained_bright": float(c.unexplained_bright),
        "dark_where_lit": float(c.dark_where_lit),
    }
    if est is not None:
        a, dt = _pose_distance(est.R_c_t, est.t_c, c.R_c_t, c.t_c)
        d["rotation_from_answer_deg"] = float(np.rad2deg(a))
        d["translation_from_answer_fraction"] = float(dt)
        d["flip"] = bool(np.rad2deg(a) > 120.0)
    return d


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """Result of `initialize_pose`.

    q_c_t, t_c: the pose (x_c = R_c_t x_t + t_c); reprojection_error_px, score: of the winner
    (see PoseCandidate); hypotheses_tried: PnP solves; runtime_s: wall clock; runner_up: the best
    distinct other refined candidate (or None); candidates: all refined candidates, best first;
    timings: seconds spent in image_processing (edges + groups), hypotheses (PnP + cheap
    scoring) and refinement (+ final scoring); segments: the detections (overlays/debugging);
    group_counts: image groups per kind.
    """

    q_c_t: np.ndarray
    t_c: np.ndarray
    reprojection_error_px: float
    score: float
    hypotheses_tried: int
    runtime_s: float
    runner_up: PoseCandidate | None
    candidates: tuple
    timings: dict
    inlier_fraction: float = float("nan")
    coverage: float = float("nan")
    segments: Segments | None = field(default=None, repr=False)
    group_counts: dict = field(default_factory=dict)
    confidence: float = float("nan")
    verification: float = float("nan")
    dense_rms_px: float = float("nan")
    covariance: np.ndarray | None = field(default=None, repr=False)
    alternatives: tuple = ()

    @property
    def R_c_t(self) -> np.ndarray:
        return dcm_from_quat(self.q_c_t)

    def to_dict(self) -> dict:
        """Pose-file dictionary (docs/conventions.md): the pose, its confidence and 6x6
        covariance (COVARIANCE_CONVENTION) and the ranked alternatives."""
        cov = None if self.covariance is None else np.asarray(self.covariance).tolist()
        return {
            "confidence": float(self.confidence),
            "verification_score": float(self.verification),
            "dense_fit_rms_px": float(self.dense_rms_px),
            "covariance": cov,
            "covariance_convention": COVARIANCE_CONVENTION,
            "alternatives": [alternative_dict(c, self) for c in self.alternatives],
            "q_c_t": [float(x) for x in self.q_c_t],
            "t_c_m": [float(x) for x in self.t_c],
            "reprojection_error_px": float(self.reprojection_error_px),
            "score": float(self.score),
            "inlier_fraction": float(self.inlier_fraction),
            "coverage": float(self.coverage),
            "hypotheses_tried": int(self.hypotheses_tried),
            "runtime_s": float(self.runtime_s),
            "timings_s": {k: float(v) for k, v in self.timings.items()},
        }


# ---------------------------------------------------------------------------------------------
# model sampling and cheap visibility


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


def _dt_lookup(img: _ImageData, uv: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Truncated oriented chamfer distances at pixels uv (..., 2) with orientation bins b (...)."""
    u = np.rint(uv[..., 0]).astype(np.int64) - img.crop[0]
    v = np.rint(uv[..., 1]).astype(np.int64) - img.crop[1]
    nb, ch, cw = img.dt.shape
    inside = (u >= 0) & (u < cw) & (v >= 0) & (v < ch)
    # one flat gather with clipped indices (faster than boolean-mask fancy indexing)
    flat = (np.clip(b, 0, nb - 1) * ch + np.clip(v, 0, ch - 1)) * cw + np.clip(u, 0, cw - 1)
    val = np.where(inside, img.dt.reshape(-1).take(flat), np.float32(img.tau))
    return np.minimum(val, img.tau)


def _silhouette_offsets(E1, E2, radius, fx, min_px: float = 1.5):
    """Camera-frame offsets (..., E, 3) from a thick edge's axis to its silhouette lines: radius
    along axis x view ray; zero where the half-width is under `min_px` pixels."""
    axis = E2 - E1
    mid = 0.5 * (E1 + E2)
    o = np.cross(axis, mid)
    o /= np.maximum(np.linalg.norm(o, axis=-1, keepdims=True), 1e-12)
    half_px = radius * fx / np.maximum(mid[..., 2], 1e-9)
    r = np.where(half_px >= min_px, radius, 0.0)
    return o * r[..., None]


def _cheap_scores(ms: _ModelSamples, img: _ImageData, R: np.ndarray, t: np.ndarray, chunk=1500):
    """Chamfer cost in [0, 1] (0 = every visible sample on a detected edge) for H poses."""
    H = len(R)
    out = np.ones(H)
    for a in range(0, H, chunk):
        Rc, tc = R[a : a + chunk], t[a : a + chunk]
        vis = _edge_visible(ms, Rc, tc)  # (h, E)
        RT = np.swapaxes(Rc, 1, 2)
        Xc = np.matmul(ms.X[None], RT) + tc[:, None, :]
        E1 = np.matmul(ms.e1[None], RT) + tc[:, None, :]
        E2 = np.matmul(ms.e2[None], RT) + tc[:, None, :]
        thick = ms.sign != 0
        if thick.any():
            off = _silhouette_offsets(E1, E2, ms.radius, img.K[0, 0])  # (h, E, 3)
            et = ms.edge[thick]
            Xc[:, thick] += ms.sign[thick][None, :, None] * off[:, et]
        uv = project_ideal(img.K, Xc)
        e1 = project_ideal(img.K, E1)
        e2 = project_ideal(img.K, E2)
        de = e2 - e1
        eb = _angle_bin(de[..., 0], de[..., 1], img.bins)  # (h, E)
        b = np.take_along_axis(eb, np.broadcast_to(ms.edge, (len(Rc), len(ms.edge))), axis=1)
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
        RT = np.swapaxes(Rc, 1, 2)
        e1 = project_ideal(img.K, np.matmul(ms.e1[None], RT) + tc[:, None, :])  # (h, E, 2)
        e2 = project_ideal(img.K, np.matmul(ms.e2[None], RT) + tc[:, None, :])
        d = e2 - e1
        L2 = np.maximum((d**2).sum(-1), 1e-12)  # (h, E)
        rel = pts[None, :, None, :] - e1[:, None, :, :]  # (h, M, E, 2)
        sp = np.clip((rel * d[:, None]).sum(-1) / L2[:, None], 0.0, 1.0)
        dist2 = ((rel - sp[..., None] * d[:, None]) ** 2).sum(-1)  # (h, M, E)
        dist2 = np.where(vis[:, None, :], dist2, np.inf)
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
    d = s2 - s1
    L2 = np.maximum((d**2).sum(-1), 1e-12)
    rel = pts[:, None, :] - s1[None, :, :]
    s = np.clip((rel * d[None]).sum(-1) / L2[None], -ext, 1.0 + ext)
    closest = s1[None] + s[..., None] * d[None]
    dist = np.linalg.norm(pts[:, None, :] - closest, axis=-1)
    cosang = np.abs((pdir[:, None, :] * d[None]).sum(-1)) / np.sqrt(L2)[None]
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


def _solve_hypotheses(img_pts_n, mod_pts, planar):
    """PnP for each hypothesis: image points (H, k, 2) normalised, model points (H, k, 3).
    Returns (R (S,3,3), t (S,3), hypothesis index (S,)) of all solutions."""
    K1 = np.eye(3)
    rvs, ts, src = [], [], []
    for h in range(len(img_pts_n)):
        X = mod_pts[h]
        x = img_pts_n[h]
        try:
            if planar[h] and len(X) >= 4:
                n, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, x, K1, None, flags=cv2.SOLVEPNP_IPPE)
            else:
                flag = cv2.SOLVEPNP_EPNP if len(X) >= 5 else cv2.SOLVEPNP_SQPNP
                ok, rv, tv = cv2.solvePnP(X, x, K1, None, flags=flag)
                n, rvecs, tvecs = (1, [rv], [tv]) if ok else (0, [], [])
        except cv2.error:
            continue
        for k in range(n):
            rvs.append(np.ravel(rvecs[k]))
            ts.append(tvecs[k].ravel())
            src.append(h)
    if not rvs:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0, int)
    return rot_exp(np.array(rvs, dtype=float)), np.array(ts), np.array(src)


def _generate(img_groups, feats, img: _ImageData, params: InitParams, fx: float):
    """Image/model group pairings that pass the size test: lists of (image pts, model pts,
    planar, kind) arrays."""
    zlo = params.range_m[0] * (1.0 - params.range_slack)
    zhi = params.range_m[1] * (1.0 + params.range_slack)
    blocks = []
    for kind in params.kinds:
        gi = img_groups.sets.get(kind)
        gm = feats.groups.sets.get(kind)
        if gi is None or gm is None or len(gi) == 0 or len(gm) == 0:
            continue
        d = gi.extent[:, None]  # px
        D = gm.extent[None, :]  # m
        E2 = gm.extent2[None, :]
        z_max_possible = fx * D / np.maximum(d, 1e-9) + 0.5 * D  # larger image group impossible
        z_min_needed = 0.5 * fx * E2 / np.maximum(d, 1e-9) - 0.5 * D
        ok = (z_max_possible >= zlo) & (z_min_needed <= zhi)
        ii, mm = np.nonzero(ok)
        perms = orderings(kind)
        if len(ii) == 0:
            continue
        P = len(perms)
        ii_r = np.repeat(ii, P)
        mm_r = np.repeat(mm, P)
        pp = np.tile(np.arange(P), len(ii))
        ipts = gi.points[ii_r[:, None], perms[pp]]  # (H, k, 2)
        mpts = gm.points[mm_r]
        # priority: longer image groups first
        pri = gi.extent[ii_r]
        blocks.append((kind, ipts, mpts, gm.planar[mm_r], pri))
    return blocks


# ---------------------------------------------------------------------------------------------
# view-sphere hypotheses

_VIEW_ROTATIONS: dict = {}


def view_sphere_rotations(n_views: int, n_roll: int) -> np.ndarray:
    """(n_views * n_roll, 3, 3) rotations R_c_t: camera boresights from a Fibonacci sphere of
    `n_views` directions around the target, each with `n_roll` rotations about the boresight
    (deterministic, cached)."""
    key = (int(n_views), int(n_roll))
    hit = _VIEW_ROTATIONS.get(key)
    if hit is not None:
        return hit
    k = np.arange(n_views) + 0.5
    z = 1.0 - 2.0 * k / n_views
    phi = np.pi * (1.0 + np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    d = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])  # target -> camera, target frame
    out = []
    for dv in d:
        zc = -dv
        a = np.array([1.0, 0.0, 0.0]) if abs(zc[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        xc = np.cross(a, zc)
        xc /= np.linalg.norm(xc)
        yc = np.cross(zc, xc)
        for g in np.arange(n_roll) * (2.0 * np.pi / n_roll):
            cg, sg = np.cos(g), np.sin(g)
            out.append(np.stack([cg * xc + sg * yc, -sg * xc + cg * yc, zc]))
    rot = np.array(out)
    _VIEW_ROTATIONS[key] = rot
    return rot


def _local_chamfer_search(ms, imd, centroid, R, t, step_deg: float, levels: int):
    """Coarse-to-fine descent of the oriented chamfer cost around one pose: at each level the
    best of 27 rotations (+-step about each camera axis, about the model centroid) x 3 depths x
    9 image-plane shifts, then the step halves."""
    grid = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(3, -1).T
    shifts = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(2, -1).T
    step = np.deg2rad(step_deg)
    for _ in range(levels):
        c = R @ centroid + t
        dR = rot_exp(grid * step)  # (27, 3, 3)
        Rc = dR @ R  # (27, 3, 3)
        size = float(np.linalg.norm(c)) * step  # metres per step at the target
        cands_R, cands_t = [], []
        for fz in (1.0 - 0.5 * step, 1.0, 1.0 + 0.5 * step):
            for sh in shifts:
                cc = c * fz + np.array([sh[0] * 0.3 * size, sh[1] * 0.3 * size, 0.0])
                cands_R.append(Rc)
                cands_t.append(cc[None, :] - Rc @ centroid)
        Ra = np.concatenate(cands_R)
        ta = np.concatenate(cands_t)
        cost = _cheap_scores(ms, imd, Ra, ta)
        k = int(np.argmin(cost))
        R, t = Ra[k], ta[k]
        step *= 0.5
    return R, t, float(cost[k])


# ---------------------------------------------------------------------------------------------
# refinement


def _visible_samples(model, R, t, camera, spacing_px, antenna_weight: float = 1.0):
    """Visible model edge samples for pose (R, t): target-frame points (P,3), edge directions in
    the target frame (P,3) and weights (P,) (metres of edge, times `antenna_weight` on thin
    parts), plus the visible lines (camera frame end-points)."""
    vis = visible_segments(model, R, t, camera)
    if len(vis) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), vis
    q1, q2 = vis.p1_c, vis.p2_c
    rad = np.asarray(model.edge_radius, float)[vis.edge_index]
    thick = rad > 0
    cw = np.ones(len(q1))
    if thick.any():
        off = _silhouette_offsets(q1[thick], q2[thick], rad[thick], camera.fx)
        q1 = np.vstack([q1[~thick], q1[thick] + off, q1[thick] - off])
        q2 = np.vstack([q2[~thick], q2[thick] + off, q2[thick] - off])
        nt = int(thick.sum())
        cw = np.concatenate([np.ones(len(thick) - nt), np.full(2 * nt, antenna_weight)])
    p1 = (q1 - t) @ R  # back to the target frame: R^T (x - t)
    p2 = (q2 - t) @ R
    lpx = np.linalg.norm(project_ideal(camera.K, q2) - project_ideal(camera.K, q1), axis=1)
    k = np.clip(np.ceil(lpx / spacing_px).astype(int), 2, 80)
    e = np.repeat(np.arange(len(q1)), k)
    start = np.concatenate([[0], np.cumsum(k)[:-1]])
    s = (np.arange(e.size) - start[e] + 0.5) / k[e]
    X = p1[e] + s[:, None] * (p2 - p1)[e]
    dvec = p2 - p1
    L = np.linalg.norm(dvec, axis=1)
    dirs = (dvec / np.maximum(L, 1e-12)[:, None])[e]
    return X, dirs, (L / k * cw)[e], (q1, q2)


def _associate(uv, pdir, img: _ImageData, gate):
    """Nearest compatible detected segment (index or -1) per projected sample."""
    if len(img.seg) == 0 or len(uv) == 0:
        return np.full(len(uv), -1), np.full(len(uv), np.inf)
    ext = 0.1
    dist, cosang = _segments_2d_distance(uv, pdir, img.seg[:, :2], img.seg[:, 2:], ext=ext)
    dist = np.where(cosang > _COS_ORIENT, dist, np.inf)
    j = np.argmin(dist, axis=1)
    dmin = dist[np.arange(len(uv)), j]
    return np.where(dmin < gate, j, -1), dmin


def _refine(model, camera, img: _ImageData, R, t, params: InitParams):
    """Gauss-Newton / LM on point-to-line distances with re-association (shrinking gates)."""
    s = img.scale
    roi_diag = float(np.hypot(img.roi[2] - img.roi[0], img.roi[3] - img.roi[1]))
    gates = [max(params.gates_px[0] * s, params.gate_fraction * roi_diag)]
    gates += [g * s for g in params.gates_px[1:]]
    K = img.K
    huber = params.huber_px * s
    last = None
    for gate in gates:
        X, dirs, wlen, _ = _visible_samples(model, R, t, camera, 3.0 * s)
        if len(X) < 6:
            break
        Xc = X @ R.T + t
        if np.any(Xc[:, 2] <= 1e-3):
            break
        uv = project_ideal(K, Xc)
        uv2 = project_ideal(K, Xc + 1e-3 * (dirs @ R.T))
        pdir = uv2 - uv
        pdir /= np.maximum(np.linalg.norm(pdir, axis=1), 1e-12)[:, None]
        j, _ = _associate(uv, pdir, img, gate)
        m = j >= 0
        if m.sum() < 6:
            break
        Xm, jm, wm = X[m], j[m], wlen[m] / max(wlen[m].mean(), 1e-12)
        nrm = img.normals[jm]
        a = img.seg[jm, :2]
        lam = 1e-3
        for _ in range(params.inner_iterations):
            Xc = Xm @ R.T + t
            if np.any(Xc[:, 2] <= 1e-3):
                break
            uv = project_ideal(K, Xc)
            r = np.sum(nrm * (uv - a), axis=1)
            ar = np.abs(r)
            wh = wm * np.where(ar <= huber, 1.0, huber / np.maximum(ar, 1e-12))
            wh = np.where(ar < 2.0 * gate, wh, 0.0)
            J = line_pose_jacobian(K, Xc, t, nrm)  # (P, 6) d r / d[dt, dw]
            A = J.T @ (J * wh[:, None])
            g = J.T @ (wh * r)
            A += lam * np.diag(np.diag(A) + 1e-9)
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                break
            R = rot_exp(delta[3:]) @ R
            t = t + delta[:3]
            if np.linalg.norm(delta[3:]) < 1e-7 and np.linalg.norm(delta[:3]) < 1e-7 * max(t[2], 1):
                break
        last = gate
    return R, t, last


def score_pose(
    model, camera, img: _ImageData, R, t, params: InitParams, kind: str = "", cheap=np.nan
):
    """Full score of one pose (hidden-line removal): a PoseCandidate."""
    s = img.scale
    X, dirs, wlen, vis = _visible_samples(model, R, t, camera, 2.0 * s, params.antenna_weight)
    q = quat_from_dcm(R)
    if len(X) == 0 or np.any(X @ R.T[:, 2] + t[2] <= 1e-3):
        return PoseCandidate(q, t.copy(), np.inf, 0.0, 0.0, 0.0, kind, cheap, 1.0)
    Xc = X @ R.T + t
    uv = project_ideal(img.K, Xc)
    uv2 = project_ideal(img.K, Xc + 1e-3 * (dirs @ R.T))
    pdir = uv2 - uv
    pdir /= np.maximum(np.linalg.norm(pdir, axis=1), 1e-12)[:, None]
    b = _angle_bin(pdir[:, 0], pdir[:, 1], img.bins)
    d = _dt_lookup(img, uv, b)
    inl = d < params.inlier_px * s
    inlier_fraction = float((wlen * inl).sum() / max(wlen.sum(), 1e-12))
    j, dmin = _associate(uv, pdir, img, params.inlier_px * s)
    m = j >= 0
    if m.any():
        r = np.sum(img.normals[j[m]] * (uv[m] - img.seg[j[m], :2]), axis=1)
        rpe = float(np.sqrt(np.average(r**2, weights=wlen[m])))
    else:
        rpe = np.inf
    # coverage: detected segments explained by the visible model segments
    p1 = project_ideal(img.K, vis[0])
    p2 = project_ideal(img.K, vis[1])
    tol_cov = params.inlier_px * s * 1.2
    interior = _interior_mask(model, img.K, R, t, img, 2.0 * tol_cov)
    cov = _coverage(img, p1, p2, tol_cov, interior, params.outside_penalty)
    fit = float(_f_beta(inlier_fraction, cov, img.beta))
    region = float("nan")
    score = fit
    if params.region_weight > 0:
        region = _region_inhomogeneity(model, img, R, t, 4.0 * s)
        score = float(fit * (1.0 - params.region_weight * region))
    # fraction of the model outside the frame (all edges, not only visible ones)
    allp = project_ideal(img.K, np.asarray(model.vertices) @ R.T + t)
    outside = float(
        np.mean(
            (allp[:, 0] < 0)
            | (allp[:, 0] > img.width - 1)
            | (allp[:, 1] < 0)
            | (allp[:, 1] > img.height - 1)
        )
    )
    return PoseCandidate(
        q, t.copy(), rpe, inlier_fraction, cov, score, kind, float(cheap), outside, region, fit
    )


def _f_beta(precision, recall, beta: float):
    """F-beta of the model-edge inlier fraction ("precision") and the image-edge coverage
    ("recall"); beta > 1 weights the coverage more: many model edges are legitimately invisible
    (unlit faces, a dark solar panel against space), unexplained image edges are not."""
    b2 = beta * beta
    return (1 + b2) * precision * recall / np.maximum(b2 * precision + recall, 1e-12)


def _pose_distance(R1, t1, R2, t2):
    c = (np.trace(R1 @ R2.T) - 1.0) / 2.0
    ang = float(np.arccos(np.clip(c, -1.0, 1.0)))
    return ang, float(np.linalg.norm(t1 - t2) / max(np.linalg.norm(t1), 1e-9))


# ---------------------------------------------------------------------------------------------
# public entry point


def _dim_target_present(img: np.ndarray, params: InitParams) -> bool:
    """A dim (back-lit, far, short exposure) target in an otherwise dark frame: enough pixels
    stand `dim_sigma` noise sigmas (MAD of the frame) above the median, in a compact region
    (the global intensity spread of such a frame is tiny, yet the target is there)."""
    sub = img[::2, ::2]
    med = float(np.median(sub))
    sig = max(1.4826 * float(np.median(np.abs(sub - med))), 0.5)
    bright = img > med + params.dim_sigma * sig
    n = int(np.count_nonzero(bright))
    scale2 = img.size / (752.0 * 580.0)
    if n < params.dim_min_pixels * scale2:
        return False
    vv, uu = np.nonzero(bright)
    box = (np.percentile(uu, 95) - np.percentile(uu, 5) + 1) * (
        np.percentile(vv, 95) - np.percentile(vv, 5) + 1
    )
    return bool(box < 0.25 * img.size)


def _check_image(img: np.ndarray, segments: Segments, params: InitParams):
    st = segments.stats
    if st["saturated_fraction"] > params.saturated_fraction:
        raise NoPoseFound(
            f"saturated image: {100 * st['saturated_fraction']:.0f}% of the pixels at >= 250"
        )
    if st["gradient_max"] < 4.0 or (
        st["intensity_std"] < params.blank_std and not _dim_target_present(img, params)
    ):
        raise NoPoseFound(
            f"blank image: intensity std {st['intensity_std']:.2f}, max gradient "
            f"{st['gradient_max']:.1f} (no target visible)"
        )
    if st.get("occupancy_high", 0.0) > params.noise_occupancy:
        raise NoPoseFound(
            f"no compact target: strong gradients spread over {100 * st['occupancy_high']:.0f}% "
            "of the image (noise or texture everywhere)"
        )
    if st.get("border_contact", 0.0) > params.max_border_contact:
        raise NoPoseFound(
            f"target extends beyond the frame: the region of interest runs along the image border "
            f"over {100 * st['border_contact']:.0f}% of its perimeter"
        )
    if len(segments) < params.min_segments:
        raise NoPoseFound(
            f"too few line segments: {len(segments)} detected (need {params.min_segments})"
        )


@dataclass
class _Search:
    """Intermediate results of one search (exposed for diagnostics and tests)."""

    segments: Segments
    groups: object
    image: _ImageData
    R: np.ndarray  # (H, 3, 3) admissible hypothesis poses
    t: np.ndarray  # (H, 3)
    kind: list  # (H,) group kind
    cheap: np.ndarray  # (H,) chamfer cost (lower is better)
    top: np.ndarray  # indices re-scored with coverage
    combined: np.ndarray  # their combined cheap score (higher is better)
    chosen: list  # indices refined
    candidates: list  # refined PoseCandidates (best first)
    hypotheses_tried: int
    timings: dict
    evidence: EdgeEvidence | None = None  # dense edge evidence of the verification


def _search(img: np.ndarray, camera: Camera, model: Wireframe, params: InitParams) -> _Search:
    t_start = time.perf_counter()
    h, w = img.shape
    scale = float(np.hypot(w, h)) / REF_DIAG_PX

    # ---- 1. image processing
    segments = detect_segments(img, camera, params.edges)
    _check_image(img, segments, params)
    groups, _ = image_groups(segments, params.image_groups, scale)
    feats = model_features(model, params.model_groups)
    imd = _image_data(segments, camera, params, scale)
    t_img = time.perf_counter()

    # ---- 2. hypotheses
    blocks = _generate(groups, feats, imd, params, camera.fx)
    if not blocks:
        raise NoPoseFound(
            f"no feature-group hypotheses: image groups {groups.counts()} "
            f"(segments: {len(segments)})"
        )
    pri = np.concatenate([b[4] for b in blocks])
    n_total = len(pri)
    order = np.argsort(-pri, kind="stable")[: params.max_hypotheses]
    offs = np.concatenate([[0], np.cumsum([len(b[1]) for b in blocks])])
    Kinv = np.linalg.inv(camera.K)
    Rs, ts, hk = [], [], []
    for bi, (_kind, ipts, mpts, planar, _pri) in enumerate(blocks):
        sel = order[(order >= offs[bi]) & (order < offs[bi + 1])] - offs[bi]
        if len(sel) == 0:
            continue
        xn = np.einsum("ij,hkj->hki", Kinv[:2, :2], ipts[sel]) + Kinv[:2, 2]
        R, t, _ = _solve_hypotheses(
            np.ascontiguousarray(xn), np.ascontiguousarray(mpts[sel]), planar[sel]
        )
        Rs.append(R)
        ts.append(t)
        hk.append(np.full(len(R), bi))
    R = np.concatenate(Rs)
    t = np.concatenate(ts)
    kind_of = np.concatenate(hk)
    tried = int(min(n_total, params.max_hypotheses))
    # admissibility: range prior, model centre inside the (padded) ROI
    zlo = params.range_m[0] * (1.0 - params.range_slack)
    zhi = params.range_m[1] * (1.0 + params.range_slack)
    ok = (t[:, 2] > zlo) & (t[:, 2] < zhi)
    c_uv = project_ideal(camera.K, np.einsum("hij,j->hi", R, feats.centroid_m) + t)
    u0, v0, u1, v1 = segments.roi
    mu, mv = 0.15 * (u1 - u0), 0.15 * (v1 - v0)
    ok &= (c_uv[:, 0] > u0 - mu) & (c_uv[:, 0] < u1 + mu)
    ok &= (c_uv[:, 1] > v0 - mv) & (c_uv[:, 1] < v1 + mv)
    R, t, kind_of = R[ok], t[ok], kind_of[ok]
    if len(R) == 0:
        raise NoPoseFound(
            f"no admissible hypothesis among {tried} (range prior {params.range_m} m, "
            f"ROI {segments.roi})"
        )
    ms = _model_samples(model, params.n_model_samples)
    cheap = _cheap_scores(ms, imd, R, t)
    # stage B: a light, vectorised image->model coverage for the best of the chamfer ranking
    pre = np.argsort(cheap)[: params.n_prescreen]
    cov_lite = _coverage_lite(ms, imd, R[pre], t[pre], params.inlier_px * scale * 1.5)
    fit = 1.0 - cheap[pre]
    f1 = _f_beta(fit, cov_lite, imd.beta)
    # stage C: coverage with the target's interior (texture) left out, for the best of stage B
    top = pre[np.argsort(-f1)[: params.n_coverage]]
    comb = np.empty(len(top))
    tol_cov = params.inlier_px * scale * 1.5
    for n, k in enumerate(top):
        e1, e2 = _culled_projected_edges(ms, camera.K, R[k], t[k])
        interior = _interior_mask(model, camera.K, R[k], t[k], imd, 2.0 * tol_cov)
        cov = _coverage(imd, e1, e2, tol_cov, interior, params.outside_penalty)
        fit = 1.0 - cheap[k]
        comb[n] = _f_beta(fit, cov, imd.beta)
        if params.region_weight > 0 and params.region_in_ranking:
            comb[n] *= 1.0 - params.region_weight * _region_inhomogeneity(
                model, imd, R[k], t[k], 4.0 * scale
            )
    ranked = top[np.argsort(-comb)]
    # non-maximum suppression of near-identical poses
    chosen: list[int] = []
    for k in ranked:
        dists = [_pose_distance(R[k], t[k], R[c], t[c]) for c in chosen]
        if all(a > np.deg2rad(8.0) or d > 0.08 for a, d in dists):
            chosen.append(int(k))
        if len(chosen) >= params.n_refine:
            break
    t_hyp = time.perf_counter()

    # ---- 3. refinement of the best few
    cands = []
    for k in chosen:
        Rr, tr, _ = _refine(model, camera, imd, R[k].copy(), t[k].copy(), params)
        if not (np.all(np.isfinite(Rr)) and np.all(np.isfinite(tr)) and zlo <= tr[2] <= zhi):
            continue
        cands.append(
            score_pose(model, camera, imd, Rr, tr, params, blocks[kind_of[k]][0], cheap[k])
        )
    cands.sort(key=lambda c: (-c.score, c.reprojection_error_px))
    # symmetric alternatives of the best few: the body and panel look (nearly) the same under the
    # model's symmetries, and under weak perspective a mirror-symmetric solid has a second pose
    # with the same image (depth reflection about the line of sight + model mirror)
    if feats.symmetries and params.n_alternatives > 0:
        c_t = feats.symmetry_centre_m
        extra = []
        for cand in cands[: params.n_alternatives]:
            Rb, tb = cand.R_c_t, cand.t_c
            centre = Rb @ c_t + tb
            v = centre / np.linalg.norm(centre)
            F = np.eye(3) - 2.0 * np.outer(v, v)
            for A, proper in feats.symmetries:
                Ra = Rb @ A if proper else F @ Rb @ A
                ta = centre - Ra @ c_t
                known = cands + extra
                if any(
                    (lambda d: d[0] < np.deg2rad(5.0) and d[1] < 0.05)(
                        _pose_distance(Ra, ta, c.R_c_t, c.t_c)
                    )
                    for c in known
                ):
                    continue
                Rr, tr, _ = _refine(model, camera, imd, Ra, ta, params)
                if np.all(np.isfinite(Rr)) and np.all(np.isfinite(tr)) and zlo <= tr[2] <= zhi:
                    extra.append(score_pose(model, camera, imd, Rr, tr, params, cand.kind + "+sym"))
        cands = sorted(cands + extra, key=lambda c: (-c.score, c.reprojection_error_px))
    t_ref = time.perf_counter()
    ev = None
    t_view = 0.0
    if params.n_verify > 0 and cands:
        smooth = segments.debug["smooth"]
        ev = build_evidence(
            smooth, camera.K, imd.crop, scale, params.verify, max_scale=params.verify_max_scale
        )
        cands = _verify_candidates(model, camera, imd, ev, cands, feats, params)
        bright = None
        if params.dark_background or params.sun_c is not None:
            bright = bright_region(smooth, scale, params.verify.dark_fraction)
            cands = _silhouette_consistent(model, camera, bright, cands, params, scale)
        ev_full = None
        if cands and scale > params.verify_max_scale:
            # fine level: polish the winner on the full-resolution edges (pose, covariance)
            ev_full = build_evidence(
                smooth, camera.K, imd.crop, scale, params.verify, with_dt=False
            )
            cands[0] = _polish(model, camera, imd, ev, ev_full, cands[0], params)
        if params.n_view_refine > 0 and (
            not cands
            or cands[0].score < params.view_fallback_below
            or _verdict(model, camera, ev, cands, params)[4]
        ):
            # the feature groups gave no answer (it would be refused): search the view sphere
            t_v = time.perf_counter()
            first = cands[0] if cands else None
            view = _view_scan_candidates(model, camera, segments, imd, ev, feats, cands, params)
            if view:
                pool = _verify_candidates(model, camera, imd, ev, view, feats, params, cands)
                if bright is not None:
                    pool = _silhouette_consistent(model, camera, bright, pool, params, scale)
                if pool and _fallback_accepted(model, camera, ev, pool, cands, params):
                    cands = pool
            if cands and cands[0] is not first and scale > params.verify_max_scale:
                if ev_full is None:
                    ev_full = build_evidence(
                        smooth, camera.K, imd.crop, scale, params.verify, with_dt=False
                    )
                cands[0] = _polish(model, camera, imd, ev, ev_full, cands[0], params)
            t_view = time.perf_counter() - t_v
    t_ver = time.perf_counter()
    timings = {
        "image_processing": t_img - t_start,
        "hypotheses": t_hyp - t_img,
        "refinement": t_ref - t_hyp,
        "verification": t_ver - t_ref - t_view,
        "view_sphere": t_view,
    }
    kinds = [blocks[b][0] for b in kind_of]
    return _Search(
        segments, groups, imd, R, t, kinds, cheap, top, comb, chosen, cands, tried, timings, ev
    )


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    w = np.zeros(3)
    w[axis] = angle
    return rot_exp(w)


def _dense_candidate(model, camera, imd, ev, R, t, params: InitParams, kind: str, source: str):
    """Dense robust refinement + whole-image verification + the segment scores of one pose."""
    fit = refine_dense(model, camera, ev, R, t, params.verify)
    Rr, tr = fit.R, fit.t
    zlo = params.range_m[0] * (1.0 - params.range_slack)
    zhi = params.range_m[1] * (1.0 + params.range_slack)
    if not (np.all(np.isfinite(Rr)) and np.all(np.isfinite(tr)) and zlo <= tr[2] <= zhi):
        return None
    v, parts = verification_score(model, camera, ev, Rr, tr, params.verify)
    c = score_pose(model, camera, imd, Rr, tr, params, kind)
    final = _final_score(v, c, params)
    return replace(
        c, verification=v, verification_parts=parts, dense_rms_px=fit.rms_px,
        covariance=fit.covariance, source=source, score=final,
    )  # fmt: skip


def _final_score(v: float, c: PoseCandidate, params: InitParams) -> float:
    """Ranking score: the whole-image verification V times the (texture-aware) coverage of the
    detected segments raised to `coverage_exponent` (V alone rewards a pose that puts model
    edges on any real edge; the coverage term asks that the target's edges be explained)."""
    cov = max(float(c.coverage), 0.0)
    return float(v * cov**params.coverage_exponent)


@dataclass(frozen=True)
class _DenseChamfer:
    """The dense oriented distance transforms of an `EdgeEvidence` in the shape `_cheap_scores`
    reads (K, crop, dt, bins, tau)."""

    K: np.ndarray
    crop: tuple
    dt: np.ndarray
    bins: int
    tau: float


@dataclass(frozen=True)
class _ViewTemplates:
    """The view-sphere rotations with their model samples in camera axes, relative to the
    model centroid (a coarse level: few samples, visibility and edge orientation for a distant
    camera on the boresight), for the centre-and-depth scan of `_view_scan_candidates`."""

    R: np.ndarray  # (H, 3, 3)
    Y: np.ndarray  # (H, P, 3) R (X - centroid)
    b: np.ndarray  # (H, P) orientation bin of the projected edge
    w: np.ndarray  # (H, P) length weight, 0 where back-facing
    lo: np.ndarray  # (H, 3) bounding box of the rotated vertices (relative to the centroid)
    hi: np.ndarray  # (H, 3)


_TEMPLATES: OrderedDict = OrderedDict()


def _view_templates(model: Wireframe, sphere, n_samples: int, bins: int, centroid):
    key = (id(model), tuple(sphere), int(n_samples), int(bins))
    hit = _TEMPLATES.get(key)
    if hit is not None and hit[0] is model:
        return hit[1]
    ms = _model_samples(model, n_samples)
    R = view_sphere_rotations(*sphere)
    far = np.array([0.0, 0.0, 1e3])
    vis = _edge_visible(ms, R, far[None, :] - R @ centroid)  # (H, E)
    Y = np.einsum("hij,pj->hpi", R, ms.X - centroid)
    de = np.einsum("hij,ej->hei", R, ms.e2 - ms.e1)
    eb = _angle_bin(de[..., 0], de[..., 1], bins)  # (H, E)
    V = np.einsum("hij,pj->hpi", R, np.asarray(model.vertices, float) - centroid)
    out = _ViewTemplates(
        R, Y, eb[:, ms.edge], vis[:, ms.edge] * ms.w[None, :], V.min(axis=1), V.max(axis=1)
    )
    _TEMPLATES[key] = (model, out)
    while len(_TEMPLATES) > 4:
        _TEMPLATES.popitem(last=False)
    return out


def _scan_costs(tpl: _ViewTemplates, dense, c: np.ndarray) -> np.ndarray:
    """(H,) oriented chamfer cost (0..1) of every template with the model centroid at the
    camera-frame points c (H, 3) (full perspective, the `dense.K` pixels)."""
    K = dense.K
    Xc = tpl.Y + c[:, None, :]
    zz = np.maximum(Xc[..., 2], 1e-3)
    uv = np.stack([K[0, 0] * Xc[..., 0] / zz + K[0, 2], K[1, 1] * Xc[..., 1] / zz + K[1, 2]], -1)
    d = _dt_lookup(dense, uv, tpl.b) / dense.tau
    w = tpl.w * (Xc[..., 2] > 1e-3)
    return (d * w).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-12)


def _scan_centres(segments: Segments, K, feats, cands, params: InitParams):
    """Candidate image positions of the target, each (uv, depth or None, box): the detected
    segments' box centre (`box`: the template's own box centre goes there; depth from the box
    size per rotation), the length-weighted centroid of the segments, and the projected model
    centroid of the best `view_scan_from_candidates` candidates (at their depth); and the
    segments' box size (2,)."""
    ep = segments.endpoints
    pts = np.vstack([ep[:, :2], ep[:, 2:]])
    L = np.hypot(*(ep[:, 2:] - ep[:, :2]).T)
    mid = 0.5 * (ep[:, :2] + ep[:, 2:])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = np.maximum(hi - lo, 4.0)
    out = [
        (0.5 * (lo + hi), None, True),
        ((mid * L[:, None]).sum(axis=0) / max(L.sum(), 1e-12), None, False),
    ]
    for c in cands[: params.view_scan_from_candidates]:
        cc = c.R_c_t @ feats.centroid_m + c.t_c
        if cc[2] > 1e-3:
            out.append((project_ideal(K, cc[None])[0], float(cc[2]), False))
    return out, size


def _view_scan_candidates(model, camera, segments, imd, ev, feats, cands, params: InitParams):
    """Candidates from a scan of the view sphere over target centres and depths (coarse
    level: few model samples, a wide chamfer truncation; `_scan_costs`), two-sided re-ranking
    (oriented chamfer and segment coverage), then a coarse-to-fine local chamfer descent of
    the best few; the dense refinement and the verification follow in `_verify_candidates`."""
    scale = imd.scale
    zlo = params.range_m[0] * (1.0 - params.range_slack)
    zhi = params.range_m[1] * (1.0 + params.range_slack)
    K = camera.K
    tau = params.view_scan_tau_px * ev.scale
    coarse = _DenseChamfer(ev.K, ev.crop, ev.dt, ev.bins, tau)
    tpl = _view_templates(model, params.view_sphere, params.view_scan_samples, ev.bins,
                          feats.centroid_m)  # fmt: skip
    centres, (du, dv) = _scan_centres(segments, K, feats, cands, params)
    # depth at which each template's box fits the segments' box (the lit part may be smaller)
    z_box = np.minimum(K[0, 0] * (tpl.hi[:, 0] - tpl.lo[:, 0]) / du,
                       K[1, 1] * (tpl.hi[:, 1] - tpl.lo[:, 1]) / dv)  # fmt: skip
    mid = 0.5 * (tpl.lo + tpl.hi)  # (H, 3) template box centre relative to the centroid
    mid[:, 2] = 0.0
    H = len(tpl.R)
    Cs, costs = [], []
    for uv_c, z, box in centres:
        if z is None:
            zs = [z_box * f for f in params.view_depth_factors]
        else:
            zs = [np.full(H, z * f) for f in params.view_candidate_depth_factors]
        ray = np.array([(uv_c[0] - K[0, 2]) / K[0, 0], (uv_c[1] - K[1, 2]) / K[1, 1], 1.0])
        for zz in zs:
            ok = (zz > zlo) & (zz < zhi)
            if not ok.any():
                continue
            cc = zz[:, None] * ray[None, :] - (mid if box else 0.0)
            c = _scan_costs(tpl, coarse, cc)
            c[~ok] = np.inf
            costs.append(c)
            Cs.append(cc)
    if not costs:
        return []
    # the best few of every centre and depth (one combination must not crowd out the others)
    per = max(1, params.view_scan_keep // len(costs))
    idx = np.concatenate([np.argsort(c)[:per] + n * H for n, c in enumerate(costs)])
    cost = np.concatenate(costs)
    idx = idx[np.isfinite(cost[idx])]
    C = np.concatenate(Cs)  # (N, 3) centroid in the camera frame
    Rk = tpl.R[idx % H]
    tk = C[idx] - Rk @ feats.centroid_m
    ms = _model_samples(model, params.n_model_samples)
    cl = _coverage_lite(ms, imd, Rk, tk, params.inlier_px * scale * 1.5)
    f1 = _f_beta(1.0 - cost[idx], cl, imd.beta)
    picked: list = []
    for k in np.argsort(-f1):
        if all(
            (lambda d: d[0] > np.deg2rad(20.0) or d[1] > 0.1)(_pose_distance(Rk[k], tk[k], Rq, tq))
            for Rq, tq in picked
        ):
            picked.append((Rk[k], tk[k]))
        if len(picked) >= params.n_view_refine:
            break
    if params.view_symmetric and feats.symmetries:
        # the near-symmetric body matches its flips about as well: try them too
        c_t = feats.symmetry_centre_m
        extra = []
        for Rb, tb in picked:
            centre = Rb @ c_t + tb
            vv = centre / np.linalg.norm(centre)
            F = np.eye(3) - 2.0 * np.outer(vv, vv)
            for A, proper in feats.symmetries:
                Ra = Rb @ A if proper else F @ Rb @ A
                extra.append((Ra, centre - Ra @ c_t))
        picked += extra
    dense = _DenseChamfer(ev.K, ev.crop, ev.dt, ev.bins, params.tau_px * ev.scale)
    out = []
    for Rq, tq in picked:
        Rq, tq, _ = _local_chamfer_search(ms, dense, feats.centroid_m, Rq, tq, 6.0, 2)
        if np.all(np.isfinite(Rq)) and np.all(np.isfinite(tq)) and zlo <= tq[2] <= zhi:
            c = score_pose(model, camera, imd, Rq, tq, params, "view")
            out.append(replace(c, source="view"))
    return out


def _polish(model, camera, imd, ev_coarse, ev_full, c: PoseCandidate, params: InitParams):
    """Final dense fit of one candidate at full resolution (small search ranges); its
    verification stays measured on the coarse level (comparable across image sizes)."""
    fine = replace(params.verify, search_px=params.polish_search_px)
    fit = refine_dense(model, camera, ev_full, c.R_c_t, c.t_c, fine)
    if not (np.all(np.isfinite(fit.R)) and np.all(np.isfinite(fit.t)) and fit.n_matched >= 8):
        return c
    v, parts = verification_score(model, camera, ev_coarse, fit.R, fit.t, params.verify)
    if v < c.verification - 0.05:  # the fine fit slid off: keep the coarse pose
        return c
    sc = score_pose(model, camera, imd, fit.R, fit.t, params, c.kind)
    return replace(
        sc, verification=v, verification_parts=parts, dense_rms_px=fit.rms_px,
        covariance=fit.covariance, source=c.source, score=_final_score(v, sc, params),
    )  # fmt: skip


def _silhouette_consistent(model, camera, bright, cands, params: InitParams, scale: float):
    """The verified candidates, each with its `unexplained_bright` (with `dark_background`) and
    `dark_where_lit` (with `sun_c`) (`vision.silhouette`) and `silhouette_ok`: False beyond
    `max_unexplained_bright` or `max_dark_where_lit`. Those are put last (order kept
    otherwise) but stay in the list: they may not win, and as rivals they still lower the
    winner's confidence (an image that wrong poses fit nearly as well is no clearer for their
    being wrong)."""
    grow = params.silhouette_grow_px * scale
    out = []
    for c in cands:
        if (not params.dark_background or np.isfinite(c.unexplained_bright)) and (
            params.sun_c is None or np.isfinite(c.dark_where_lit)
        ):
            out.append(c)  # tested already (a verified candidate merged into the fallback's pool)
            continue
        u = m = float("nan")
        ok = True
        if params.dark_background:
            u = unexplained_bright(bright, model, camera, c.R_c_t, c.t_c, grow)
            ok = u <= params.max_unexplained_bright
        if params.sun_c is not None:
            m = dark_where_lit(bright, model, camera, c.R_c_t, c.t_c, params.sun_c, grow)
            ok = ok and m <= params.max_dark_where_lit
        out.append(replace(c, unexplained_bright=u, dark_where_lit=m, silhouette_ok=ok))
    return [c for c in out if c.silhouette_ok] + [c for c in out if not c.silhouette_ok]


def _verify_candidates(model, camera, imd, ev, cands, feats, params: InitParams, done=()):
    """Re-rank refined candidates by the whole-image verification after a dense robust fit;
    add multi-start perturbations and symmetric alternatives of the best few. `done`: already
    verified candidates to merge with (not re-fitted)."""
    out: list[PoseCandidate] = list(done)

    def known(R, t, tol_deg=3.0, tol_t=0.02):
        return any(
            (lambda d: d[0] < np.deg2rad(tol_deg) and d[1] < tol_t)(
                _pose_distance(R, t, c.R_c_t, c.t_c)
            )
            for c in out
        )

    def add(R, t, kind, source):
        if known(R, t):
            return
        c = _dense_candidate(model, camera, imd, ev, R, t, params, kind, source)
        if c is not None and not known(c.R_c_t, c.t_c):
            out.append(c)

    for c in cands[: params.n_verify]:
        add(c.R_c_t, c.t_c, c.kind, c.source or "groups")
    out.sort(key=lambda c: -c.score)
    # multi-start: the basin of the edge fit is ~10 deg; rotate the best few about the camera
    # axes and refit (recovers hypotheses that PnP put 10-25 deg off)
    ang = np.deg2rad(params.perturb_deg)
    seen = {id(c) for c in done}
    fresh = [c for c in out if id(c) not in seen]
    if not out or out[0].score >= params.perturb_below:
        fresh_perturb = []  # a credible winner: no multi-start needed
    else:
        fresh_perturb = fresh[: params.n_perturb]
    for c in fresh_perturb:
        R0, t0 = c.R_c_t, c.t_c
        centre = R0 @ feats.centroid_m + t0
        for axis in range(2):  # out-of-plane: where PnP on few points errs
            for sgn in (-1.0, 1.0):
                Rp = _axis_rotation(axis, sgn * ang) @ R0
                add(Rp, centre - Rp @ feats.centroid_m, c.kind, "perturbed")
    out.sort(key=lambda c: -c.score)
    # symmetric alternatives of the best few (model symmetries, weak-perspective mirror)
    if feats.symmetries:
        c_t = feats.symmetry_centre_m
        for c in [c for c in out if id(c) not in seen][: params.n_alternatives]:
            Rb, tb = c.R_c_t, c.t_c
            centre = Rb @ c_t + tb
            vv = centre / np.linalg.norm(centre)
            F = np.eye(3) - 2.0 * np.outer(vv, vv)
            for A, proper in feats.symmetries:
                Ra = Rb @ A if proper else F @ Rb @ A
                add(Ra, centre - Ra @ c_t, c.kind, "symmetric")
    out.sort(key=lambda c: (-c.score, c.reprojection_error_px))
    return out


def initialize_pose(
    image, camera: Camera, model: Wireframe, params: InitParams = InitParams()
) -> PoseEstimate:
    """Pose of `model` in `image` (uint8 (H, W) array or image file) seen by `camera`.

    Returns a PoseEstimate; raises NoPoseFound (with the reason) for a blank, saturated or noise
    image, a target running out of the frame, too few segments/groups, or an untrustworthy best
    pose; ImageSizeError (a NoPoseFound and an InputError) when the image size is not the
    camera's; InputError for unreadable/malformed images or a wrong camera/model type.
    """
    t_start = time.perf_counter()
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    if not isinstance(model, Wireframe):
        raise InputError(f"model must be a Wireframe, got {type(model).__name__}")
    img = load_image(image)
    check_image_size(img, camera)
    scale = float(np.hypot(*img.shape)) / REF_DIAG_PX
    sr = _search(img, camera, model, params)
    cands = sr.candidates
    if not cands:
        raise NoPoseFound(
            "no candidate left after refinement (diverged or outside the range prior "
            f"{params.range_m} m)"
        )
    verdict = _verdict(model, camera, sr.evidence, cands, params)
    cands, alts, rival, conf, problems = verdict
    best = cands[0]
    runner = alts[0] if alts else None
    if best.outside_fraction > params.max_outside_fraction:
        raise NoPoseFound(
            f"target mostly outside the frame: {100 * best.outside_fraction:.0f}% of the model "
            "vertices project outside the image"
        )
    if not np.isfinite(best.verification):
        problems = []
        if not best.reprojection_error_px <= params.max_reprojection_error_px * scale:
            problems.append(f"reprojection error {best.reprojection_error_px:.2f} px")
        if best.inlier_fraction < params.min_inlier_fraction:
            problems.append(f"model edge inlier fraction {best.inlier_fraction:.2f}")
        if best.coverage < params.min_coverage:
            problems.append(f"image edge coverage {best.coverage:.2f}")
        if best.fit_score < params.min_score:
            problems.append(f"edge fit score {best.fit_score:.2f}")
    if problems:
        raise NoPoseFound(
            "best hypothesis is not trustworthy: "
            + ", ".join(problems)
            + f" (after {sr.hypotheses_tried} hypotheses)"
        )
    return PoseEstimate(
        q_c_t=best.q_c_t,
        t_c=best.t_c,
        reprojection_error_px=best.reprojection_error_px,
        score=best.score,
        hypotheses_tried=sr.hypotheses_tried,
        runtime_s=time.perf_counter() - t_start,
        runner_up=runner,
        candidates=tuple(cands),
        timings=sr.timings,
        inlier_fraction=best.inlier_fraction,
        coverage=best.coverage,
        segments=sr.segments,
        group_counts=sr.groups.counts(),
        confidence=conf,
        verification=best.verification,
        dense_rms_px=best.dense_rms_px,
        covariance=best.covariance,
        alternatives=tuple(alts),
    )


def _verdict(model, camera, ev, cands, params: InitParams):
    """The decision on verified candidates: (candidates with the winner first, its distinct
    alternatives, its rival, confidence, problems): the winner of the pairwise test on the
    distinguishing edges (`_pairwise_resolve`), its confidence and the reasons to refuse it
    (whole-image score, verification, confidence below their floors; none when the winner is
    not verified)."""
    pair_margin = None
    if ev is not None and params.n_pairwise > 0:
        cands, pair_margin = _pairwise_resolve(model, camera, ev, cands, params)
    best = cands[0]
    alts = _distinct_alternatives(cands, params.n_alternatives_out)
    rival = _rival(best, alts)
    problems: list[str] = []
    if not np.isfinite(best.verification):
        return cands, alts, rival, float("nan"), problems
    conf = confidence(best, rival, params, pair_margin)
    if not best.silhouette_ok:
        what = []
        if np.isfinite(best.unexplained_bright):
            what.append(f"leaves {100 * best.unexplained_bright:.0f} % of the bright image outside")
        if np.isfinite(best.dark_where_lit):
            what.append(f"shows sunlit faces {100 * best.dark_where_lit:.0f} % dark")
        problems.append(
            "no candidate's silhouette agrees with the image (the best " + ", ".join(what) + ")"
        )
    if best.score < params.min_score_final:
        problems.append(
            f"whole-image score {best.score:.2f} (verification {best.verification:.2f}, "
            f"coverage {best.coverage:.2f}) below {params.min_score_final:.2f}"
        )
    if best.verification < params.min_verification:
        problems.append(
            f"whole-image verification {best.verification:.2f} below "
            f"{params.min_verification:.2f} (the model's edges are not in the image)"
        )
    if conf < params.min_confidence:
        alt = (
            f"; an alternative {alternative_dict(rival, best)['rotation_from_answer_deg']:.0f}"
            f" deg away scores {rival.score:.2f}"
            if rival is not None
            else ""
        )
        problems.append(f"confidence {conf:.2f} below {params.min_confidence:.2f}{alt}")
    return cands, alts, rival, conf, problems


def _fallback_accepted(model, camera, ev, pool, before, params: InitParams) -> bool:
    """Whether the candidates after the view-sphere fallback (`pool`) may replace those
    before it: always when they still give no answer (they are reported as alternatives) or
    the answer is one of the earlier candidates; a new answer only if its winner is not
    behind any other candidate that is a different answer on the edges where the two differ
    (`_discriminative_margin` >= view_min_margin): a flip that the fallback found and that
    scores higher on the whole image, while another pose has the evidence where they differ,
    is no answer."""
    ranked, _, _, _, problems = _verdict(model, camera, ev, pool, params)
    if problems or any(c is ranked[0] for c in before):
        return True
    win = ranked[0]
    for c in ranked[1:]:
        a, dt = _pose_distance(win.R_c_t, win.t_c, c.R_c_t, c.t_c)
        if a <= np.deg2rad(15.0) and dt <= 0.1:
            continue
        m = _discriminative_margin(model, camera, ev, win, c, params)
        if m is not None and m < params.view_min_margin:
            return False
    return True


def _distinct_alternatives(cands, n: int) -> list:
    """The best candidates that differ from the winner and from each other (> 5 deg or > 5 %
    of the range), best first."""
    out: list = []
    best = cands[0]
    for c in cands[1:]:
        if all(
            (lambda d: d[0] > np.deg2rad(5.0) or d[1] > 0.05)(
                _pose_distance(c.R_c_t, c.t_c, o.R_c_t, o.t_c)
            )
            for o in [best, *out]
        ):
            out.append(c)
        if len(out) >= n:
            break
    return out


def _rival(best: PoseCandidate, alts) -> PoseCandidate | None:
    """The best alternative that is a different answer (> 15 deg or > 10 % of the range away;
    closer ones are the same answer within the success tolerance)."""
    for c in alts:
        a, dt = _pose_distance(best.R_c_t, best.t_c, c.R_c_t, c.t_c)
        if a > np.deg2rad(15.0) or dt > 0.1:
            return c
    return None


def _discriminative_margin(model, camera, ev, a: PoseCandidate, b: PoseCandidate, params):
    """Margin (-1..1) of pose a over pose b on the edges where they differ: each pose's net
    evidence there (matched minus unmatched observable length, `verify.discriminative_scores`)
    over the two poses' discriminative length; None when the poses have fewer than
    `pairwise_min_px` of such edges together (they look the same). An edge that one pose
    predicts and the image shows, and that the other pose lacks, decides a flip."""
    sa, sb, wa, wb = discriminative_scores(
        model, camera, ev, (a.R_c_t, a.t_c), (b.R_c_t, b.t_c), params.verify
    )
    if wa + wb < params.pairwise_min_px * ev.scale:
        return None
    return (wa * (2.0 * sa - 1.0) - wb * (2.0 * sb - 1.0)) / (wa + wb)


def _pairwise_resolve(model, camera, ev, cands, params: InitParams):
    """Winner by pairwise comparison on the distinguishing edges (`InitParams.n_pairwise`):
    returns the candidates with the winner first and the discriminative margin of the winner
    over its rival (None if not measurable)."""
    best, lead = cands[0], -params.pairwise_margin
    for c in _distinct_alternatives(cands, params.n_pairwise):
        if c.score < params.pairwise_within * cands[0].score:
            break
        if not c.silhouette_ok:
            continue
        m = _discriminative_margin(model, camera, ev, cands[0], c, params)
        if m is not None and m < lead:
            best, lead = c, m
    if best is not cands[0]:
        cands = [best] + [c for c in cands if c is not best]
    rival = _rival(best, _distinct_alternatives(cands, params.n_alternatives_out))
    if rival is None:
        return cands, None
    return cands, _discriminative_margin(model, camera, ev, best, rival, params)


def confidence(
    best: PoseCandidate,
    runner: PoseCandidate | None,
    params: InitParams,
    pair_margin: float | None = None,
) -> float:
    """Confidence (0..1) of the winner: a logistic function of its whole-image score and of its
    margin over the best distinct alternative (`InitParams.confidence_coefficients`: bias,
    score and margin-ratio weights, and b3 that of `pair_margin`, the discriminative margin
    over the rival of `_pairwise_resolve` (0 when not measured); fitted on rendered images, see
    docs/pose_init.md)."""
    b0, b1, b2, *b3 = params.confidence_coefficients
    s2 = runner.score if runner is not None else 0.0
    ratio = (best.score - s2) / max(best.score, 1e-9)
    z = b0 + b1 * best.score + b2 * ratio
    if b3 and pair_margin is not None:
        z += b3[0] * pair_margin
    return float(1.0 / (1.0 + np.exp(-np.clip(z, -50.0, 50.0))))
