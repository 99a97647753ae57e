"""Pose initialization's view-sphere fallback (docs/pose_init.md, pipeline step 4): 2880
rotations (Fibonacci boresights x rolls) scanned as edge templates over a few target centres
and depths on a coarse level (oriented chamfer on the dense distance transforms), re-ranked by
chamfer fit and segment coverage, then a coarse-to-fine local chamfer descent."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import project_ideal
from ..models import Wireframe
from ..rotations import rot_exp
from .edges import Segments
from .groups import symmetric_pose
from .init_features import (
    _angle_bin,
    _cheap_scores,
    _coverage_lite,
    _dt_lookup,
    _edge_visible,
    _f_beta,
    _model_samples,
    truncated_table,
)
from .init_params import InitParams
from .init_refine import score_pose
from .pose_estimate import _pose_distance
from .silhouette_scan import silhouette_poses, target_mask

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


@dataclass(frozen=True)
class _DenseChamfer:
    """The dense oriented distance transforms of an `EdgeEvidence` in the shape `_cheap_scores`
    reads (K, crop, dt, bins, tau)."""

    K: np.ndarray
    crop: tuple
    dt: np.ndarray
    bins: int
    tau: float
    table: np.ndarray | None = field(default=None, repr=False)  # truncated_table(dt, tau)

    def __post_init__(self):
        if self.table is None:
            object.__setattr__(self, "table", truncated_table(self.dt, self.tau))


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


def _view_scan_candidates(
    model, camera, segments, imd, ev, feats, cands, params: InitParams, dark_sky: bool = False
):
    """Candidates from a scan of the view sphere over target centres and depths (coarse
    level: few model samples, a wide chamfer truncation; `_scan_costs`), two-sided re-ranking
    (oriented chamfer and segment coverage), then a coarse-to-fine local chamfer descent of
    the best few; the dense refinement and the verification follow in `_verify_candidates`.
    With `dark_sky` (space behind the target) the best `n_silhouette_refine` poses of the
    silhouette scan (`silhouette_scan`) are descended and verified too."""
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
    if dark_sky and params.n_silhouette_refine > 0:
        sm = target_mask(segments.debug["smooth"])
        if sm is not None:
            n_sil = params.n_silhouette_refine
            sil = silhouette_poses(sm, K, model, tpl.R, feats.centroid_m, n_sil)
            picked += [(Rq, tq) for Rq, tq, _ in sil if zlo <= tq[2] <= zhi]
    if params.view_symmetric and feats.symmetries:
        # the near-symmetric body matches its flips about as well: try them too
        c_t = feats.symmetry_centre_m
        extra = []
        for Rb, tb in picked:
            for A, proper in feats.symmetries:
                extra.append(symmetric_pose(Rb, tb, A, proper, c_t))
        picked += extra
    dense = _DenseChamfer(ev.K, ev.crop, ev.dt, ev.bins, params.tau_px * ev.scale)
    out = []
    for Rq, tq in picked:
        Rq, tq, _ = _local_chamfer_search(ms, dense, feats.centroid_m, Rq, tq, 6.0, 2)
        if np.all(np.isfinite(Rq)) and np.all(np.isfinite(tq)) and zlo <= tq[2] <= zhi:
            c = score_pose(model, camera, imd, Rq, tq, params, "view")
            out.append(replace(c, source="view"))
    return out
