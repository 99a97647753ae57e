"""Silhouette consistency of a pose: the bright image regions that its projected target leaves
unexplained.

Against a dark background (space) every bright pixel of the image is the target (or stray
light): a pose whose projected silhouette leaves a large share of the bright pixels outside it
cannot be right, however well its few edges match. This catches what the edge scores cannot
see: a wrong pose at the wrong range or place that fits a few edges of a close target cut by
the frame, while the lit faces it does not cover stay bright in the image. With the Earth
behind the target every pose leaves the Earth unexplained, so poses are compared with the best
of their pool (`excess`), not with zero.

The bright region is the image (smoothed, rectified: ideal pixels) area-resampled by
`factor_px` (4 px at the 752 x 580 reference scale) above its dark level (`verify.dark_level`,
the same 8 % of the way from the 2nd to the 99.5th percentile, at least `min_dn`). The
silhouette is the union of the model's faces projected (all of them, visible or not) plus its
thin parts drawn at their projected width, dilated by `grow_px` (blur, blooming, model error).

The converse needs the Sun: with its direction known (the image loop: the servicer's attitude
and the ephemeris), a face that a pose shows towards both the camera and the Sun must look
bright (`dark_where_lit`): a pose that puts a sunlit face where the image is black is wrong,
whatever the background. Faces of a dark material (solar cells) are left out. Faces are
drawn far to near (painter's order on their mean depth) so that a nearer face hides a farther
one, and eroded by `grow_px` (edges, blur); shadows cast by one part on another (the panel on
the body) and the penumbra make a truly lit face partly dark, which the test's limit allows
for.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera, project_ideal
from ..models import Wireframe
from .verify import dark_level

__all__ = [
    "BrightRegion",
    "bright_region",
    "dark_where_lit",
    "lit_face_mask",
    "silhouette_mask",
    "unexplained_bright",
]


@dataclass(frozen=True)
class BrightRegion:
    """Bright pixels of an image at a reduced resolution: mask (h, w) bool, `factor` original
    pixels per mask pixel, `count` bright mask pixels."""

    mask: np.ndarray
    factor: int
    count: int


def bright_region(
    gray: np.ndarray,
    scale: float = 1.0,
    dark_fraction: float = 0.08,
    min_dn: float = 8.0,
    factor_px: float = 4.0,
) -> BrightRegion:
    """The bright region of `gray` (uint8 (H, W)); `scale` = image diagonal / 752x580's."""
    f = max(1, int(round(factor_px * scale)))
    h, w = gray.shape[0] // f, gray.shape[1] // f
    small = cv2.resize(gray[: h * f, : w * f], (w, h), interpolation=cv2.INTER_AREA)
    level = dark_level(small, dark_fraction, float(min_dn))
    mask = small > level
    return BrightRegion(mask, f, int(mask.sum()))


def major_components(region: BrightRegion, fraction: float = 0.05) -> BrightRegion:
    """`region` without its small parts: the connected components (8-connected) of at least
    `fraction` of the largest one's area. Faint clouds of a night-side Earth or stars beside a
    target are small separate blobs; the target's lit parts are the large ones."""
    if region.count == 0:
        return region
    n, lab, stats, _ = cv2.connectedComponentsWithStats(region.mask.astype(np.uint8), 8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= fraction * areas.max()) + 1
    mask = np.isin(lab, keep)
    return BrightRegion(mask, region.factor, int(mask.sum()))


def _grid_vertices(model: Wireframe, camera: Camera, R, t, factor: int):
    """(camera-frame vertices (V, 3), their pixels on the grid of `factor` px with 3
    fractional bits for cv2's `shift=3`); None if a vertex is behind the camera."""
    V = np.asarray(model.vertices, float) @ np.asarray(R, float).T + np.asarray(t, float)
    if np.any(V[:, 2] <= 1e-3):
        return None
    uv = project_ideal(camera.K, V)
    return V, np.round(((uv + 0.5) / factor - 0.5) * 8.0).astype(np.int32)


