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
   drops a detected segment whose second-best model line is almost as close (parallel edges),
   and, as an option (off by default), a model line with a second detection almost as close
   that is not a fragment of the same edge (an edge the wireframe lacks beside it:
   `TrackParams.rival_offset_px`).
5. Data snooping (`vision.snooping`, `TrackParams.snoop_nis`): each match is predicted
   from the prior and the other matches, the worst one beyond the threshold is removed and the
   test repeated ("inconsistent"): a wrong match among few lines that the fit would absorb.
6. Each detected segment ends up associated or rejected for one reason (`REJECT_REASONS`).

Pixels: the segments and `camera` must agree; when the detector rectified the image
(`Segments.rectified`) pass `ideal_camera(camera)` (same K, no distortion). Layering: this module
uses models/camera/lines only (no navigation import); the pose covariance is a plain (6,6) array.

Parts: `track_params` (TrackParams), `model_lines` (step 1 and the gates' uncertainty),
`line_detection` (the detector of the frames: EDLines); this module holds the association
(steps 2-5) and re-exports the others' public names.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..camera import Camera
from ..errors import InputError, as_array
from ..lines import LineMeasurements, line_normals_from_pixels
from ..models import Wireframe
from ..rotations import dcm_from_quat, quat_from_dcm, rot_exp, rot_log
from .line_detection import DETECTORS, DetectParams, detect_lines, ideal_camera, stretch_contrast
from .model_lines import ModelLines, border_lines, model_lines
from .outline import SegmentSides, bright_outer_side, outline_sides
from .snooping import line_system, snoop
from .track_params import TrackParams

REJECT_REASONS = (
    "short",
    "angle",
    "distance",
    "overlap",
    "outline",
    "ambiguous",
    "duplicate",
    "inconsistent",
)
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
    t_c_refined the refined pose (= the prediction without refinement); d1_px, d2_px (K,) the
    signed distances of the two end-points to the predicted line and pred_sigma1_px,
    pred_sigma2_px (K,) their predicted 1-sigma from the pose covariance (`nis_at`).
    n_detected, n_model (visible model lines), rejected {reason: count} over the detected
    segments (each unassociated segment has exactly one reason), n_model_unmatched;
    predicted: the visible model lines at the prediction (ModelLines, n_model rows); refined:
    those at the refined pose (its gates from the refinement's covariance);
    rival_edge_index: the model edges left unmatched by the rival-detection test
    (`TrackParams.rival_offset_px`): seen, but ambiguously, so neither a match nor a miss.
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
    d1_px: np.ndarray | None = None
    d2_px: np.ndarray | None = None
    pred_sigma1_px: np.ndarray | None = None
    pred_sigma2_px: np.ndarray | None = None
    predicted: ModelLines | None = None
    rival_edge_index: np.ndarray | None = None
    refined: ModelLines | None = None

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

    def nis_at(self, sigma_px: float) -> np.ndarray:
        """The lines' NIS (K,) with the end-point noise sigma_px instead of sigma_px of the
        association (thin edges keep their extra_px): 0.5 (d1^2 / (s^2 + s1^2) + d2^2 / (s^2 +
        s2^2)), s^2 = sigma_px^2 + extra_px^2, s1, s2 the predicted sigmas. The measurement
        noise a filter that weighs the lines at sigma_px claims (its innovation covariance)."""
        if self.d1_px is None or self.pred_sigma1_px is None:
            raise InputError("this Association has no end-point distances (nis_at)")
        extra = np.zeros(len(self)) if self.extra_px is None else self.extra_px
        s2 = float(sigma_px) ** 2 + extra**2
        return _line_nis(self.d1_px, self.d2_px, s2, self.pred_sigma1_px, self.pred_sigma2_px)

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
            d1_px=z1.copy(), d2_px=z1.copy(), pred_sigma1_px=z1.copy(), pred_sigma2_px=z1.copy(),
        )  # fmt: skip


def _line_nis(d1, d2, s2, sg1, sg2) -> np.ndarray:
    """A line's NIS: the mean over its two end-points of d^2 / (s2 + predicted sigma^2), s2 the
    end-point noise variance (`Association.nis`, `nis_at`)."""
    return 0.5 * (d1**2 / (s2 + sg1**2) + d2**2 / (s2 + sg2**2))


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
    sides: SegmentSides | None = None,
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

    While the gates are wide, the model lines just outside the frame (`border_lines`,
    `params.border_margin_px`) compete in the ambiguity test: a detection near the border
    that one of them explains about as well is not matched.

    `sides` (the intensities beside the segments, `outline.segment_sides`; given when space is
    behind the target) turns on the outline test (`outline`, `params.outline_probe_px`): a
    model edge on the target's outline is not matched to a detection whose outer side is bright.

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
        return replace(Association.empty(n, m0, rejected, p.sigma_px), predicted=ml0)
    ml = ml0
    if sides is not None and len(sides.dn) != n:
        raise InputError(f"sides: {len(sides.dn)} rows for {n} segments (outline.segment_sides)")
    test = sides is not None and p.outline_probe_px > 0

    def outline(ml_k, R_k, t_k):  # the outline test's inputs at a pose, or None (off)
        if not test:
            return None
        return sides, outline_sides(model, camera, R_k, t_k, ml_k, p.outline_probe_px)

    def border(ml_k, R_k, t_k, P_k):  # the lines just outside the frame, or None
        if p.border_margin_px <= 0 or p.ambiguity_ratio <= 0 or P_k is None:
            return None
        # a pose known to a fraction of the base gate (a converged track) puts no line off
        # the frame that is inside it; skipped there (it costs a second visibility pass)
        if p.gate_sigma * max(ml_k.sigma1.max(), ml_k.sigma2.max()) < p.distance_gate_px:
            return None
        return border_lines(model, camera, R_k, t_k, P_k, p, ml_k, p.border_margin_px)

    rows, cols, reason, rivals = _match(seg, ml, p, outline(ml, R, t), border(ml, R, t, P))
    P_prior = (
        P
        if P is not None
        else np.diag([p.prior_position_m**2] * 3 + [np.deg2rad(p.prior_attitude_deg) ** 2] * 3)
    )
    rows, cols = _snoop(seg, ml, rows, cols, reason, P_prior, None, p)
    R_fin, t_fin = R, t
    if p.refine_iterations > 0:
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
            r2, c2, reason2, rivals2 = _match(
                seg, ml_new, p, outline(ml_new, Rk, tk), border(ml_new, Rk, tk, Pk)
            )
            offset = np.r_[tk - t, rot_log(Rk @ R.T)]  # this pose from the prediction
            r2, c2 = _snoop(seg, ml_new, r2, c2, reason2, P_prior, offset, p)
            if len(r2) < len(rows) * p.refine_keep_fraction:
                break  # the correction lost the matches: keep the previous association
            ml, rows, cols, reason, rivals = ml_new, r2, c2, reason2, rivals2
            R_fin, t_fin = Rk, tk
            if np.linalg.norm(delta[:3]) < 1e-5 and np.linalg.norm(delta[3:]) < 1e-5:
                break
    rejected = {r: int(np.count_nonzero(reason == r)) for r in REJECT_REASONS}
    order = np.argsort(cols, kind="stable")
    rows, cols = rows[order], cols[order]
    a, b = seg[rows, :2], seg[rows, 2:]
    # innovations w.r.t. the original prediction (the same edge/side in ml0)
    da, db, _, ang = _pair_geometry(a, b, ml, cols)
    side, p1_t, p2_t, ex, shift = _thin_sides(ml, cols, da, db, p)
    final_dist = np.sqrt(0.5 * ((da - shift) ** 2 + (db - shift) ** 2))
    sg1, sg2 = ml.sigma1[cols], ml.sigma2[cols]
    if ml is not ml0 and len(rows):
        keys0 = zip(ml0.edge_index.tolist(), ml0.side.tolist(), strict=True)
        key0 = {k: i for i, k in enumerate(keys0)}
        pairs = zip(ml.edge_index[cols].tolist(), ml.side[cols].tolist(), strict=True)
        idx0 = np.array([key0.get(k, -1) for k in pairs], np.int64)
        h = idx0 >= 0
        if h.any():
            da[h], db[h], _, ang[h] = _pair_geometry(a[h], b[h], ml0, idx0[h])
            sg1[h], sg2[h] = ml0.sigma1[idx0[h]], ml0.sigma2[idx0[h]]
    # a thin edge moved to its silhouette: the distances to that line
    da, db = da - shift, db - shift
    dist = np.sqrt(0.5 * (da * da + db * db))
    nis = _line_nis(da, db, p.sigma_px**2 + ex**2, sg1, sg2)
    return Association(
        det_index=rows.astype(np.int64),
        edge_index=ml.edge_index[cols],
        side=side,
        uv1=a.copy(),
        uv2=b.copy(),
        model_p1_t=p1_t,
        model_p2_t=p2_t,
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
        d1_px=da,
        d2_px=db,
        pred_sigma1_px=np.asarray(sg1, float),
        pred_sigma2_px=np.asarray(sg2, float),
        predicted=ml0,
        rival_edge_index=ml.edge_index[rivals],
        refined=ml,
    )


def _thin_sides(ml: ModelLines, cols, da, db, p: TrackParams):
    """The silhouette side of the thin edges among the matches `cols` (TrackParams.thin_edges):
    a match whose detected end-points lie on average more than thin_side_fraction * r f / z off
    the axis (da, db: their signed distances along the line's image normal at the final pose) is
    moved to the silhouette on that side. Returns side (K,) (0, or -1/+1 for a thick or moved
    thin line), the model line p1_t, p2_t (K,3), the end-point noise extra_px (K,) and the image
    shift (K,) of the moved lines (px, along the normal; 0 for the others)."""
    side = ml.side[cols].copy()
    p1_t, p2_t, ex = ml.p1_t[cols].copy(), ml.p2_t[cols].copy(), ml.extra_px[cols].copy()
    shift = np.zeros(len(cols))
    if p.thin_edges != "sides" or ml.thin_shift_px is None or len(cols) == 0:
        return side, p1_t, p2_t, ex, shift
    sh = ml.thin_shift_px[cols]
    off = 0.5 * (da + db)
    snap = (np.abs(sh) > 0) & (np.abs(off) > p.thin_side_fraction * np.abs(sh))
    s = np.where(snap, np.sign(off * sh), 0.0)
    p1_t += s[:, None] * ml.thin_off_t[cols]
    p2_t += s[:, None] * ml.thin_off_t[cols]
    side[snap] = s[snap].astype(np.int64)
    ex[snap] = p.thin_side_extra * np.abs(sh[snap])
    return side, p1_t, p2_t, ex, s * sh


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


def _geometry(a, b, ud, ml: ModelLines, p: TrackParams):
    """(N, M) geometry of segments (end-points a, b, unit directions ud) against
    model lines `ml`: signed end-point distances da, db along the line normals, their RMS, the
    angle, the fraction of each segment on the (extended) model segment, the fraction of each
    model segment covered, the distance and angle gates (M,), the line normals (M, 2)."""
    o = ml.uv1
    dm = ml.uv2 - ml.uv1
    Lm = np.hypot(dm[:, 0], dm[:, 1])
    em = dm / Lm[:, None]
    nm = np.column_stack([-em[:, 1], em[:, 0]])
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
    return da, db, dist, ang, frac, cover, dg, ag, nm


def _border_cost(a, b, ud, Ld, border: ModelLines | None, p: TrackParams) -> np.ndarray:
    """(N, B) cost of the segments against the lines just outside the frame (`border_lines`),
    gated like any line, without the coverage term (most of such a line lies off the image):
    what the ambiguity test compares a match with; _BIG where not feasible."""
    if border is None or len(border) == 0:
        return np.full((len(a), 0), _BIG)
    _, _, dist, ang, frac, _, dg, ag, _ = _geometry(a, b, ud, border, p)
    feas = (ang <= ag[None]) & (dist <= dg[None]) & (frac >= p.min_overlap)
    feas &= (Ld >= p.min_segment_px)[:, None]
    return np.where(feas, (dist / dg[None]) ** 2 + (ang / ag[None]) ** 2, _BIG)


def _match(seg: np.ndarray, ml: ModelLines, p: TrackParams, outline=None, border=None):
    """One-to-one matching of detected segments to model lines: (rows, cols, reason (N,),
    the model lines the rival-detection test left unmatched); `outline` (the segments'
    `SegmentSides`, the model lines' outer sides) the outline test's inputs, or None; `border`
    the model lines just outside the frame (`border_lines`), or None: they compete in the
    ambiguity test but are never matched."""
    n = len(seg)
    a, b = seg[:, :2], seg[:, 2:]
    dd = b - a
    Ld = np.hypot(dd[:, 0], dd[:, 1])
    ud = dd / np.maximum(Ld, 1e-12)[:, None]
    da, db, dist, ang, frac, cover, dg, ag, nm = _geometry(a, b, ud, ml, p)
    long_ = Ld >= p.min_segment_px
    ok_ang = (ang <= ag[None]) & long_[:, None]
    ok_dist = ok_ang & (dist <= dg[None])
    feas = ok_dist & (frac >= p.min_overlap)
    outlined = np.zeros(n, bool)
    if outline is not None and outline[1].any():
        # the outline test: an outline edge is dark on its outer side (`outline`)
        bright = bright_outer_side(ud, nm, *outline)
        outlined = feas.any(axis=1) & ~(feas & ~bright).any(axis=1)
        feas &= ~bright
    cost = (dist / dg[None]) ** 2 + (ang / ag[None]) ** 2 + p.coverage_weight * (1.0 - cover)
    cost = np.where(feas, cost, _BIG)

    reason = np.full(n, "", dtype=object)
    rival_cols = np.zeros(0, np.int64)
    reason[~long_] = "short"
    reason[long_ & ~ok_ang.any(axis=1)] = "angle"
    reason[(reason == "") & ~ok_dist.any(axis=1)] = "distance"
    reason[(reason == "") & outlined] = "outline"
    reason[(reason == "") & ~feas.any(axis=1)] = "overlap"
    # ambiguity: a second model line nearly as good (parallel edges close in the image)
    # or a model line just outside the frame (`border_lines`), which a pose a few pixels off
    # puts inside it (roe3 seed 2504: a panel's lower edge took its upper edge's line at the
    # image border, 8 px off, in three initiation fixes in a row: the range 0.07-0.15 m off)
    cb = _border_cost(a, b, ud, Ld, border, p)
    if p.ambiguity_ratio > 0 and len(ml) + cb.shape[1] > 1:
        cand = reason == ""
        if cand.any():
            c = cost[cand]
            best = np.argmin(c, axis=1)
            c1 = c[np.arange(len(c)), best]
            others = np.hstack([c, cb[cand]])
            others[np.arange(len(c)), best] = _BIG
            c2 = others.min(axis=1)
            amb = (c2 < _BIG) & (c2 < p.ambiguity_ratio * c1 + p.ambiguity_floor)
            idx = np.flatnonzero(cand)[amb]
            reason[idx] = "ambiguous"
            cost[idx] = _BIG
    # rival detections: a model line with two feasible detections that are not fragments of
    # one edge (their mean offsets from it differ by more than rival_offset_px) and nearly as
    # good (the same ratio test) is not matched: an edge the wireframe lacks beside it (a
    # solar-cell gap, a panel's second face, a material boundary) would otherwise be taken for
    # it whenever it lies nearer the prediction, and hold a wrong pose in a weakly observed
    # direction (intermediate_axis_b seed 3602: a cell gap 8 px inside the panel's rim)
    if p.rival_offset_px > 0 and n > 1:
        off = 0.5 * (da + db)
        live = cost < _BIG
        best = np.argmin(cost, axis=0)
        m_idx = np.arange(cost.shape[1])
        c1 = cost[best, m_idx]
        apart = np.abs(off - off[best, m_idx][None]) > p.rival_offset_px
        c2 = np.where(live & apart, cost, _BIG).min(axis=0)
        amb_c = (c1 < _BIG) & (c2 < _BIG) & (c2 < p.ambiguity_ratio * c1 + p.ambiguity_floor)
        amb_c &= ml.extra_px == 0  # a thin edge's two sides are both expected (`_thin_sides`)
        rival_cols = np.flatnonzero(amb_c)
        if amb_c.any():
            had = live.any(axis=1)
            # the competing detections go too: one of them is an edge the wireframe lacks, and
            # it would otherwise be assigned to a worse, still feasible neighbour (measured on
            # tumble_c, same predictions: 4.0 % of the matches > 3 px off at the truth, 3.2 %
            # with the line left out, 2.8 % with its detections too)
            cost[:, amb_c] = _BIG
            cost[live[:, amb_c].any(axis=1)] = _BIG
            reason[(reason == "") & had & ~(cost < _BIG).any(axis=1)] = "ambiguous"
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
    return rows.astype(np.int64), cols.astype(np.int64), reason, rival_cols


def _pose_correction(seg, ml: ModelLines, rows, cols, P_prior, p: TrackParams):
    """MAP pose correction delta (6,) [dt_c, dw] (camera axes: R <- exp([dw]x) R, t <- t + dt_c)
    from matched lines (Huber IRLS) and its covariance (the same convention): minimise
    sum w (r - J delta)^2 / sigma^2 + delta^T P_prior^-1 delta."""
    J3, r2, sd1 = line_system(seg, ml, rows, cols, p.sigma_px)
    J = np.concatenate([J3[:, 0], J3[:, 1]])
    r = np.concatenate([r2[:, 0], r2[:, 1]])
    sd = np.tile(sd1, 2)  # per residual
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


def _snoop(seg, ml: ModelLines, rows, cols, reason, P0, offset, p: TrackParams):
    """The matches (rows, cols) less those data snooping finds inconsistent with the prior
    (P0, centred `offset` from this pose) and the other matches (`vision.snooping`); their
    segments' reason becomes "inconsistent"."""
    if p.snoop_nis <= 0 or len(rows) <= 3:
        return rows, cols
    J, r, sd = line_system(seg, ml, rows, cols, p.sigma_px)
    bad = snoop(J, r, sd, P0, p.snoop_nis, len(rows) // 3, offset)
    if not len(bad):
        return rows, cols
    reason[rows[bad]] = "inconsistent"
    keep = np.setdiff1d(np.arange(len(rows)), bad)
    return rows[keep], cols[keep]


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
