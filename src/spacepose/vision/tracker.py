"""The image tracker of the loop as two pure functions over the vision code.

    det = detect(image, camera, params)                       # lines of one frame, once
    res = track(det, q_c_t, t_c, P_pose, camera, model, params)   # -> TrackResult
    hyps = initialize(image, camera, model, params)           # -> [PoseHypothesis], best first
    d = discriminate(image, camera, model, pose_a, pose_b)    # -> Discrimination (flips)

Pose covariances are (6, 6) over [t_c (m, camera axes), rotation error about the camera axes
(rad)] with a LEFT perturbation, R_true = exp([dw]x) R_c_t, t_true = t_c + dt (the filter's
`navigation.mekf.pose_covariance_camera` convention). `track` associates the detected lines with
the model projected from the predicted pose (`vision.tracking.associate`, gates from P_pose),
refines the pose from the matches and returns the residuals, the refined pose with its
covariance (the prior P_pose plus the information of the matched lines) and the quality
figures; `initialize` runs the single-image initialiser (`vision.initialize_pose`) and returns
its answer and its distinct alternatives (flips flagged) validated by `track` at their pose;
`discriminate` weighs two poses on the image edges where they differ (the hypothesis test of
parallel filters: a pose and its flip explain the shared lines equally well).
No state, no truth: the track manager (navigation.track_manager) decides what to do with them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..camera import Camera, project_ideal
from ..errors import AmbiguousPose, InputError, NoPoseFound, SpaceposeError, as_array
from ..models import lit_edges
from ..rotations import dcm_from_quat
from .edges import REF_DIAG_PX, load_image, rectify_image
from .line_detection import check_roi
from .outline import SegmentSides, segment_sides
from .pose_init import InitParams, initialize_pose
from .snooping import jackknife_covariance, line_system
from .tracking import (
    Association,
    DetectParams,
    TrackParams,
    associate,
    detect_lines,
    ideal_camera,
    model_lines,
)
from .verify import VerifyParams, build_evidence, discriminative_scores, refine_dense

__all__ = [
    "Detections",
    "InitOutcome",
    "PoseHypothesis",
    "TrackResult",
    "TrackerParams",
    "Discrimination",
    "detect",
    "detection_roi",
    "detections_in_box",
    "discriminate",
    "initialize",
    "pose_distance",
    "track",
]


@dataclass(frozen=True)
class TrackerParams:
    """Tracker options.

    detect / track / init: line detection, association and pose-initialisation parameters.
    min_lines: fewer associated lines -> the frame gives no measurement.
    init_min_lines / init_max_rms_px: a pose hypothesis is valid when `track` at its pose
        associates at least that many lines with at most this RMS distance (refined pose).
    init_sigma_pos_m / init_sigma_att_deg: 1-sigma of a hypothesis whose initialiser gives no
        covariance (camera axes; the range is the third).
    max_hypotheses: hypotheses returned by `initialize` (the answer and its best distinct
        alternatives, flips included).
    flip_deg: an alternative farther than this from the answer is a flip.
    init_ambiguous: an ambiguous initialisation (`errors.AmbiguousPose`: the best pose and its
        flip score alike, every other pose excluded) gives its two poses as hypotheses, the
        best first, instead of none; the loop's hypothesis test then decides between them.
    ll_gate_nis / detection_probability: the track score of TrackResult.log_likelihood: a
        matched line gains 0.5 (ll_gate_nis - NIS) (0 at the gate), a visible model line
        without a match costs -log(1 - detection_probability) (not one the rival-detection test
        left out: it was seen, ambiguously, and a pose on real edges beside unmodelled ones,
        a panel's cell gaps, must not lose to a flip whose lines fall on nothing).
    detection_probability_unlit: the same for a visible model line that the Sun does not
        light (`models.lit_edges`) when the frame's lighting is known and space is behind the
        target (`detect(..., sun_c=, dark_background=True)`): such an edge between a shadowed
        face and the black sky leaves no trace, so missing it says little about the pose
        (the aspect-dependent detection probability of MHT, Blackman & Popoli 1999 sec. 6.2).
        None: every visible line costs the same.
    """

    detect: DetectParams = DetectParams()
    track: TrackParams = TrackParams()
    # the view-sphere fallback of pose initialization is off in the loop: it costs ~1.5 s on
    # each refused attempt and the loop tries again on the next frame (not measured in the loop).
    # The range prior is that of any target this camera resolves (1.5-30 m), not a scenario's:
    # (1.5, 8) m, roe3's, refused or misplaced every pose of roe1's 10 m (docs/images_loop.md)
    # With space behind the target, a frame without an answer is tried again with its dark end
    # stretched (the shadowed faces' outline): nutating_spin's first frames, one lit face of a
    # back-lit target, went from 0 of 8 answered to 8 of 8 right (docs/pose_init.md)
    # An ambiguous pair starts at the confidence 0.7 of one answer: each of its poses becomes a
    # parallel filter that the hypothesis test confirms or drops (InitParams' 0.99 is for a
    # caller that takes the pair as the answer: docs/pose_init.md, "Ambiguous pairs"), and
    # an answer its fit leaves loose (max_sigma_*) is taken with that covariance, not refused:
    # the initiation's batch fit over several frames weighs it (not measured in the loop)
    init: InitParams = InitParams(
        range_m=(1.5, 30.0), range_slack=0.1, max_outside_fraction=0.8, max_border_contact=1.0,
        n_view_refine=0, dark_stretch_dn=8.0, pair_min_confidence=0.7,
        max_sigma_range_fraction=0.0, max_sigma_att_deg=0.0,
    )  # fmt: skip
    min_lines: int = 2
    init_min_lines: int = 5
    init_max_rms_px: float = 1.5
    init_sigma_pos_m: tuple = (0.02, 0.02, 0.10)
    init_sigma_att_deg: tuple = (2.0, 2.0, 2.0)
    max_hypotheses: int = 3
    flip_deg: float = 120.0
    init_ambiguous: bool = True
    ll_gate_nis: float = 9.0
    detection_probability: float = 0.5
    detection_probability_unlit: float | None = 0.05

    def __post_init__(self):
        if int(self.min_lines) < 1 or int(self.init_min_lines) < 1:
            raise InputError("TrackerParams.min_lines and init_min_lines must be >= 1")
        if int(self.max_hypotheses) < 1:
            raise InputError("TrackerParams.max_hypotheses must be >= 1")
        if not 0.0 < float(self.detection_probability) < 1.0:
            raise InputError("TrackerParams.detection_probability must be in (0, 1)")
        pu = self.detection_probability_unlit
        if pu is not None and not 0.0 <= float(pu) < 1.0:
            raise InputError("TrackerParams.detection_probability_unlit must be in [0, 1) or None")
        for name in ("init_sigma_pos_m", "init_sigma_att_deg"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or np.any(~np.isfinite(v)) or np.any(v <= 0):
                raise InputError(f"TrackerParams.{name} must be 3 positive numbers")

    @property
    def init_covariance(self) -> np.ndarray:
        """(6, 6) covariance of a hypothesis without its own."""
        s = np.concatenate(
            [np.asarray(self.init_sigma_pos_m, float), np.deg2rad(self.init_sigma_att_deg)]
        )
        return np.diag(s * s)


@dataclass(frozen=True, eq=False)
class Detections:
    """Line segments (N, 4) [u1, v1, u2, v2] of one frame in the pixels of `camera` (the ideal
    camera of a rectified image) and the time the detection took; the frame's lighting as the
    servicer knows it: `sun_c` the unit Sun direction (camera axes; its attitude and the
    ephemeris) and `dark_background` (space, not the Earth, behind the target), or None;
    `sides` the intensities beside the segments for the association's outline test
    (`vision.outline`; with dark_background and TrackParams.outline_probe_px > 0); `roi` the
    part of the frame searched (u0, v0, u1, v1) pixels, or None (the whole frame)."""

    segments: np.ndarray
    camera: Camera
    seconds: float = 0.0
    sun_c: np.ndarray | None = None
    dark_background: bool = False
    sides: SegmentSides | None = None
    roi: tuple | None = None

    def __len__(self) -> int:
        return len(self.segments)


def detect(
    image: np.ndarray,
    camera: Camera,
    params: TrackerParams = TrackerParams(),
    sun_c=None,
    dark_background: bool = False,
    roi=None,
):
    """Detections of a uint8 image (`vision.tracking.detect_lines`), with the frame's lighting
    (`Detections.sun_c`, `dark_background`) when known, and with a dark background the
    intensities beside the segments (`Detections.sides`) when the outline test is on. With
    `roi` (u0, v0, u1, v1) pixels only that part of the frame is searched (`detection_roi`)."""
    t0 = time.perf_counter()
    if roi is not None:
        roi = check_roi(roi, camera.width, camera.height)
    seg, cam = detect_lines(image, camera, params.detect, roi)
    sun = None
    if sun_c is not None:
        sun = as_array(sun_c, (3,), "sun_c")
        n = float(np.linalg.norm(sun))
        sun = sun / n if n > 0 else None
    sides = None
    probe = float(params.track.outline_probe_px)
    if dark_background and probe > 0 and len(seg):
        gray = load_image(image)
        if cam is not camera:  # segments in the ideal pixels of the rectified image
            gray, _ = rectify_image(gray, camera)
        sides = segment_sides(gray, seg, probe)
    dt = time.perf_counter() - t0
    return Detections(seg, cam, dt, sun, bool(dark_background), sides, roi)


def detection_roi(
    model, camera: Camera, q_c_t, t_c, P_pose, pad_px: float, max_area_fraction: float = 1.0
) -> tuple | None:
    """The part of the frame (u0, v0, u1, v1) pixels where the target's lines can be at the
    predicted pose (q_c_t, t_c) with its (6, 6) covariance P_pose [t_c, rotation about the
    camera axes]: the box of the projected model vertices, padded by `pad_px` plus the 3-sigma
    image motion of the model's farthest vertex (fx (3 sigma_t + 3 sigma_w r) / z, r its distance
    from the model's origin, about which the attitude error turns it; z the nearest vertex
    depth). None (search the whole frame) when a
    vertex is behind the camera, the pose or covariance is not finite, or the box covers more
    than `max_area_fraction` of the image."""
    q = np.asarray(q_c_t, float)
    t = np.asarray(t_c, float)
    P = np.asarray(P_pose, float)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t)) and np.all(np.isfinite(P))):
        return None
    V = np.asarray(model.vertices, float)
    Xc = V @ dcm_from_quat(q / np.linalg.norm(q)).T + t
    z = float(Xc[:, 2].min())
    if z <= 1e-3:
        return None
    uv = project_ideal(camera.K, Xc)
    d = np.clip(np.diag(P), 0.0, None)
    r = float(np.linalg.norm(V, axis=1).max())
    motion = camera.fx * (3.0 * math.sqrt(d[:3].max()) + 3.0 * math.sqrt(d[3:].max()) * r) / z
    pad = float(pad_px) + motion
    lo, hi = uv.min(axis=0) - pad, uv.max(axis=0) + pad
    w, h = camera.width, camera.height
    lo = np.maximum(lo, 0.0)
    hi = np.minimum(hi, [w, h])
    if np.any(hi - lo < 2.0):
        return None
    if (hi - lo).prod() > max_area_fraction * w * h:
        return None
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


@dataclass(frozen=True, eq=False)
class TrackResult:
    """What one frame says about a predicted pose.

    association: the matches (vision.tracking.Association: residuals `distance_px`, `nis`
    w.r.t. the prediction, rejections by reason); q_c_t, t_c, cov: the refined pose and its
    covariance (left perturbation, see the module docstring); log_likelihood: the frame's
    track score (the log-likelihood ratio of the hypothesis against "every detection is
    clutter", Blackman & Popoli 1999 sec. 6.2, with the clutter density set so that a match at
    the gate scores 0): sum over the matched lines of 0.5 (g - min(nis, g)), g = ll_gate_nis,
    plus log(1 - P_d) per visible model line without a match (P_d = detection_probability).
    A pose that predicts fewer visible lines gains nothing from it (the hypothesis test of
    parallel filters); seconds: association time; information: (6, 6) the matched lines'
    information at the refined pose (cov = (P_pose^-1 + information)^-1); prior_cov: the
    prediction's P_pose it was refined with (`lines_fix`).
    """

    association: Association
    q_c_t: np.ndarray
    t_c: np.ndarray
    cov: np.ndarray
    log_likelihood: float
    seconds: float = 0.0
    information: np.ndarray | None = None
    prior_cov: np.ndarray | None = None

    def lines_fix(self, prior_weight: float = 0.04) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A pose fix weighted by the lines' own information, (q_c_t, t_c, cov): the
        refinement is a MAP estimate with the prediction as prior, so the covariance of
        consecutive refined poses holds the information of the predictions they came from; a
        batch that takes them as independent measurements (track initiation) counts it again
        and again and becomes over-confident where the lines say little (the range, with four
        lines). The covariance is the lines' alone, (H + w P^-1)^-1 (H their information, P
        the prediction's covariance; the small prior weight w keeps the directions the lines
        do not fix finite, at 1/sqrt(w) times the prediction's sigma), scaled like
        `fix_covariance`. The pose stays the refined one: the lines' own estimate would
        multiply the refinement's step by up to 1/w along those directions (and with it any
        effect of the robust weights; tried: a re-initiated track 0.3-0.6 m off in range),
        while the refined pose errs there by at most the prediction's error, which the wider
        covariance covers."""
        if self.prior_cov is None or self.information is None or not len(self.association):
            return self.q_c_t, self.t_c, self.fix_covariance()
        P = self.prior_cov
        A = self.information + float(prior_weight) * np.linalg.inv(P + 1e-15 * np.eye(6))
        try:
            cov = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return self.q_c_t, self.t_c, self.fix_covariance()
        return self.q_c_t, self.t_c, 0.5 * (cov + cov.T) * self._variance_factor()

    def jackknife_covariance(self, prior_weight: float = 0.04) -> np.ndarray:
        """(6, 6) jackknife covariance of the refined pose over its matched lines
        (`vision.snooping.jackknife_covariance`, the prior as in `lines_fix`): how far the pose
        moves when one line is left out. Zeros without a refinement or with < 3 lines."""
        a = self.association
        if self.prior_cov is None or a.refined is None or len(a) < 3:
            return np.zeros((6, 6))
        J, r, sd = _refined_system(a, a.refined)
        P = self.prior_cov / max(float(prior_weight), 1e-12)
        return jackknife_covariance(J, r, sd, P)

    @property
    def n_associated(self) -> int:
        return len(self.association)

    @property
    def n_model(self) -> int:
        return self.association.n_model

    @property
    def residuals_px(self) -> np.ndarray:
        return self.association.distance_px

    @property
    def rms_px(self) -> float:
        return self.association.rms_distance_px

    @property
    def refined_rms_px(self) -> float:
        return self.association.refined_rms_px

    @property
    def mean_nis(self) -> float:
        return self.association.mean_nis

    def measurements(self, camera: Camera, sigma_px: float | None = None):
        """Line-normal measurements of the matches for the filter (Association.measurements)."""
        return self.association.measurements(camera, sigma_px)

    def valid_fix(self, params: TrackerParams, max_rms_px: float | None = None) -> bool:
        """Enough lines (init_min_lines), well fitted at the refined pose (at most max_rms_px,
        default init_max_rms_px): the refined pose is a pose fix."""
        a = self.association
        rms = params.init_max_rms_px if max_rms_px is None else max_rms_px
        return len(a) >= params.init_min_lines and a.refined_rms_px <= rms

    def fix_covariance(self) -> np.ndarray:
        """`cov` scaled by the a-posteriori variance factor (refined RMS / sigma_px)^2 when the
        lines fit worse than their noise (a pose fix's covariance)."""
        return self.cov * self._variance_factor()

    def _variance_factor(self) -> float:
        """max(1, (refined RMS / sigma_px)^2), 1 when the RMS is undefined (no lines)."""
        f = self.refined_rms_px / self.association.sigma_px
        return max(1.0, f * f) if np.isfinite(f) else 1.0


