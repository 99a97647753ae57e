"""The hypotheses of the image loop's track initiation: chains of pose fixes that become
parallel filters, and the model-symmetric poses that start rivals (`ImageNavigator`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rotations import (
    dcm_from_quat,
    quat_conj,
    quat_from_dcm,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    rotvec_from_quat,
    skew,
)
from .initiation import PoseFix
from .mekf import FilterState, ServicerGeometry

__all__ = [
    "Chain",
    "HypothesisSet",
    "asymmetry_cov",
    "extrapolate",
    "pose_fix",
    "symmetric_fix",
    "symmetric_pose",
]


@dataclass
class Chain:
    """A pose hypothesis collecting fixes (INITIATE), then a filter (TRACK)."""

    fixes: list
    flip: bool = False
    rank: int = 0
    prior: FilterState | None = None  # the coasted state at the first fix (a re-acquisition)
    ll: float = 0.0
    misses: int = 0
    poor: int = 0
    state: FilterState | None = None  # rivals only: the lead's state is the run's
    geom: ServicerGeometry | None = None
    few: int = 0
    post_cov: np.ndarray | None = None  # the last fix's posterior covariance (its gates)
    edge_net: float = 0.0  # rivals: sum over frames of (own - lead's) net edge evidence (px)
    edge_w: float = 0.0  # rivals: sum of the discriminative lengths (px)

    @property
    def edge_margin(self) -> float | None:
        """This rival's margin over the lead on the discriminating edges (None: none seen)."""
        return self.edge_net / self.edge_w if self.edge_w > 0 else None

    def measured_margin(self, min_px: float) -> float | None:
        """edge_margin once at least min_px of discriminating edges were seen, else None."""
        return self.edge_margin if self.edge_w >= min_px else None


@dataclass
class HypothesisSet:
    """The parallel filters of one initiation: [lead, rivals...], started at t0."""

    chains: list = field(default_factory=list)
    t0: float = 0.0
    frames: int = 0
    had_flip: bool = False


def pose_fix(t, q_c_t, t_c, cov, geom) -> PoseFix:
    return PoseFix(float(t), np.asarray(q_c_t, float), np.asarray(t_c, float),
                   np.asarray(cov, float), geom)  # fmt: skip


def symmetric_pose(R_c_t, t_c, A, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The symmetric pose (R A, t') of a model with the proper self-map x -> A (x - c) + c:
    the point c stays where it was, t' = t + d with d = R (I - A) c. Returns (R', t', J), J
    the (6, 6) map of the left perturbation [dt, dw] (camera axes): dt' = dt - [d]x dw,
    dw' = dw."""
    R = np.asarray(R_c_t, float)
    d = R @ (np.asarray(c, float) - np.asarray(A, float) @ c)
    J = np.eye(6)
    J[:3, 3:] = -skew(d)
    return R @ A, np.asarray(t_c, float) + d, J


def symmetric_fix(f: PoseFix, A: np.ndarray, c: np.ndarray, extra_cov=None) -> PoseFix:
    """The fix of the symmetric pose (`symmetric_pose`), its covariance carried by J, plus
    `extra_cov` (6, 6) (an approximate symmetry: the model's asymmetry, `asymmetry_cov`)."""
    R, t, J = symmetric_pose(dcm_from_quat(f.q_c_t), f.t_c, A, c)
    cov = J @ f.cov @ J.T + (0.0 if extra_cov is None else np.asarray(extra_cov, float))
    return pose_fix(f.t, quat_normalize(quat_from_dcm(R)), t, cov, f.geom)


def asymmetry_cov(rms_m: float, radius_m: float) -> np.ndarray:
    """(6, 6) covariance [dt, dw] of the error of a symmetric pose from the model's asymmetry:
    the lines of a pose fitted with the model in one orientation sit, on average, rms_m from
    where the edges of the mapped model are (`vision.groups.symmetry_residual`), so the mapped
    pose errs by about rms_m in position and rms_m / radius_m in attitude on each axis. Measured
    on a flip that was tracked for 5 s and then won (roe3 seed 101): without it the flip's
    initiated filter started 3 cm off in range, 40 m off in a da, under a 1 cm 3-sigma."""
    r = float(rms_m)
    w = r / max(float(radius_m), 1e-9)
    return np.diag([r * r] * 3 + [w * w] * 3)


def extrapolate(fixes, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(q_c_t, t_c) at time t at the constant rates of the last two fixes (the last fix when
    there is one): R(t) = exp(f log(R1 R0^T)) R1 with f = (t - t1) / (t1 - t0)."""
    last = fixes[-1]
    if len(fixes) < 2:
        return np.asarray(last.q_c_t, float), np.asarray(last.t_c, float)
    prev = fixes[-2]
    f = (t - last.t) / max(last.t - prev.t, 1e-9)
    w = rotvec_from_quat(quat_multiply(last.q_c_t, quat_conj(prev.q_c_t)))  # left, camera axes
    q = quat_normalize(quat_multiply(quat_from_rotvec(f * w), last.q_c_t))
    return q, np.asarray(last.t_c, float) + f * (np.asarray(last.t_c) - np.asarray(prev.t_c))
