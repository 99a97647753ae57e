"""Pose initialization's hypotheses solved and refined: PnP on feature-group correspondences
(IPPE / SQPnP / EPnP), the point-to-line Gauss-Newton / LM refinement on the detected
segments (Huber weights, shrinking gate), the segment score of a pose (`score_pose`) and the
dense-edge fit of a candidate (`verify.refine_dense`) with its final score."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from ..camera import line_pose_jacobian, project_ideal
from ..models import visible_segments_recent
from ..rotations import quat_from_dcm, rot_exp
from .groups import orderings
from .init_features import (
    _COS_ORIENT,
    _angle_bin,
    _coverage,
    _dt_lookup,
    _f_beta,
    _ImageData,
    _interior_mask,
    _region_inhomogeneity,
    _segments_2d_distance,
    _silhouette_offsets,
)
from .init_params import InitParams
from .pose_estimate import PoseCandidate
from .verify import edge_samples, refine_dense, verification_score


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


def _visible_samples(model, R, t, camera, spacing_px, antenna_weight: float = 1.0):
    """Visible model edge samples for pose (R, t): target-frame points (P,3), edge directions in
    the target frame (P,3) and weights (P,) (metres of edge, times `antenna_weight` on thin
    parts), plus the visible lines (camera frame end-points)."""
    vis = visible_segments_recent(model, R, t, camera)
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
    e, k, _, X, dirs, L = edge_samples(q1, q2, R, t, camera.K, spacing_px, 80)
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