def _check_pose_cov(P) -> np.ndarray:
    P = as_array(P, (6, 6), "P_pose")
    if not np.allclose(P, P.T, atol=1e-12 * max(1.0, float(np.abs(P).max()))):
        raise InputError("P_pose must be symmetric")
    return P


def _refined_system(assoc: Association, ml):
    """The matched lines' linearised system at the refined pose (`vision.snooping.line_system`
    on the model lines `ml` there; a thin edge moved to a side found by its axis, a match
    without its model line left out): J (K, 2, 6), r (K, 2) px, sd (K,) the end-point noise
    Association.line_sigma_px."""
    key = {k: j for j, k in enumerate(zip(ml.edge_index.tolist(), ml.side.tolist(), strict=True))}
    pairs = zip(assoc.edge_index.tolist(), assoc.side.tolist(), strict=True)
    cols = np.array([key.get((e, sd), key.get((e, 0), -1)) for e, sd in pairs], np.int64)
    ok = cols >= 0
    seg = np.hstack([assoc.uv1, assoc.uv2])[ok]
    J, r, _ = line_system(seg, ml, np.arange(len(seg)), cols[ok], 1.0)
    return J, r, assoc.line_sigma_px()[ok]


def _line_information(assoc: Association, model, camera: Camera, params: TrackParams):
    """(6, 6) information of the matched lines' perpendicular distances at the refined pose
    (end-points interpolated along the model line, end-point noise Association.line_sigma_px)."""
    if len(assoc) == 0 or assoc.q_c_t_refined is None:
        return np.zeros((6, 6))
    ml = assoc.refined  # the lines at the refined pose (their Jacobians need no covariance)
    if ml is None:
        R = dcm_from_quat(assoc.q_c_t_refined)
        ml = model_lines(model, camera, R, assoc.t_c_refined, None, params)
    J, _, sd = _refined_system(assoc, ml)
    Jw = J / sd[:, None, None]
    return np.einsum("kai,kaj->ij", Jw, Jw)


