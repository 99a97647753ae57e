"""What pose initialization answers: a refined candidate (`PoseCandidate`) and the answer
(`PoseEstimate`: the pose, its confidence and covariance, the ranked alternatives; the pose-file
dictionary of docs/conventions.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..rotations import dcm_from_quat
from .edges import Segments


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

    @cached_property
    def R_c_t(self) -> np.ndarray:
        """Rotation matrix of q_c_t (computed once, read-only)."""
        R = dcm_from_quat(self.q_c_t)
        R.flags.writeable = False
        return R


FLIP_DEG = 120.0
"""An alternative farther than this from the answer (deg) is a flip."""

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
        d["flip"] = bool(np.rad2deg(a) > FLIP_DEG)
    return d


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """Result of `initialize_pose`.

    q_c_t, t_c: the pose (x_c = R_c_t x_t + t_c); reprojection_error_px, score: of the winner
    (see PoseCandidate); hypotheses_tried: PnP solves; runtime_s: wall clock; runner_up: the best
    distinct other refined candidate (or None); candidates: all refined candidates, best first;
    timings: seconds spent in image_processing (edges + groups), hypotheses (PnP + cheap
    scoring) and refinement (+ final scoring); segments: the detections (overlays/debugging);
    group_counts: image groups per kind. R_c_t (property) is computed once and read-only
    (copy it to modify it).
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

    @cached_property
    def R_c_t(self) -> np.ndarray:
        """Rotation matrix of q_c_t (computed once, read-only)."""
        R = dcm_from_quat(self.q_c_t)
        R.flags.writeable = False
        return R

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


def _pose_distance(R1, t1, R2, t2):
    c = (np.trace(R1 @ R2.T) - 1.0) / 2.0
    ang = float(np.arccos(np.clip(c, -1.0, 1.0)))
    return ang, float(np.linalg.norm(t1 - t2) / max(np.linalg.norm(t1), 1e-9))


# ---------------------------------------------------------------------------------------------
# public entry point
