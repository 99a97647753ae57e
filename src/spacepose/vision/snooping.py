"""Leave-one-out statistics of line matches: data snooping and the jackknife covariance.

A wrong match among few lines is absorbed by a pose fit: the fit moves to explain it and then
every residual looks small. Measured on roe3 with the Earth behind the target (seed 1805): the
first filter update after a track initiation matched a model edge to a parallel segment 13.6 px
from it (its true line undetected in that frame); with five lines the update moved the pose
2.5 deg and 90 mm in range, 13 sigma of its covariance, with a mean NIS of 0.3, and the track
stayed on that pose until the monitor declared it lost 47 s later.

Each match is therefore predicted from the prior and the *other* matches: with the linearised
line-normal residuals r_j (2,) of the two end-points, their Jacobians J_j (2, 6) and noise
sd_j, A = P0^-1 + sum_j J_j^T J_j / sd_j^2 and b = sum_j J_j^T r_j / sd_j^2 - P0^-1 o (o the
current pose's offset from the prior's centre, left perturbation [dt_c, dw]),

    d_-i = (A - H_i)^-1 (b - g_i),   v_i = r_i - J_i d_-i,
    S_i = J_i (A - H_i)^-1 J_i^T + sd_i^2 I,   T_i = v_i^T S_i^-1 v_i   (chi-square, 2 dof),

and the match with the largest T_i above the threshold is removed and the test repeated:
Baarda's data snooping (Baarda 1968, "A testing procedure for use in geodetic networks"; the
w-test of the detection-identification-adaptation procedure, Teunissen 2000, "Testing
theory"), here in its leave-one-out form (Cook 1977, deletion diagnostics). The same
leave-one-out solutions d_-i give the jackknife covariance of the fitted pose
(`jackknife_covariance`). Pose perturbations follow docs/conventions.md (left, [t_c (m),
rotation about camera axes (rad)]).
"""

from __future__ import annotations

import numpy as np

__all__ = ["jackknife_covariance", "leave_one_out_nis", "line_system", "snoop"]


def line_system(seg: np.ndarray, ml, rows, cols, sigma_px: float):
    """The linearised line-normal system of the matches (rows of `seg` (N,4) to rows `cols` of
    the model lines `ml`, `vision.tracking.ModelLines`): J (K, 2, 6) the Jacobians of the two
    end-points' perpendicular distances, r (K, 2) those distances (px, the model line's normal
    [-e_v, e_u]), sd (K,) their 1-sigma hypot(sigma_px, ml.extra_px)."""
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    o = ml.uv1[cols]
    dm = ml.uv2[cols] - o
    Lm = np.maximum(np.linalg.norm(dm, axis=1), 1e-9)
    em = dm / Lm[:, None]
    nm = np.column_stack([-em[:, 1], em[:, 0]])
    J = np.empty((len(rows), 2, 6))
    r = np.empty((len(rows), 2))
    for k, pts in enumerate((seg[rows, :2], seg[rows, 2:])):
        s = np.sum((pts - o) * em, axis=1) / Lm
        J[:, k] = (1.0 - s)[:, None] * ml.J1[cols] + s[:, None] * ml.J2[cols]
        r[:, k] = np.sum((pts - o) * nm, axis=1)
    sd = np.hypot(float(sigma_px), ml.extra_px[cols])
    return J, r, sd


def _leave_one_out(J, r, sd, P_prior, offset=None):
    """(d (K, 6) the leave-one-out solutions' offsets from the linearisation point, (A - H_i)^-1
    (K, 6, 6)), or None where a system is singular."""
    Jw = J / sd[:, None, None]
    JwT = Jw.transpose(0, 2, 1)
    H = JwT @ Jw  # (K, 6, 6)
    g = (JwT @ (r / sd[:, None])[..., None])[..., 0]  # (K, 6)
    Pinv = np.linalg.inv(P_prior + 1e-15 * np.eye(6))
    A = Pinv + H.sum(axis=0)
    b = g.sum(axis=0)
    if offset is not None:
        b = b - Pinv @ np.asarray(offset, float)
    try:
        Ainv = np.linalg.inv(A[None] - H)
    except np.linalg.LinAlgError:
        return None
    return (Ainv @ (b[None] - g)[..., None])[..., 0], Ainv


def leave_one_out_nis(J, r, sd, P_prior, offset=None) -> np.ndarray:
    """T_i (K,) of each match predicted from the prior (covariance P_prior (6,6), centred
    `offset` (6,) from the linearisation point, None: at it) and the other matches (module
    docstring); 0 (untestable) where the others and the prior leave a system singular."""
    K = len(r)
    out = _leave_one_out(J, r, sd, P_prior, offset) if K else None
    if out is None:
        return np.zeros(K)
    d, Ainv = out
    v = r - (J @ d[..., None])[..., 0]
    S = J @ Ainv @ J.transpose(0, 2, 1) + (sd**2)[:, None, None] * np.eye(2)
    # T = v^T S^-1 v with S (2, 2): the closed-form inverse
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    q = S[:, 1, 1] * v[:, 0] ** 2 - (S[:, 0, 1] + S[:, 1, 0]) * v[:, 0] * v[:, 1]
    q = q + S[:, 0, 0] * v[:, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        T = q / det
    return np.where(np.isfinite(T) & (det > 0), T, 0.0)


def jackknife_covariance(J, r, sd, P_prior) -> np.ndarray:
    """(6, 6) jackknife covariance of the pose fitted to the matches (Efron & Stein 1981;
    Efron 1982): (K - 1) / K sum_i (d_-i - mean)(d_-i - mean)^T over the leave-one-out
    solutions. Unlike the inverse information it sees how much the pose rests on single
    matches: six lines of which one fixes the range give a range sigma of ~0.1 m where the
    information says 15 mm (roe3 seed 1702: the first two of an initiation's five fixes
    1 deg and 0.1 m off, inside the jackknife's sigma, 6 sigma outside the information's).
    Zeros for fewer than three matches or a singular system."""
    K = len(r)
    out = _leave_one_out(J, r, sd, P_prior) if K >= 3 else None
    if out is None:
        return np.zeros((6, 6))
    d = out[0] - out[0].mean(axis=0)
    V = (K - 1) / K * (d.T @ d)
    return 0.5 * (V + V.T)


def snoop(J, r, sd, P_prior, max_nis: float, max_removed: int, offset=None) -> np.ndarray:
    """Indices (ascending) of the matches data snooping removes: repeatedly the match with the
    largest leave-one-out T_i, while it exceeds `max_nis`, at most `max_removed` of them and
    never below three matches (fewer cannot predict one another)."""
    keep = np.arange(len(r))
    removed: list[int] = []
    while len(keep) > 3 and len(removed) < max_removed:
        T = leave_one_out_nis(J[keep], r[keep], sd[keep], P_prior, offset)
        w = int(np.argmax(T))
        if not T[w] > max_nis:
            break
        removed.append(int(keep[w]))
        keep = np.delete(keep, w)
    return np.array(sorted(removed), np.int64)
