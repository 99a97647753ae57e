"""The model lines of tracking: the visible edges of a wireframe projected at a predicted pose,
with the predicted image uncertainty of each (the gates of `vision.tracking.associate`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..camera import Camera, line_pose_jacobian
from ..models import Wireframe, silhouette_offset, visible_segments
from .track_params import TrackParams

__all__ = ["ModelLines", "model_lines"]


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
    either side of the thin bright line), 0 otherwise; thin_off_t (M,3) for a thin edge (side 0,
    radius > 0) the offset r (d x v)/|d x v| (target frame) from its axis to its + silhouette,
    0 otherwise; thin_shift_px (M,) that silhouette's signed image offset from the axis along
    the line's image normal [-dv, du]/L (px, mean of the two end-points; 0 when not thin).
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
    thin_off_t: np.ndarray | None = None
    thin_shift_px: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.edge_index)

    def take(self, rows) -> ModelLines:
        """These lines' rows `rows` (an index array or a boolean mask)."""
        return ModelLines(
            **{
                f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[rows]
                for f in fields(self)
            }
        )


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
        off_c = silhouette_offset(p1c[i], p2c[i], radius[i])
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
    thin_off_t, thin_shift = _thin_silhouettes(
        p1c, p2c, uv1, uv2, n_img, np.where(side == 0, rad_all, 0.0), R_c_t, camera
    )
    s1, J1 = _perp_sigma(p1c, t_c, n_img, camera, P_pose)
    s2, J2 = _perp_sigma(p2c, t_c, n_img, camera, P_pose)
    if P_pose is None:
        sa = np.zeros(len(e))
    else:
        Jd = J2 - J1
        sa = np.sqrt(np.clip(np.einsum("ki,ij,kj->k", Jd, P_pose, Jd), 0, None)) / np.maximum(
            L, 1e-9
        )
    return ModelLines(
        e.astype(np.int64),
        side,
        B1,
        B2,
        uv1,
        uv2,
        s1,
        s2,
        sa,
        J1,
        J2,
        extra,
        thin_off_t,
        thin_shift,
    )


def border_lines(
    model: Wireframe,
    camera: Camera,
    R_c_t: np.ndarray,
    t_c: np.ndarray,
    P_pose: np.ndarray | None,
    params: TrackParams,
    inside: ModelLines,
    margin_px: float,
) -> ModelLines:
    """The model lines just outside the frame at the pose (R_c_t, t_c): those visible in the
    image widened by `margin_px` on every side but not among `inside` (the frame's
    `model_lines`), in the pixels of `camera` (their end-points then lie off the image). When
    the pose is a few pixels off, the detector may see such a line inside the frame: a
    detection near the border can be it, and the association's ambiguity test counts it
    (`tracking._match`)."""
    m = int(math.ceil(float(margin_px)))
    if m <= 0:
        return inside.take(np.zeros(0, np.int64))
    K = camera.K.copy()
    K[0, 2] += m
    K[1, 2] += m
    wide = Camera(K, camera.width + 2 * m, camera.height + 2 * m, camera.dist, camera.name)
    ml = model_lines(model, wide, R_c_t, t_c, P_pose, params)
    known = set(zip(inside.edge_index.tolist(), inside.side.tolist(), strict=True))
    pairs = zip(ml.edge_index.tolist(), ml.side.tolist(), strict=True)
    out = ml.take(np.array([k not in known for k in pairs], bool))
    return replace(out, uv1=out.uv1 - m, uv2=out.uv2 - m)


def _thin_silhouettes(p1c, p2c, uv1, uv2, n_img, radius, R_c_t, camera: Camera):
    """For lines with radius > 0: the offset (M,3) (target frame) from the axis to the +
    silhouette of the cylinder, r (d x v)/|d x v| (d the axis, v the line of sight to its middle),
    and that silhouette's signed image offset (M,) along n_img (px); zeros elsewhere."""
    off_t = np.zeros((len(radius), 3))
    shift = np.zeros(len(radius))
    i = np.flatnonzero(radius > 0)
    if len(i) == 0:
        return off_t, shift
    o = silhouette_offset(p1c[i], p2c[i], radius[i])
    q1, q2 = p1c[i] + o, p2c[i] + o
    ok = (q1[:, 2] > 1e-3) & (q2[:, 2] > 1e-3)
    i, o, q1, q2 = i[ok], o[ok], q1[ok], q2[ok]
    if len(i):
        sh1 = np.sum((camera.project(q1) - uv1[i]) * n_img[i], axis=1)
        sh2 = np.sum((camera.project(q2) - uv2[i]) * n_img[i], axis=1)
        off_t[i] = o @ R_c_t  # R_c_t^T o, row-wise
        shift[i] = 0.5 * (sh1 + sh2)
    return off_t, shift
