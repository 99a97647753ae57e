"""Model-based line tracking: detected image segments <-> model edges projected from a predicted
pose (the measurement association of image-in-the-loop navigation).

    from spacepose.vision.tracking import associate, TrackParams
    assoc = associate(segments.endpoints, model, camera, q_c_t_pred, t_c_pred, P_pose)
    meas = assoc.measurements(camera)        # spacepose.lines.LineMeasurements for the filter

Steps (all vectorised over the N detected x M model lines):

1. Model lines: `models.visible_segments` at the predicted pose (field of view, back faces,
   hidden lines) gives the visible run of every edge. A thick edge (antenna, radius r) is seen as
   its two silhouette lines, the axis offset by +-r along `d x v` (d the axis, v the line of
   sight), when r projects to more than `silhouette_min_px`; thinner ones keep the axis.
2. Gates per model line, widened with the predicted pose uncertainty: the 1-sigma of the
   perpendicular image displacement of each end-point is `sqrt(j P_pose j^T)` with
   `j = n^T dproj/dX [I, -[X - t_c]x]` (`camera.line_pose_jacobian`; pose error [dt_c, dw], the
   left perturbation in camera axes of docs/conventions.md, the order and axes of
   `navigation.pose_covariance_camera`), the angle's 1-sigma is that of the difference of the two
   end-points over the segment length. gate = hypot(base, gate_sigma * sigma), capped.
3. Pair tests: angle between the lines, RMS perpendicular distance of the detected end-points to
   the infinite model line, overlap of the detected segment with the (extended) model segment
   along the line (partial edges are fine, a detected segment must lie mostly on its edge).
4. One-to-one assignment on cost = (d/d_gate)^2 + (angle/angle_gate)^2 + coverage term with
   `scipy.optimize.linear_sum_assignment` (Hungarian) or greedy best-first; an ambiguity test
   drops a detected segment whose second-best model line is almost as close (parallel edges).
5. Each detected segment ends up associated or rejected for one reason (`REJECT_REASONS`).

Pixels: the segments and `camera` must agree; when the detector rectified the image
(`Segments.rectified`) pass `ideal_camera(camera)` (same K, no distortion). Layering: this module
uses models/camera/lines only (no navigation import); the pose covariance is a plain (6,6) array.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..camera import Camera, line_pose_jacobian
from ..errors import InputError, as_array, check_fields
from ..lines import LineMeasurements, line_normals_from_pixels
from ..models import Wireframe, visible_segments
from ..rotations import dcm_from_quat, quat_from_dcm, rot_exp, rot_log

REJECT_REASONS = ("short", "angle", "distance", "overlap", "ambiguous", "duplicate")
_BIG = 1e6

__all__ = [
    "DETECTORS",
    "REJECT_REASONS",
    "Association",
    "DetectParams",
    "ModelLines",
    "TrackParams",
    "associate",
    "detect_lines",
    "ideal_camera",
    "stretch_contrast",
    "model_lines",
]

DETECTORS = ("edlines", "spacepose")


@dataclass(frozen=True)
class TrackParams:
    """Association gates and options (pixels of the image the segments come from).

    angle_gate_deg / distance_gate_px: base gates (certain prediction); the distance is the RMS
        perpendicular distance of the two detected end-points to the projected model line.
    gate_sigma: gates grow to hypot(base, gate_sigma * predicted 1-sigma) with P_pose.
    max_angle_gate_deg / max_distance_gate_px: caps of the widened gates.
    min_overlap: fraction of the detected segment that must lie on the model segment (extended
        by `overlap_margin_px` at both ends).
    min_segment_px: shorter detected segments are rejected ("short").
    min_model_px: shorter visible model segments are not matched.
    ambiguity_ratio: a detected segment whose best model line has cost c1 and second-best c2
        with c2 < ambiguity_ratio * c1 + ambiguity_floor is rejected ("ambiguous"); 0 = off.
    coverage_weight: cost term (1 - covered fraction of the model segment): prefers the longest
        of several fragments of one edge.
    silhouette_min_px: thick edges whose radius projects to more are "thick" in the image.
    thick_edges: "skip" (default) drops thick edges (rendered or real cylinders show facet and
        shading edges inside their silhouette that are mistaken for it, measured up to 12 px
        off), "silhouettes" tracks their two silhouette lines. Thin ones keep their axis.
    sigma_px: end-point noise (1-sigma, px) of the line measurements; measured residuals of the
        detected lines at the true pose, see docs/images_loop.md.
    max_lines: keep at most this many associations (lowest cost first); 0 = all.
    assignment: "hungarian" (globally optimal one-to-one) or "greedy" (best-first).
    exclude_tags: model edge tags not tracked (e.g. ("antenna",)).
    refine_iterations: pose corrections from the matches followed by re-association (0 = off).
    refine_min_lines: fewest matches for a correction.
    refine_keep_fraction: a correction is kept only if the new association keeps this fraction
        of the previous matches.
    huber_k: Huber threshold of the correction (units of sigma_px).
    prior_position_m / prior_attitude_deg: prior 1-sigma of the correction when P_pose is None.
    """

    angle_gate_deg: float = 4.0
    distance_gate_px: float = 4.0
    gate_sigma: float = 3.0
    max_angle_gate_deg: float = 20.0
    max_distance_gate_px: float = 60.0
    min_overlap: float = 0.6
    overlap_margin_px: float = 6.0
    min_segment_px: float = 15.0
    min_model_px: float = 15.0
    ambiguity_ratio: float = 1.5
    ambiguity_floor: float = 0.25
    coverage_weight: float = 0.3
    silhouette_min_px: float = 2.0
    thick_edges: str = "skip"
    sigma_px: float = 1.0
    max_lines: int = 0
    assignment: str = "hungarian"
    exclude_tags: tuple = ()
    refine_iterations: int = 2
    refine_min_lines: int = 4
    refine_keep_fraction: float = 0.8
    huber_k: float = 2.0
    prior_position_m: float = 0.05
    prior_attitude_deg: float = 3.0

    def __post_init__(self):
        check_fields(
            self,
            (
                "angle_gate_deg",
                "distance_gate_px",
                "gate_sigma",
                "max_angle_gate_deg",
                "max_distance_gate_px",
                "min_overlap",
                "overlap_margin_px",
                "min_segment_px",
                "min_model_px",
                "ambiguity_ratio",
                "ambiguity_floor",
                "coverage_weight",
                "silhouette_min_px",
                "sigma_px",
                "refine_keep_fraction",
                "huber_k",
                "prior_position_m",
                "prior_attitude_deg",
            ),
            "TrackParams",
        )
        if self.sigma_px <= 0 or self.angle_gate_deg <= 0 or self.distance_gate_px <= 0:
            raise InputError("TrackParams.sigma_px and the base gates must be > 0")
        if self.thick_edges not in ("skip", "silhouettes"):
            raise InputError(
                f"TrackParams.thick_edges must be 'skip' or 'silhouettes', got {self.thick_edges!r}"
            )
        if self.assignment not in ("hungarian", "greedy"):
            raise InputError(
                f"TrackParams.assignment must be 'hungarian' or 'greedy', got {self.assignment!r}"
            )
        if int(self.max_lines) < 0 or int(self.refine_iterations) < 0:
            raise InputError("TrackParams.max_lines and refine_iterations must be >= 0")
        if self.huber_k <= 0 or self.prior_position_m <= 0 or self.prior_attitude_deg <= 0:
            raise InputError("TrackParams.huber_k and the priors must be > 0")


def ideal_camera(camera: Camera) -> Camera:
    """The same camera without lens distortion (pixels of a rectified image)."""
    if not camera.has_distortion:
        return camera
    return Camera(
        K=camera.K, width=camera.width, height=camera.height, dist=np.zeros(5), name=camera.name
    )


@dataclass(frozen=True, eq=False)
class ModelLines:
    """Projected model lines at one pose (M rows).

    edge_index (M,); side (M,) 0 for an edge, -1/+1 for the two silhouettes of a thick edge;
    p1_t, p2_t (M,3) 3-D line end-points in the target frame (the full edge, offset for
    silhouettes); uv1, uv2 (M,2) visible part in the image; sigma1, sigma2 (M,) predicted 1-sigma
    of the perpendicular image position of uv1, uv2 (px); sigma_angle (M,) of the direction (rad);
    J1, J2 (M,6) Jacobians of the perpendicular image position of uv1, uv2 (px) with respect to
    the pose error [dt_c (m), dw (rad)] (left perturbation, camera axes); extra_px (M,) extra
    end-point noise of thin edges modelled by their axis (radius in px: the detector may find
    either side of the thin bright line), 0 otherwise.
    """

    edge_index: np.ndarray
    side: np.ndarray
    p1_t: np.ndarray
    p2_t: np.ndarray
    uv1: np.ndarray
    uv2: np.ndarray
    sigma1: np.ndarray
    sigma2: np.ndarray
    sigma_angle: np.ndarray
    J1: np.ndarray
    J2: np.ndarray
    extra_px: np.ndarray

    def __len__(self) -> int:
        return len(self.edge_index)


@dataclass(frozen=True, eq=False)
class Association:
    """Detected segments matched to model lines (K matches) and the bookkeeping.

    det_index (K,) rows of the input segments; edge_index (K,) model edges; side (K,) see
    ModelLines; uv1, uv2 (K,2) detected end-points (px); model_p1_t, model_p2_t (K,3) the model
    line in the target frame; distance_px (K,) RMS perpendicular distance of the detected
    end-points to the predicted line; angle_deg (K,); nis (K,) normalised squared distance
    (per end-point, by sigma^2 + predicted variance, averaged over the two); extra_px (K,) extra
    end-point noise of thin edges (ModelLines.extra_px); final_distance_px (K,) the distances at
    the refined pose, correction_deg / correction_m the refinement's pose change, q_c_t_refined /
    t_c_refined the refined pose (= the prediction without refinement).
    n_detected, n_model (visible model lines), rejected {reason: count} over the detected
    segments (each unassociated segment has exactly one reason), n_model_unmatched.
    """

    det_index: np.ndarray
    edge_index: np.ndarray
    side: np.ndarray
    uv1: np.ndarray
    uv2: np.ndarray
    model_p1_t: np.ndarray
    model_p2_t: np.ndarray
    distance_px: np.ndarray
    angle_deg: np.ndarray
    nis: np.ndarray
    n_detected: int
    n_model: int
    rejected: dict = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    sigma_px: float = 1.0
    extra_px: np.ndarray | None = None
    final_distance_px: np.ndarray | None = None
    correction_deg: float = 0.0
    correction_m: float = 0.0
    q_c_t_refined: np.ndarray | None = None
    t_c_refined: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.det_index)

    @property
    def refined_rms_px(self) -> float:
        """RMS line distance at the refined pose (the fit of the matches; = rms_distance_px
        without refinement)."""
        d = self.distance_px if self.final_distance_px is None else self.final_distance_px
        return float(np.sqrt(np.mean(d * d))) if len(d) else float("nan")

    def line_sigma_px(self, sigma_px: float | None = None) -> np.ndarray:
        """End-point noise (K,) of each line: hypot(sigma_px, extra_px)."""
        s = self.sigma_px if sigma_px is None else float(sigma_px)
        extra = np.zeros(len(self)) if self.extra_px is None else self.extra_px
        return np.hypot(s, extra)

    @property
    def n_associated(self) -> int:
        return len(self.det_index)

    @property
    def n_model_unmatched(self) -> int:
        return self.n_model - len(self.det_index)

    @property
    def mean_nis(self) -> float:
        return float(np.mean(self.nis)) if len(self.nis) else float("nan")

    @property
    def rms_distance_px(self) -> float:
        """RMS of the predicted-line residuals (the image-space projection error of the
        prediction, reported beside the pose as ViSP does)."""
        d = self.distance_px
        return float(np.sqrt(np.mean(d * d))) if len(d) else float("nan")

    def counts(self) -> dict:
        return {
            "detected": self.n_detected,
            "model_lines": self.n_model,
            "associated": self.n_associated,
            **{f"rejected_{k}": int(v) for k, v in self.rejected.items()},
        }

    def measurements(self, camera: Camera, sigma_px: float | None = None) -> LineMeasurements:
        """Line-normal measurements (Eq. 25-27) of the associations for the filter."""
        sig = self.line_sigma_px(sigma_px)
        meas = line_normals_from_pixels(
            self.uv1, self.uv2, camera, 1.0, self.model_p1_t, self.model_p2_t, self.edge_index
        )
        # the normal's covariance is linear in the end-point variance: scale per line
        return replace(meas, variances=meas.variances * (sig * sig)[:, None])

    @classmethod
    def empty(cls, n_detected: int, n_model: int, rejected: dict, sigma_px: float):
        z2, z3, z1 = np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0)
        zi = np.zeros(0, np.int64)
        return cls(
            zi, zi.copy(), zi.copy(), z2, z2.copy(), z3, z3.copy(), z1, z1.copy(), z1.copy(),
            n_detected, n_model, rejected, sigma_px, z1.copy(),
        )  # fmt: skip


@dataclass(frozen=True)
class DetectParams:
    """Line detection for tracking (`detect_lines`).

    method: "edlines" (OpenCV ximgproc EdgeDrawing / EDLines, Akinlar & Topal 2011: a few ms per
        frame, sub-pixel line fits, no region of interest) or "spacepose" (the pose
        initialisation's detector, `vision.edges.detect_segments` with `edge_params`: WGE, ROI,
        two Hough streams, solar-cell texture removal; slower, made for single images).
    gradient_threshold / anchor_threshold / min_length_px / line_fit_error_px: EDLines
        parameters (gradient magnitude threshold of edge pixels, anchor threshold, shortest line,
        largest RMS distance of a line's pixels to its fit). Low thresholds: the tracker's gates
        reject the extra clutter, a missed dark edge cannot be recovered.
    edge_params: `vision.edges.EdgeParams` for method="spacepose" (None = defaults).
    stretch_percentile / stretch_target_dn / stretch_max_gain: contrast stretch before EDLines
        (its thresholds are absolute gradients): a dim frame (back-lit target) is scaled so that
        its `stretch_percentile` maps to `stretch_target_dn`, by at most `stretch_max_gain`;
        frames that are already bright are left alone (0 gain = off). On roe3's back-lit phase
        it raises the lines associated at the true pose from 6.0 to 8.5 per frame.
    """

    method: str = "edlines"
    gradient_threshold: float = 8.0
    anchor_threshold: float = 3.0
    min_length_px: float = 15.0
    line_fit_error_px: float = 1.0
    edge_params: object = None
    stretch_percentile: float = 99.5
    stretch_target_dn: float = 200.0
    stretch_max_gain: float = 8.0

    def __post_init__(self):
        if self.method not in DETECTORS:
            raise InputError(f"DetectParams.method must be one of {DETECTORS}, got {self.method!r}")
        check_fields(
            self,
            (
                "gradient_threshold",
                "anchor_threshold",
                "min_length_px",
                "line_fit_error_px",
            ),
            "DetectParams",
            positive=True,
        )
        check_fields(
            self, ("stretch_percentile", "stretch_target_dn", "stretch_max_gain"), "DetectParams"
        )
        if not 0 < self.stretch_percentile <= 100:
            raise InputError("DetectParams.stretch_percentile must be in (0, 100]")


def stretch_contrast(img: np.ndarray, params: DetectParams = DetectParams()) -> np.ndarray:
    """Scale a dim uint8 image up (DetectParams.stretch_*); bright images are returned as is."""
    if params.stretch_max_gain <= 1.0:
        return img
    sub = img[::4, ::4]
    p = float(np.percentile(sub, params.stretch_percentile))
    gain = min(params.stretch_max_gain, params.stretch_target_dn / max(p, 1.0))
    if gain <= 1.05:
        return img
    return cv2.convertScaleAbs(img, alpha=gain)


def detect_lines(image: np.ndarray, camera: Camera, params: DetectParams = DetectParams()):
    """Line segments (N,4) [u1, v1, u2, v2] of a uint8 image and the camera their pixels belong
    to: with lens distortion the image is rectified first and the segments are in ideal pixels
    of `ideal_camera(camera)`."""
    from .edges import EdgeParams, check_image_size, detect_segments, load_image, rectify_image

    img = load_image(image)
    check_image_size(img, camera)
    if params.method == "spacepose":
        seg = detect_segments(img, camera, params.edge_params or EdgeParams())
        cam = ideal_camera(camera) if seg.rectified else camera
        return np.asarray(seg.endpoints, float).reshape(-1, 4), cam
    cam = camera
    if camera.has_distortion:
        img, _ = rectify_image(img, camera)
        cam = ideal_camera(camera)
    img = stretch_contrast(img, params)
    ed = cv2.ximgproc.createEdgeDrawing()
    ep = cv2.ximgproc.EdgeDrawing.Params()
    ep.GradientThresholdValue = int(round(params.gradient_threshold))
    ep.AnchorThresholdValue = int(round(params.anchor_threshold))
    ep.MinLineLength = int(round(params.min_length_px))
    ep.LineFitErrorThreshold = float(params.line_fit_error_px)
    ed.setParams(ep)
    ed.detectEdges(img)
    lines = ed.detectLines()
    if lines is None:
        return np.zeros((0, 4)), cam
    return np.asarray(lines, float).reshape(-1, 4), cam


# ---------------------------------------------------------------------------------------------
def _perp_sigma(X_c, t_c, n_img, camera: Camera, P_pose):
    """1-sigma (K,) of the perpendicular (along n_img (K,2)) image displacement of camera points
    X_c (K,3) under the pose covariance P_pose (6,6) [dt_c, dw] (camera axes); also the (K,6)
    row Jacobians (`camera.line_pose_jacobian`, ideal pinhole: distortion neglected for the
    gates)."""
    J = line_pose_jacobian(camera, X_c, t_c, n_img)
    if P_pose is None:
        return np.zeros(len(X_c)), J
    var = np.einsum("ki,ij,kj->k", J, P_pose, J)
    return np.sqrt(np.clip(var, 0.0, None)), J


def model_lines(
    model: Wireframe,
    camera: Camera,
    R_c_t: np.ndarray,
    t_c: np.ndarray,
    P_pose: np.ndarray | None = None,
    params: TrackParams = TrackParams(),
) -> ModelLines:
    """Visible model lines at the pose (R_c_t, t_c) with their predicted image uncertainty."""
    vis = visible_segments(model, R_c_t, t_c, camera, params.min_model_px)
    e = vis.edge_index
    if params.exclude_tags and len(e):
        tags = np.asarray(model.edge_tags, dtype=object)[e]
        keep = ~np.isin(tags, list(params.exclude_tags))
        vis_sel = np.flatnonzero(keep)
    else:
        vis_sel = np.arange(len(e))
    e = e[vis_sel]
    p1c, p2c = vis.p1_c[vis_sel], vis.p2_c[vis_sel]
    uv1, uv2 = vis.uv1[vis_sel], vis.uv2[vis_sel]
    V = np.asarray(model.vertices)
    E = np.asarray(model.edges)
    B1, B2 = V[E[e, 0]], V[E[e, 1]]
    side = np.zeros(len(e), np.int64)
    radius = np.asarray(getattr(model, "edge_radius", np.zeros(len(E))), float)[e]
    mid = 0.5 * (p1c + p2c)
    thick = radius * camera.fx / np.maximum(mid[:, 2], 1e-9) > params.silhouette_min_px
    if thick.any() and params.thick_edges == "skip":
        keep = ~thick
        e, side, B1, B2, uv1, uv2, p1c, p2c = (
            x[keep] for x in (e, side, B1, B2, uv1, uv2, p1c, p2c)
        )
    elif thick.any():
        i = np.flatnonzero(thick)
        d = p2c[i] - p1c[i]
        o = np.cross(d, mid[i])
        o /= np.maximum(np.linalg.norm(o, axis=1), 1e-12)[:, None]
        off_c = radius[i, None] * o  # camera frame
        off_t = off_c @ R_c_t  # R_c_t^T off_c, row-wise
        rows = []
        for s in (-1.0, 1.0):
            q1, q2 = p1c[i] + s * off_c, p2c[i] + s * off_c
            ok = (q1[:, 2] > 1e-3) & (q2[:, 2] > 1e-3)
            j = i[ok]
            rows.append(
                (
                    e[j],
                    np.full(len(j), int(s)),
                    B1[j] + s * off_t[ok],
                    B2[j] + s * off_t[ok],
                    camera.project(q1[ok]) if len(j) else np.zeros((0, 2)),
                    camera.project(q2[ok]) if len(j) else np.zeros((0, 2)),
                    q1[ok],
                    q2[ok],
                )
            )
        keep = ~thick
        parts = [tuple(x[keep] for x in (e, side, B1, B2, uv1, uv2, p1c, p2c)), *rows]
        e, side, B1, B2, uv1, uv2, p1c, p2c = (np.concatenate(x) for x in zip(*parts, strict=True))
    d = uv2 - uv1
    L = np.linalg.norm(d, axis=1)
    ok = L >= max(params.min_model_px, 1e-6)
    e, side, B1, B2, uv1, uv2, p1c, p2c, d, L = (
        a[ok] for a in (e, side, B1, B2, uv1, uv2, p1c, p2c, d, L)
    )
    rad_all = np.asarray(getattr(model, "edge_radius", np.zeros(len(E))), float)[e]
    z_mid = np.maximum(0.5 * (p1c[:, 2] + p2c[:, 2]), 1e-9)
    extra = np.where(side == 0, rad_all * camera.fx / z_mid, 0.0)
    dirn = d / np.maximum(L, 1e-12)[:, None]
    n_img = np.column_stack([-dirn[:, 1], dirn[:, 0]])
    s1, J1 = _perp_sigma(p1c, t_c, n_img, camera, P_pose)
    s2, J2 = _perp_sigma(p2c, t_c, n_img, camera, P_pose)
    if P_pose is None:
        sa = np.zeros(len(e))
    else:
        Jd = J2 - J1
        sa = np.sqrt(np.clip(np.einsum("ki,ij,kj->k", Jd, P_pose, Jd), 0, None)) / np.maximum(
            L, 1e-9
        )
    return ModelLines(e.astype(np.int64), side, B1, B2, uv1, uv2, s1, s2, sa, J1, J2, extra)


def _check_segments(segments) -> np.ndarray:
    seg = np.asarray(getattr(segments, "endpoints", segments), dtype=float)
    if seg.size == 0:
        return np.zeros((0, 4))
    if seg.ndim != 2 or seg.shape[1] != 4:
        raise InputError(f"segments must have shape (N, 4) [u1, v1, u2, v2], got {seg.shape}")
    if not np.all(np.isfinite(seg)):
        raise InputError("segments contain non-finite values")
    return seg


def associate(
    segments,
    model: Wireframe,
    camera: Camera,
    q_c_t_pred,
    t_c_pred,
    P_pose=None,
    params: TrackParams = TrackParams(),
) -> Association:
    """Match detected segments (N,4) [u1, v1, u2, v2] px (or a `Segments`) to the model edges
    projected from the predicted pose (q_c_t_pred, t_c_pred), gates widened by the pose
    covariance P_pose (6,6) [t_c (m), rotation about camera axes (rad)] or fixed (None).

    With `params.refine_iterations > 0` the matches are used to correct the pose (Huber-weighted
    least squares on the perpendicular distances with P_pose as prior) and the association is
    repeated at the corrected pose with the (smaller) posterior gates: a wrong prediction of a
    few cm / degrees, where a neighbouring parallel line is closer than the true one, recovers.
    The returned distances and NIS are those of the final matches w.r.t. the original
    prediction (the innovations the filter sees).

    Returns an Association (one-to-one). Never raises for an empty image or an empty model view
    (zero matches); InputError for malformed inputs.
    """
    if not isinstance(model, Wireframe):
        raise InputError(f"model must be a Wireframe, got {type(model).__name__}")
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    seg = _check_segments(segments)
    q = as_array(q_c_t_pred, (4,), "q_c_t_pred")
    t = as_array(t_c_pred, (3,), "t_c_pred")
    P = None if P_pose is None else as_array(P_pose, (6, 6), "P_pose")
    p = params
    R = dcm_from_quat(q / np.linalg.norm(q))
    n = len(seg)
    ml0 = model_lines(model, camera, R, t, P, p) if t[2] > 0 else None
    m0 = 0 if ml0 is None else len(ml0)
    if n == 0 or m0 == 0:
        rejected = dict.fromkeys(REJECT_REASONS, 0)
        if n:
            Ld = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
            rejected["short"] = int(np.count_nonzero(Ld < p.min_segment_px))
            rejected["angle"] = n - rejected["short"]
        return Association.empty(n, m0, rejected, p.sigma_px)
    ml = ml0
    rows, cols, reason = _match(seg, ml, p)
    R_fin, t_fin = R, t
    if p.refine_iterations > 0:
        P_prior = (
            P
            if P is not None
            else np.diag([p.prior_position_m**2] * 3 + [np.deg2rad(p.prior_attitude_deg) ** 2] * 3)
        )
        Rk, tk, Pk = R, t, P_prior
        for _ in range(int(p.refine_iterations)):
            if len(rows) < p.refine_min_lines:
                break
            delta, P_post = _pose_correction(seg, ml, rows, cols, Pk, p)
            Rk = rot_exp(delta[3:]) @ Rk
            tk = tk + delta[:3]
            if tk[2] <= 0:
                break
            # the gates of the corrected pose: its posterior, with a floor for linearisation
            Pk = P_post
            ml_new = model_lines(model, camera, Rk, tk, Pk, p)
            if len(ml_new) == 0:
                break
            r2, c2, reason2 = _match(seg, ml_new, p)
            if len(r2) < len(rows) * p.refine_keep_fraction:
                break  # the correction lost the matches: keep the previous association
            ml, rows, cols, reason = ml_new, r2, c2, reason2
            R_fin, t_fin = Rk, tk
            if np.linalg.norm(delta[:3]) < 1e-5 and np.linalg.norm(delta[3:]) < 1e-5:
                break
    rejected = {r: int(np.count_nonzero(reason == r)) for r in REJECT_REASONS}
    order = np.argsort(cols, kind="stable")
    rows, cols = rows[order], cols[order]
    a, b = seg[rows, :2], seg[rows, 2:]
    # innovations w.r.t. the original prediction (the same edge/side in ml0)
    da, db, dist, ang = _pair_geometry(a, b, ml, cols)
    final_dist = dist.copy()
    sg1, sg2 = ml.sigma1[cols], ml.sigma2[cols]
    if ml is not ml0 and len(rows):
        keys0 = zip(ml0.edge_index.tolist(), ml0.side.tolist(), strict=True)
        key0 = {k: i for i, k in enumerate(keys0)}
        pairs = zip(ml.edge_index[cols].tolist(), ml.side[cols].tolist(), strict=True)
        idx0 = np.array([key0.get(k, -1) for k in pairs], np.int64)
        h = idx0 >= 0
        if h.any():
            da[h], db[h], dist[h], ang[h] = _pair_geometry(a[h], b[h], ml0, idx0[h])
            sg1[h], sg2[h] = ml0.sigma1[idx0[h]], ml0.sigma2[idx0[h]]
    ex = ml.extra_px[cols]
    s2 = p.sigma_px**2 + ex**2
    nis = 0.5 * (da**2 / (s2 + sg1**2) + db**2 / (s2 + sg2**2))
    return Association(
        det_index=rows.astype(np.int64),
        edge_index=ml.edge_index[cols],
        side=ml.side[cols],
        uv1=a.copy(),
        uv2=b.copy(),
        model_p1_t=ml.p1_t[cols],
        model_p2_t=ml.p2_t[cols],
        distance_px=dist,
        angle_deg=np.rad2deg(ang),
        nis=nis,
        n_detected=n,
        n_model=m0,
        rejected=rejected,
        sigma_px=p.sigma_px,
        extra_px=ex,
        final_distance_px=final_dist,
        correction_deg=float(np.rad2deg(np.linalg.norm(rot_log(R_fin @ R.T)))),
        correction_m=float(np.linalg.norm(t_fin - t)),
        q_c_t_refined=quat_from_dcm(R_fin),
        t_c_refined=np.array(t_fin, float),
    )


def _pair_geometry(a, b, ml: ModelLines, cols):
    """Perpendicular distances of end-points a, b (K,2) to model lines `cols`, RMS and angle."""
    o = ml.uv1[cols]
    dm = ml.uv2[cols] - o
    em = dm / np.maximum(np.linalg.norm(dm, axis=1), 1e-12)[:, None]
    nm = np.column_stack([-em[:, 1], em[:, 0]])
    da = np.sum((a - o) * nm, axis=1)
    db = np.sum((b - o) * nm, axis=1)
    ud = b - a
    ud = ud / np.maximum(np.linalg.norm(ud, axis=1), 1e-12)[:, None]
    ang = np.arctan2(
        np.abs(ud[:, 0] * em[:, 1] - ud[:, 1] * em[:, 0]), np.abs(np.sum(ud * em, axis=1))
    )
    return da, db, np.sqrt(0.5 * (da * da + db * db)), ang


def _match(seg: np.ndarray, ml: ModelLines, p: TrackParams):
    """One-to-one matching of detected segments to model lines: (rows, cols, reason (N,))."""
    n = len(seg)
    a, b = seg[:, :2], seg[:, 2:]
    dd = b - a
    Ld = np.hypot(dd[:, 0], dd[:, 1])
    ud = dd / np.maximum(Ld, 1e-12)[:, None]
    o = ml.uv1
    dm = ml.uv2 - ml.uv1
    Lm = np.hypot(dm[:, 0], dm[:, 1])
    em = dm / Lm[:, None]
    nm = np.column_stack([-em[:, 1], em[:, 0]])
    # (N, M) geometry
    ax, ay = a[:, 0:1] - o[None, :, 0], a[:, 1:2] - o[None, :, 1]
    bx, by = b[:, 0:1] - o[None, :, 0], b[:, 1:2] - o[None, :, 1]
    da = ax * nm[None, :, 0] + ay * nm[None, :, 1]
    db = bx * nm[None, :, 0] + by * nm[None, :, 1]
    dist = np.sqrt(0.5 * (da * da + db * db))
    sin = np.abs(ud[:, None, 0] * em[None, :, 1] - ud[:, None, 1] * em[None, :, 0])
    cos = np.abs(ud @ em.T)
    ang = np.arctan2(sin, cos)
    sa = ax * em[None, :, 0] + ay * em[None, :, 1]
    sb = bx * em[None, :, 0] + by * em[None, :, 1]
    lo, hi = np.minimum(sa, sb), np.maximum(sa, sb)
    mg = p.overlap_margin_px
    ov = np.clip(np.minimum(hi, Lm[None] + mg) - np.maximum(lo, -mg), 0.0, None)
    frac = ov / np.maximum(hi - lo, 1e-9)
    cover = np.clip(np.minimum(hi, Lm[None]) - np.maximum(lo, 0.0), 0.0, None) / Lm[None]
    # gates per model line
    sig_perp = np.maximum(ml.sigma1, ml.sigma2)
    dg = np.minimum(np.hypot(p.distance_gate_px, p.gate_sigma * sig_perp), p.max_distance_gate_px)
    ag = np.minimum(
        np.hypot(np.deg2rad(p.angle_gate_deg), p.gate_sigma * ml.sigma_angle),
        np.deg2rad(p.max_angle_gate_deg),
    )
    long_ = Ld >= p.min_segment_px
    ok_ang = (ang <= ag[None]) & long_[:, None]
    ok_dist = ok_ang & (dist <= dg[None])
    feas = ok_dist & (frac >= p.min_overlap)
    cost = (dist / dg[None]) ** 2 + (ang / ag[None]) ** 2 + p.coverage_weight * (1.0 - cover)
    cost = np.where(feas, cost, _BIG)

    reason = np.full(n, "", dtype=object)
    reason[~long_] = "short"
    reason[long_ & ~ok_ang.any(axis=1)] = "angle"
    reason[(reason == "") & ~ok_dist.any(axis=1)] = "distance"
    reason[(reason == "") & ~feas.any(axis=1)] = "overlap"
    # ambiguity: a second model line nearly as good (parallel edges close in the image)
    if p.ambiguity_ratio > 0 and len(ml) > 1:
        cand = reason == ""
        if cand.any():
            c = cost[cand]
            part = np.partition(c, 1, axis=1)
            c1, c2 = part[:, 0], part[:, 1]
            amb = (c2 < _BIG) & (c2 < p.ambiguity_ratio * c1 + p.ambiguity_floor)
            idx = np.flatnonzero(cand)[amb]
            reason[idx] = "ambiguous"
            cost[idx] = _BIG
    live_r = np.flatnonzero((cost < _BIG).any(axis=1))
    live_c = np.flatnonzero((cost < _BIG).any(axis=0))
    if len(live_r) and len(live_c):
        sub = cost[np.ix_(live_r, live_c)]
        if p.assignment == "hungarian":
            r, c = linear_sum_assignment(sub)
        else:
            r, c = _greedy(sub)
        rows, cols = live_r[r], live_c[c]
        good = cost[rows, cols] < _BIG
        rows, cols = rows[good], cols[good]
    else:
        rows = cols = np.zeros(0, np.int64)
    matched = np.zeros(n, bool)
    matched[rows] = True
    reason[(reason == "") & ~matched] = "duplicate"
    if p.max_lines and len(rows) > p.max_lines:
        keep = np.argsort(cost[rows, cols])[: p.max_lines]
        drop = np.setdiff1d(np.arange(len(rows)), keep)
        reason[rows[drop]] = "duplicate"
        rows, cols = rows[keep], cols[keep]
    return rows.astype(np.int64), cols.astype(np.int64), reason


def _pose_correction(seg, ml: ModelLines, rows, cols, P_prior, p: TrackParams):
    """MAP pose correction delta (6,) [dt_c, dw] (camera axes: R <- exp([dw]x) R, t <- t + dt_c)
    from matched lines (Huber IRLS) and its covariance (the same convention): minimise
    sum w (r - J delta)^2 / sigma^2 + delta^T P_prior^-1 delta."""
    o = ml.uv1[cols]
    dm = ml.uv2[cols] - o
    Lm = np.maximum(np.linalg.norm(dm, axis=1), 1e-9)
    em = dm / Lm[:, None]
    nm = np.column_stack([-em[:, 1], em[:, 0]])
    Js, rs = [], []
    for pts in (seg[rows, :2], seg[rows, 2:]):
        s = np.sum((pts - o) * em, axis=1) / Lm
        Js.append((1.0 - s)[:, None] * ml.J1[cols] + s[:, None] * ml.J2[cols])
        rs.append(np.sum((pts - o) * nm, axis=1))
    J = np.vstack(Js)
    r = np.concatenate(rs)
    sd = np.tile(np.hypot(p.sigma_px, ml.extra_px[cols]), 2)  # per residual
    Pinv = np.linalg.inv(P_prior + 1e-12 * np.eye(6))
    delta = np.zeros(6)
    H = Pinv
    for _ in range(3):
        e = np.abs(r - J @ delta) / sd
        w = np.where(e <= p.huber_k, 1.0, p.huber_k / np.maximum(e, 1e-12)) / sd**2
        H = (J.T * w) @ J + Pinv
        delta = np.linalg.solve(H, (J.T * w) @ r)
    P_post = np.linalg.inv(H)
    return delta, 0.5 * (P_post + P_post.T)


def _greedy(cost: np.ndarray):
    """Best-first one-to-one matching on a cost matrix (entries >= _BIG are infeasible)."""
    flat = np.argsort(cost, axis=None)
    flat = flat[cost.ravel()[flat] < _BIG]
    r_used = np.zeros(cost.shape[0], bool)
    c_used = np.zeros(cost.shape[1], bool)
    rows, cols = [], []
    for f in flat:
        r, c = divmod(int(f), cost.shape[1])
        if r_used[r] or c_used[c]:
            continue
        r_used[r] = c_used[c] = True
        rows.append(r)
        cols.append(c)
    return np.asarray(rows, np.int64), np.asarray(cols, np.int64)