def track(
    frame,
    q_c_t,
    t_c,
    P_pose,
    camera: Camera,
    model,
    params: TrackerParams = TrackerParams(),
) -> TrackResult:
    """Associate the lines of `frame` (a uint8 image or its `Detections`) with `model` seen from
    the predicted pose (q_c_t, t_c) with covariance P_pose (6, 6), and refine the pose.

    Never raises for an image without lines (zero matches, the prediction and P_pose returned);
    InputError for malformed inputs."""
    det = frame if isinstance(frame, Detections) else detect(frame, camera, params)
    q = as_array(q_c_t, (4,), "q_c_t")
    t = as_array(t_c, (3,), "t_c")
    P = _check_pose_cov(P_pose)
    t0 = time.perf_counter()
    sides = det.sides if det.dark_background else None
    a = associate(det.segments, model, det.camera, q, t, P, params.track, sides)
    H = None
    if a.q_c_t_refined is not None and len(a):
        H = _line_information(a, model, det.camera, params.track)
        cov = np.linalg.inv(np.linalg.inv(P + 1e-15 * np.eye(6)) + H)
        q_ref, t_ref = np.asarray(a.q_c_t_refined, float), np.asarray(a.t_c_refined, float)
    else:
        cov, q_ref, t_ref = P.copy(), q / np.linalg.norm(q), t.copy()
    g = float(params.ll_gate_nis)
    ll = 0.5 * float((g - np.minimum(a.nis, g)).sum())
    n_miss, n_unlit = _misses(a, model, q, t, det, params)
    ll += math.log1p(-float(params.detection_probability)) * n_miss
    if n_unlit:
        ll += math.log1p(-float(params.detection_probability_unlit)) * n_unlit
    dt = time.perf_counter() - t0
    return TrackResult(a, q_ref, t_ref, 0.5 * (cov + cov.T), ll, dt, H, P.copy())