def silhouette_mask(
    model: Wireframe, camera: Camera, R, t, shape: tuple[int, int], factor: int
) -> np.ndarray | None:
    """uint8 mask (shape) of the projected model at pose (R, t) on a grid of `factor` px
    (faces filled, thin parts at their projected width); None if a vertex is behind the
    camera."""
    gv = _grid_vertices(model, camera, R, t, factor)
    if gv is None:
        return None
    V, pts = gv
    mask = np.zeros(shape, np.uint8)
    for f in model.faces:  # one by one: overlapping polygons in one call cancel (even-odd)
        if len(f) >= 3:
            cv2.fillPoly(mask, [pts[np.asarray(f, int)]], 1, lineType=cv2.LINE_8, shift=3)
    if model.edge_radius is not None:
        rad = np.asarray(model.edge_radius, float)
        for k in np.nonzero(rad > 0)[0]:
            a, b = np.asarray(model.edges[k], int)
            width = 2.0 * rad[k] * camera.fx / (0.5 * (V[a, 2] + V[b, 2])) / factor
            cv2.line(mask, tuple(pts[a]), tuple(pts[b]), 1, max(1, int(round(width))), shift=3)
    return mask


def unexplained_bright(
    region: BrightRegion, model: Wireframe, camera: Camera, R, t, grow_px: float = 8.0
) -> float:
    """Fraction (0..1) of the bright pixels outside the pose's dilated silhouette (1 when a
    vertex is behind the camera; 0 when nothing is bright)."""
    if region.count == 0:
        return 0.0
    sil = silhouette_mask(model, camera, R, t, region.mask.shape, region.factor)
    if sil is None:
        return 1.0
    g = max(1, int(round(grow_px / region.factor)))
    sil = cv2.dilate(sil, np.ones((2 * g + 1, 2 * g + 1), np.uint8))
    return float(np.count_nonzero(region.mask & (sil == 0)) / region.count)


def _face_pixels(model: Wireframe, camera: Camera, R, t, shape, factor):
    """(face-index map (shape) int16, -1 where no front-facing face; camera-frame normals (F, 3))
    of the faces towards the camera, nearer faces drawn over farther ones; None if a vertex is
    behind the camera."""
    gv = _grid_vertices(model, camera, R, t, factor)
    if gv is None:
        return None
    V, pts = gv
    n_c = np.asarray(model.face_normals, float) @ np.asarray(R, float).T
    idx = np.full(shape, -1, np.int16)
    faces = [np.asarray(f, int) for f in model.faces]
    depth = [float(V[f, 2].mean()) for f in faces]
    for k in np.argsort(depth)[::-1]:  # far to near
        f = faces[k]
        if len(f) < 3 or n_c[k] @ V[f].mean(axis=0) >= 0.0:  # back-facing
            continue
        m = np.zeros(shape, np.uint8)
        cv2.fillPoly(m, [pts[f]], 1, lineType=cv2.LINE_8, shift=3)
        idx[m > 0] = k
    return idx, n_c


DARK_MATERIALS = ("panel",)
"""Face materials that look dark even in sunlight (solar cells, albedo ~0.04): not tested."""


def lit_face_mask(
    model: Wireframe, camera: Camera, R, t, sun_c, shape, factor, min_cos: float = 0.2
) -> np.ndarray | None:
    """bool mask (shape) of the visible faces that pose (R, t) turns towards the Sun `sun_c`
    (camera axes) by more than acos(min_cos), except faces of a DARK_MATERIALS material; None
    if a vertex is behind the camera."""
    fp = _face_pixels(model, camera, R, t, shape, factor)
    if fp is None:
        return None
    idx, n_c = fp
    sun = np.asarray(sun_c, float) / max(float(np.linalg.norm(sun_c)), 1e-12)
    lit = n_c @ sun > min_cos
    if model.face_materials is not None:
        lit &= np.array([m not in DARK_MATERIALS for m in model.face_materials])
    return np.concatenate([lit, [False]])[idx]  # index -1 -> False


def dark_where_lit(
    region: BrightRegion,
    model: Wireframe,
    camera: Camera,
    R,
    t,
    sun_c,
    grow_px: float = 8.0,
    min_cos: float = 0.2,
) -> float:
    """Fraction (0..1) of the pixels of the faces that pose (R, t) shows sunlit (eroded by
    grow_px) where the image is dark; 0 when the pose shows no sunlit face (nothing to test);
    1 when a vertex is behind the camera."""
    lit = lit_face_mask(model, camera, R, t, sun_c, region.mask.shape, region.factor, min_cos)
    if lit is None:
        return 1.0
    g = max(1, int(round(grow_px / region.factor)))
    lit = cv2.erode(lit.astype(np.uint8), np.ones((2 * g + 1, 2 * g + 1), np.uint8)) > 0
    n = int(np.count_nonzero(lit))
    if n == 0:
        return 0.0
    return float(np.count_nonzero(lit & ~region.mask) / n)
