"""Pose hypotheses from the target's silhouette against a dark sky (a view-sphere source that
does not depend on the detected line segments).

Against space the whole target, its shadowed faces included, stands above the sky: blurred
(Gaussian, `blur_px`), its pixels more than `k_sigma` noise sigmas (MAD of an 8-pixel border
band) and `min_dn` above the sky level (the band's median) form its mask (the largest region
and the regions of at least 5 % of it, closed by 5 px). The mask is normalised by its centroid
and the square root of its area onto a 64 x 64 canvas; so are the silhouettes of the
view-sphere rotations (all faces filled, thin parts left out), rendered once per model. The
intersection over union of the two ranks the rotations (one matrix product for all 2880), and
each rotation's depth and position follow from the mask's area and centroid (weak
perspective: the area scales with 1 / depth^2), the rotation turned so that the camera sees
the target along the ray through its centre. This is the silhouette-moment matching of
aspect-graph methods (Cyr & Kimia 2004; Ulrich, Wiedemann & Steger 2012, whose edge
templates `view_scan` uses) at its coarsest; the local chamfer descent, the dense fit and the
verification of `pose_init` then decide, as for the other view-sphere poses.

A silhouette does not tell a pose from its mirror flips, and the dark sky is needed: the scan
runs only when the image's border band is dark (`border_dark`; the Earth behind the target
makes it bright) or the caller says that space is behind the target.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from ..models import Wireframe
from ..rotations import rot_exp

__all__ = ["SilhouetteMask", "border_dark", "silhouette_poses", "target_mask"]

_N = 64  # canvas of the normalised silhouettes
_SPREAD = 2.2  # the canvas half-width holds _SPREAD x sqrt(area)
_BAND = 8  # border band (px)
_D0 = 10.0  # template depth (m)
_F0 = 1000.0  # template focal length (px)
_TEMPLATES: OrderedDict = OrderedDict()


@dataclass(frozen=True)
class SilhouetteMask:
    """The target's mask in the image: `mask` (h, w) uint8, its area (px), centroid (u, v)
    (ideal pixels of the image given) and its normalised canvas (64 * 64,) float32."""

    mask: np.ndarray
    area: float
    centroid: np.ndarray
    canvas: np.ndarray


def _gray(gray, blur_px: float = 2.0) -> np.ndarray:
    """The image blurred by `blur_px` (float32); InputError unless 2-D and >= 17 px a side."""
    g = np.asarray(gray)
    if g.ndim != 2 or min(g.shape) < 2 * _BAND + 1:
        raise InputError(
            f"a grayscale image of at least {2 * _BAND + 1} px a side is needed, got {g.shape}"
        )
    return cv2.GaussianBlur(g.astype(np.float32), (0, 0), blur_px)


def _band(g: np.ndarray) -> np.ndarray:
    b = _BAND
    parts = (g[:b], g[-b:], g[b:-b, :b], g[b:-b, -b:])
    return np.concatenate([x.ravel() for x in parts])


def border_dark(gray: np.ndarray, fraction: float = 0.95, dn: float = 8.0) -> bool:
    """Whether the image's border band is dark sky: at least `fraction` of its pixels (image
    blurred by 2 px) within `dn` of the band's 5th percentile. Measured (2026-12-23): every
    black-sky render >= 99.7 %, 4 of 140 renders over the Earth >= 95 % (its night side, or
    the Earth outside the frame), the dark lightbox photograph 99.8 %, two photographs over the
    Earth 19-25 %."""
    band = _band(_gray(gray))
    return bool(np.mean(band <= np.percentile(band, 5) + dn) >= fraction)


def _normalised(mask: np.ndarray, area: float, cx: float, cy: float) -> np.ndarray:
    s = (_N / 2.0) / (_SPREAD * np.sqrt(area))
    M = np.array([[s, 0.0, _N / 2 - s * cx], [0.0, s, _N / 2 - s * cy]])
    warped = cv2.warpAffine(mask * np.uint8(255), M, (_N, _N), flags=cv2.INTER_AREA)
    return (warped > 127).reshape(-1).astype(np.float32)


def target_mask(
    gray: np.ndarray, blur_px: float = 2.0, k_sigma: float = 5.0, min_dn: float = 1.5,
    min_area_px: float = 200.0,
) -> SilhouetteMask | None:  # fmt: skip
    """The target's mask against a dark sky (module docstring), None when no region of at
    least `min_area_px` pixels stands above the sky. InputError for an image that is not 2-D
    or under 17 px a side."""
    g = _gray(gray, blur_px)
    band = _band(g)
    sky = float(np.median(band))
    noise = 1.4826 * float(np.median(np.abs(band - sky)))
    m = (g > sky + max(min_dn, k_sigma * noise)).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= 0.05 * areas.max()) + 1
    mask = np.isin(lab, keep).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    ys, xs = np.nonzero(mask)
    if len(xs) < min_area_px:
        return None
    cx, cy = float(xs.mean()), float(ys.mean())
    area = float(len(xs))
    return SilhouetteMask(mask, area, np.array([cx, cy]), _normalised(mask, area, cx, cy))


@dataclass(frozen=True)
class _Templates:
    canvas: np.ndarray  # (H, N * N) float32 normalised silhouettes
    n_px: np.ndarray  # (H,) their pixel counts on the canvas
    area: np.ndarray  # (H,) silhouette area (px) at depth _D0, focal _F0
    offset: np.ndarray  # (H, 2) silhouette centroid minus the projected model centroid (px)


def _templates(model: Wireframe, rotations: np.ndarray, centroid: np.ndarray) -> _Templates:
    # the view sphere's rotations are a cached array (`view_sphere_rotations`): keyed by identity
    key = (id(model), id(rotations), tuple(np.round(centroid, 9)))
    hit = _TEMPLATES.get(key)
    if hit is not None and hit[0] is model and hit[1] is rotations:
        return hit[2]
    V = np.asarray(model.vertices, float) - centroid
    faces = [np.asarray(f) for f in model.faces]
    size = 256
    H = len(rotations)
    canvas = np.zeros((H, _N * _N), np.float32)
    area = np.zeros(H)
    offset = np.zeros((H, 2))
    can = np.zeros((size, size), np.uint8)
    for i, R in enumerate(rotations):
        X = V @ R.T + np.array([0.0, 0.0, _D0])
        uv = _F0 * X[:, :2] / X[:, 2:3] + size / 2
        can[:] = 0
        for f in faces:  # one by one: fillPoly of several polygons is even-odd
            cv2.fillPoly(can, [np.rint(uv[f] * 4).astype(np.int32)], 1, shift=2)
        ys, xs = np.nonzero(can)
        if len(xs) == 0:
            continue
        cx, cy = float(xs.mean()), float(ys.mean())
        area[i] = len(xs)
        offset[i] = (cx - size / 2, cy - size / 2)
        canvas[i] = _normalised(can, area[i], cx, cy)
    out = _Templates(canvas, canvas.sum(axis=1), area, offset)
    _TEMPLATES[key] = (model, rotations, out)
    while len(_TEMPLATES) > 4:
        _TEMPLATES.popitem(last=False)
    return out


def _towards(ray: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) taking the boresight z to the unit vector `ray` (shortest arc)."""
    v = np.cross([0.0, 0.0, 1.0], ray)  # axis * sin(angle)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return np.eye(3)
    return rot_exp(v / s * np.arctan2(s, float(ray[2])))