def _misses(a: Association, model, q, t, det: Detections, params: TrackerParams):
    """(lit, unlit) visible model lines at the prediction without a match: all lit unless the
    frame's lighting is known, space is behind the target and detection_probability_unlit is
    set (`models.lit_edges` at the predicted pose)."""
    rival = np.zeros(0, np.int64) if a.rival_edge_index is None else a.rival_edge_index
    n_miss = max(a.n_model - len(a) - len(rival), 0)  # a rival-test line is seen: no miss
    ml = a.predicted
    if (
        params.detection_probability_unlit is None
        or det.sun_c is None
        or not det.dark_background
        or ml is None
        or n_miss == 0
    ):
        return n_miss, 0
    R = dcm_from_quat(q / np.linalg.norm(q))
    mid_c = (0.5 * (ml.p1_t + ml.p2_t)) @ R.T + t
    lit = lit_edges(model, R, t, R.T @ det.sun_c, ml.edge_index, mid_c)
    # matched lines per model edge (a thin part has two silhouette lines on one edge)
    n_e = int(max(ml.edge_index.max(initial=-1), np.max(a.edge_index, initial=-1))) + 1
    n_e = max(n_e, int(np.max(rival, initial=-1)) + 1)
    left = np.bincount(ml.edge_index, minlength=n_e) - np.bincount(a.edge_index, minlength=n_e)
    left = np.maximum(left - np.bincount(rival, minlength=n_e), 0)
    lit_e = np.zeros(n_e, bool)
    lit_e[ml.edge_index[lit]] = True
    n_lit = int(left[lit_e].sum())
    return n_lit, int(left[~lit_e].sum())


