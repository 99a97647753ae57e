"""The hypotheses of the image loop's track initiation: chains of pose fixes that become
parallel filters, and the model-symmetric poses that start rivals (`ImageNavigator`)."""

from __future__ import annotations

import math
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
    "agreed_winner",
    "resolution_info",
    "asymmetry_cov",
    "extrapolate",
    "pose_fix",
    "symmetric_fix",
    "symmetric_pose",
]


@dataclass(eq=False)
class Chain:
    """A pose hypothesis collecting fixes (INITIATE), then a filter (TRACK). Compared by
    identity (a hypothesis is an entity; its fields hold arrays, whose == has no truth value:
    `list.remove` of a rival raised on rt5313's image loop)."""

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
    last_t: float | None = None  # the time of the last frame tested
    recent: int = 0  # frames tested since the last gap (ImageLoopParams.hypothesis_gap_s)


def agreed_winner(chains, llr_threshold, edge_margin, edge_veto, edge_min_px) -> tuple:
    """The hypothesis both tests accept among the parallel filters [lead, rivals...]: (chain,
    "lines" / "edges" / "alone") or (None, ""). A candidate wins on the lines when it leads
    every other by llr_threshold in cumulative log-likelihood and the edges favour it beyond
    their indifference zone (by edge_veto: the lead over every rival, a rival over the lead);
    on the edges when it leads by edge_margin over every other and is not behind by
    llr_threshold on the lines (ImageLoopParams). Edge margins are measured rival vs lead only
    (two rivals are not compared), once edge_min_px of discriminating edges were seen."""
    if len(chains) == 1:
        return chains[0], "alone"
    lead = chains[0]

    def edge(a, b) -> float | None:  # a's edge margin over b
        if a is b:
            return 0.0
        c, sign = (a, 1.0) if b is lead else (b, -1.0) if a is lead else (None, 0.0)
        m = None if c is None else c.measured_margin(edge_min_px)
        return None if m is None else sign * m

    for cand in sorted(chains, key=lambda c: -c.ll):
        others = [o for o in chains if o is not cand]
        ll_lead = min(cand.ll - o.ll for o in others)
        ll_behind = max(o.ll - cand.ll for o in others)
        known = [m for m in (edge(cand, o) for o in others) if m is not None]
        edge_behind = any(m <= -edge_veto for m in known)
        own = cand.measured_margin(edge_min_px)
        if cand is not lead and (own is None or own < edge_veto):
            # a rival displaces the lead only when the edges favour it beyond the
            # indifference zone: where the edges cannot tell a pose from its flip, the
            # lines cannot either (they differ on the same parts); their difference is then
            # the two filters' convergence (on a target partly out of the frame the lines
            # gave a poorly initiated lead's flip log(100) with the edges at -0.03 to +0.02)
            edge_behind = True
        edge_lead = len(known) == len(others) and all(m >= edge_margin for m in known)
        if cand is lead and not (len(known) == len(others) and all(m >= edge_veto for m in known)):
            # the same indifference zone for the lead: where the edges do not tell it from a
            # rival, a lead on the lines is the filters' convergence, not evidence (8 sets of
            # the campaigns 701-1004 were resolved so, llr 4.6-42 and edges within +-0.1; 5 of
            # those runs had wrong samples, 4-59; on seed 1004 both hypotheses were wrong)
            edge_behind = True
        if ll_lead >= llr_threshold and not edge_behind:
            return cand, "lines"
        if edge_lead and ll_behind < llr_threshold:
            return cand, "edges"
    return None, ""


def resolution_info(b: HypothesisSet, win, by: str, t: float, edge_min_px: float) -> dict:
    """The figures of a hypothesis set's resolution (the `hypotheses_resolved` / `ambiguous`
    event): its size, time and frames, the log-likelihood ratio of the best two, the rivals'
    edge margins, how it was decided and whether a flip was involved or won."""
    lls = sorted((c.ll for c in b.chains), reverse=True)
    return dict(
        hypotheses=len(b.chains),
        after_s=t - b.t0,
        frames=b.frames,
        llr=float(lls[0] - lls[1]) if len(lls) > 1 else math.inf,
        edge_margins=[
            None if c.edge_w < edge_min_px else round(c.edge_margin, 3) for c in b.chains[1:]
        ],
        by=by,
        flip_involved=b.had_flip,
        winner_rank=None if win is None else win.rank,
        winner_flip=None if win is None else win.flip,
        switched=win is not None and win is not b.chains[0],
    )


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


def asymmetry_cov(rms_m: float, radius_m: float, t_c=None) -> np.ndarray:
    """(6, 6) covariance [dt, dw] (camera axes) of the error of a symmetric pose from the
    model's asymmetry: the lines of a pose fitted with the model in one orientation sit, on
    average, rms_m from where the edges of the mapped model are
    (`vision.groups.symmetry_residual`), so the mapped pose errs by about rms_m in position and
    rms_m / radius_m in attitude on each axis; with the target's position t_c, the line of
    sight takes the fit's scale error instead, |t_c| rms_m / radius_m (a model rms_m off over
    its radius makes the fitted size, so the range, off by that fraction). The error is common
    to every fix mapped from one fit (`ImageNavigator._symmetric_rivals` adds it to the
    initiated state, `mekf.add_pose_offset_covariance`). Measured on a flip that was tracked
    for 5 s and then won (roe3 seed 101): without it the flip's initiated filter started 3 cm
    off in range, 40 m off in a da, under a 1 cm 3-sigma."""
    r = float(rms_m)
    w = r / max(float(radius_m), 1e-9)
    Q = np.diag([r * r] * 3 + [w * w] * 3)
    if t_c is not None:
        rng = float(np.linalg.norm(t_c))
        u = np.asarray(t_c, float) / max(rng, 1e-9)
        Q[:3, :3] += ((rng * w) ** 2 - r * r) * np.outer(u, u)
    return Q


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