def silhouette_poses(
    sm: SilhouetteMask, K: np.ndarray, model: Wireframe, rotations: np.ndarray,
    centroid: np.ndarray, n: int, min_separation_deg: float = 20.0,
) -> list[tuple[np.ndarray, np.ndarray, float]]:  # fmt: skip
    """The `n` best distinct poses (R_c_t, t_c, IoU) of the view-sphere `rotations` for the
    target mask `sm` (ideal pixels of intrinsics K), best first; rotations closer than
    `min_separation_deg` to a better one are skipped."""
    tp = _templates(model, rotations, np.asarray(centroid, float))
    inter = tp.canvas @ sm.canvas
    iou = inter / np.maximum(tp.n_px + sm.canvas.sum() - inter, 1e-9)
    iou[tp.area <= 0] = -1.0
    fx, fy = float(K[0, 0]), float(K[1, 1])
    out: list = []
    cos_sep = np.cos(np.deg2rad(min_separation_deg))
    for k in np.argsort(-iou):
        R = rotations[k]
        if any((np.trace(R @ Rq.T) - 1.0) / 2.0 > cos_sep for Rq, _, _ in out):
            continue
        depth = _D0 * np.sqrt(tp.area[k] * fx * fy / (_F0 * _F0) / sm.area)
        scale = _D0 / depth / _F0  # template px -> image normalised coordinates
        u = (sm.centroid[0] - K[0, 2]) / fx - tp.offset[k, 0] * scale
        v = (sm.centroid[1] - K[1, 2]) / fy - tp.offset[k, 1] * scale
        ray = np.array([u, v, 1.0])
        Rr = _towards(ray / np.linalg.norm(ray)) @ R  # seen along the ray through the centroid
        c = depth * ray  # the model centroid in the camera frame
        out.append((Rr, c - Rr @ centroid, float(iou[k])))
        if len(out) >= n:
            break
    return out