def pose_distance(q1, t1, q2, t2) -> tuple[float, float]:
    """(rotation angle (deg), translation distance (m)) between two poses."""
    R = dcm_from_quat(np.asarray(q1, float)) @ dcm_from_quat(np.asarray(q2, float)).T
    ang = math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    return ang, float(np.linalg.norm(np.asarray(t1, float) - np.asarray(t2, float)))


@dataclass(frozen=True, eq=False)
class PoseHypothesis:
    """One pose of `initialize`: q_c_t, t_c, cov (6, 6, left perturbation), score (the
    initialiser's; the answer's confidence when it has one), flip (farther than
    TrackerParams.flip_deg from the answer), rank (0 = the answer), fit: its TrackResult."""

    q_c_t: np.ndarray
    t_c: np.ndarray
    cov: np.ndarray
    score: float
    flip: bool = False
    rank: int = 0
    fit: TrackResult | None = field(default=None, repr=False)


@dataclass(frozen=True)
class _HypothesisPose:
    """A pose of an ambiguous initialisation in the shape `initialize` reads from an answer."""

    q_c_t: np.ndarray
    t_c: np.ndarray
    score: float
    confidence: float = float("nan")
    alternatives: tuple = ()


def _pair_estimate(hypotheses) -> _HypothesisPose:
    """The two poses of an `AmbiguousPose` as an answer (the best) and its alternative."""
    pose = [
        _HypothesisPose(
            np.asarray(h["q_c_t"], float), np.asarray(h["t_c_m"], float), float(h["score"])
        )
        for h in hypotheses[:2]
    ]
    # a pair has no single-pose confidence: the best one's whole-image score is recorded
    return replace(pose[0], confidence=pose[0].score, alternatives=(pose[1],))


def _pose_covariance(cov) -> np.ndarray | None:
    """The initialiser's covariance (already in the left camera-axes convention, see
    `vision.pose_init.COVARIANCE_CONVENTION`), or None when absent or malformed."""
    if cov is None:
        return None
    P = np.asarray(cov, float)
    if P.shape != (6, 6) or not np.all(np.isfinite(P)):
        return None
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class InitOutcome:
    """`initialize`'s hypotheses (best first, validated) and why there are none (or "ok")."""

    hypotheses: tuple
    reason: str
    seconds: float


def initialize(
    image: np.ndarray,
    camera: Camera,
    model,
    params: TrackerParams = TrackerParams(),
    detections: Detections | None = None,
    initializer: Callable | None = None,
) -> InitOutcome:
    """Pose hypotheses of one image: the initialiser's answer and its distinct alternatives
    (up to `max_hypotheses`), each validated by `track` at its pose with its covariance
    (`TrackResult.valid_fix`). `initializer(image, camera, model, init_params)` replaces
    `vision.initialize_pose` (returns an object with q_c_t, t_c and optionally covariance,
    confidence, alternatives; raises NoPoseFound)."""
    t0 = time.perf_counter()
    det = detections if detections is not None else detect(image, camera, params)
    try:
        est = (initializer or initialize_pose)(image, camera, model, params.init)
    except AmbiguousPose as exc:
        if not (params.init_ambiguous and len(exc.hypotheses) >= 2):
            return InitOutcome((), "no_pose: ambiguous", time.perf_counter() - t0)
        est = _pair_estimate(exc.hypotheses)
    except NoPoseFound as exc:
        return InitOutcome((), "no_pose: " + str(exc).split(":")[0][:40], time.perf_counter() - t0)
    except (SpaceposeError, ValueError, np.linalg.LinAlgError, cv2.error) as exc:
        return InitOutcome((), f"init_error: {type(exc).__name__}", time.perf_counter() - t0)
    conf = float(getattr(est, "confidence", float("nan")))
    cands = [(est, conf if np.isfinite(conf) else 1.0)]
    cands += [(c, float(c.score)) for c in getattr(est, "alternatives", ())]
    out, why = [], ""
    for rank, (c, score) in enumerate(cands):
        if len(out) >= params.max_hypotheses:
            break
        q = np.asarray(c.q_c_t, float)
        cov = _pose_covariance(getattr(c, "covariance", None))
        cov = params.init_covariance if cov is None else cov
        fit = track(det, q, c.t_c, cov, camera, model, params)
        if not fit.valid_fix(params):
            if rank == 0:
                why = f"rejected: {fit.n_associated} lines, rms {fit.refined_rms_px:.1f} px"
            continue
        ang, _ = pose_distance(q, c.t_c, est.q_c_t, est.t_c)
        flip = ang > params.flip_deg
        out.append(PoseHypothesis(q, np.asarray(c.t_c, float), cov, score, flip, rank, fit))
    if not out or out[0].rank != 0:  # the answer itself must be valid
        return InitOutcome((), why or "rejected", time.perf_counter() - t0)
    return InitOutcome(tuple(out), "ok", time.perf_counter() - t0)


@dataclass(frozen=True)
class Discrimination:
    """Two poses weighed on the image edges where they differ (`discriminate`).

    net_a / net_b: each pose's net evidence there, matched minus unmatched observable length
    (reference pixels, `vision.verify.discriminative_scores`); weight: the two poses'
    discriminative length together (reference pixels; 0 when they look the same).
    `margin` = (net_a - net_b) / weight in -1..1 (> 0: a is the better)."""

    net_a: float
    net_b: float
    weight: float

    @property
    def margin(self) -> float:
        return (self.net_a - self.net_b) / self.weight if self.weight > 0 else 0.0


def detections_in_box(det: Detections, model, q_c_t, t_c) -> int:
    """Detected segments (end-point midpoints) inside the box of the model projected at the
    pose (q_c_t, t_c): the image loop calls a frame with more than clutter_factor times the
    visible model lines there cluttered (a glint). 0 when a vertex is behind the camera."""
    if len(det) == 0:
        return 0
    Xc = np.asarray(model.vertices, float) @ dcm_from_quat(q_c_t).T + np.asarray(t_c, float)
    if np.any(Xc[:, 2] <= 1e-3):
        return 0
    uv = project_ideal(det.camera.K, Xc)
    mid = 0.5 * (det.segments[:, :2] + det.segments[:, 2:])
    return int(np.all((mid >= uv.min(axis=0)) & (mid <= uv.max(axis=0)), axis=1).sum())


def discriminate(
    image: np.ndarray,
    camera: Camera,
    model,
    pose_a: tuple,
    pose_b: tuple,
    verify: VerifyParams = VerifyParams(),
    smooth_px: float = 1.0,
    pad_px: float = 12.0,
    refine: bool = True,
    sun_c=None,
) -> Discrimination:
    """Weigh poses a and b, each (q_c_t, t_c), on the edges of `image` where they differ: the
    oriented-chamfer evidence of `vision.verify.discriminative_scores` (lit-edge aware; an
    antenna that one pose predicts and the image shows decides a flip), on the Gaussian-smoothed
    (`smooth_px`), rectified image cropped to both poses' projected model (+ `pad_px`). With
    `refine` each pose is first fitted to the image's edges (`vision.verify.refine_dense`, the
    robust dense fit), so that a poorly converged pose does not lose to a well-fitted flip
    for its offset alone. `sun_c`: the Sun direction in camera axes (known on board); with it
    an edge a pose predicts lit counts where the image is dark (`discriminative_scores`)."""
    img = load_image(image)
    cam = camera
    if camera.has_distortion:
        img, _ = rectify_image(img, camera)
        cam = ideal_camera(camera)
    H, W = img.shape[:2]
    scale = float(np.hypot(W, H)) / REF_DIAG_PX
    poses, uv = [], []
    for q, t in (pose_a, pose_b):
        R = dcm_from_quat(np.asarray(q, float))
        t = np.asarray(t, float)
        Xc = np.asarray(model.vertices, float) @ R.T + t
        if np.any(Xc[:, 2] <= 1e-3):
            return Discrimination(0.0, 0.0, 0.0)
        poses.append((R, t))
        uv.append(project_ideal(cam.K, Xc))
    uv = np.vstack(uv)
    pad = pad_px * scale
    u0, v0 = np.floor(np.clip(uv.min(axis=0) - pad, 0, [W, H])).astype(int)
    u1, v1 = np.ceil(np.clip(uv.max(axis=0) + pad, 0, [W, H])).astype(int)
    if u1 - u0 < 8 or v1 - v0 < 8:
        return Discrimination(0.0, 0.0, 0.0)
    gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    smooth = cv2.GaussianBlur(gray, (0, 0), smooth_px) if smooth_px > 0 else gray
    ev = build_evidence(smooth, cam.K, (u0, v0, u1, v1), scale, verify)
    if refine:
        for i, (R, t) in enumerate(poses):
            fit = refine_dense(model, cam, ev, R, t, verify)
            if fit.n_matched >= 8 and np.all(np.isfinite(fit.R)) and np.all(np.isfinite(fit.t)):
                poses[i] = (fit.R, fit.t)
    sa, sb, wa, wb = discriminative_scores(model, cam, ev, poses[0], poses[1], verify, sun_c)
    f = 1.0 / scale
    return Discrimination(f * wa * (2 * sa - 1), f * wb * (2 * sb - 1), f * (wa + wb))
