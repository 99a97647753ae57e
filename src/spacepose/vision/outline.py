"""The outline test of the association (`tracking.associate`, `TrackParams.outline_probe_px`).

With space behind the target, a model edge on the target's outline (the projected model's
silhouette lies on one side of it only) separates the target from the black sky: the image
edge that is that model edge is dark on its outer side. An edge the wireframe lacks and that
lies inside the target (a solar-cell gap next to a panel's rim, a blanket seam, a shadow) has
the target on both sides. When the rim itself is faint (a dark panel against space) such an
inner edge is often the nearest detection to a prediction that is a few cm off, and taking it
for the rim holds the pose at the wrong range or attitude under a small covariance
(tumble_c seed 3702: a symmetric rival 15 cm too far in range under a 2.4 cm sigma; the
intermediate_axis_b seed 3602 track: the panel's rim on a cell gap 8 px inside it). The test
never adds a match: it only removes a pair (model outline edge, detection) whose outer side is
brighter than the frame's dark level, so where the target itself is dark (in shadow, eclipse)
nothing changes.

- `segment_sides`: per detected segment, the median intensity a few pixels either side of it
  (once per frame, `tracker.detect` with `dark_background`).
- `outline_sides`: per projected model line, which side of it is outside the model's
  silhouette at the pose (`silhouette.silhouette_mask`), or 0 (both sides target, edge partly
  inside, at the image border, a thin part).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from .model_lines import ModelLines
from .silhouette import silhouette_mask
from .verify import dark_level

__all__ = ["SegmentSides", "bright_outer_side", "outline_sides", "segment_sides"]

_FRACTIONS = np.array([0.2, 0.35, 0.5, 0.65, 0.8])
INNER_RATIO = 0.6  # an outer side under this fraction of the inner side's level is dark


@dataclass(frozen=True)
class SegmentSides:
    """dn (N, 2): the median intensity beside each segment [u1, v1, u2, v2], at probe_px along
    its normal n = [-dv, du] / L (column 0) and against it (column 1), NaN where the samples
    fall outside the image; dark_dn: the frame's dark level (`verify.dark_level`)."""

    dn: np.ndarray
    dark_dn: float
    probe_px: float


def _sample(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Nearest-pixel intensities at pts (..., 2) [u, v]; NaN outside the image."""
    h, w = gray.shape[:2]
    u = np.rint(pts[..., 0]).astype(np.int64)
    v = np.rint(pts[..., 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(u.shape, np.nan)
    out[inside] = gray[v[inside], u[inside]]
    return out


def segment_sides(
    gray: np.ndarray,
    segments: np.ndarray,
    probe_px: float = 3.0,
    dark_fraction: float = 0.08,
    min_dn: float = 8.0,
) -> SegmentSides:
    """The intensities beside each segment (N, 4) of the uint8 image `gray` (H, W) (or
    (H, W, 3), averaged), in the pixels of the segments (a rectified image for rectified
    segments): 5 points from 20 % to 80 % of its length, probe_px either side. The dark level
    is `verify.dark_level(gray, dark_fraction)`, at least min_dn."""
    g = np.asarray(gray)
    if g.ndim == 3:
        g = g.mean(axis=2)
    g8 = g if g.dtype == np.uint8 else None  # the dark level's histogram (same numbers)
    g = g.astype(np.float32)
    seg = np.asarray(segments, float).reshape(-1, 4)
    a, b = seg[:, :2], seg[:, 2:]
    d = b - a
    L = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / L[:, None]
    mid = a[:, None, :] + _FRACTIONS[None, :, None] * d[:, None, :]  # (N, 5, 2)
    dn = np.full((len(seg), 2), np.nan)
    for col, s in enumerate((1.0, -1.0)):
        vals = _sample(g, mid + s * float(probe_px) * n[:, None, :])
        ok = np.isfinite(vals).sum(axis=1) >= 3
        if ok.any():
            dn[ok, col] = np.nanmedian(vals[ok], axis=1)
    level = dark_level(g if g8 is None else g8, dark_fraction, float(min_dn))
    return SegmentSides(dn, level, float(probe_px))


def outline_sides(model, camera: Camera, R, t, ml: ModelLines, probe_px: float) -> np.ndarray:
    """(M,) for each projected model line of `ml` (at pose R, t): +1 if the side along its
    normal [-dv, du] / L (uv1 -> uv2) is outside the model's silhouette and the other inside,
    -1 for the converse, 0 otherwise (both sides on the target, mixed along the line, outside
    the image, a thin edge, no faces), sampled at 3 points along it: outside at probe_px and
    2 probe_px, inside at probe_px."""
    M = len(ml)
    out = np.zeros(M, np.int8)
    if M == 0 or not model.faces:
        return out
    shape = (int(camera.height), int(camera.width))
    mask = silhouette_mask(model, camera, R, t, shape, 1)
    if mask is None:
        return out
    d = ml.uv2 - ml.uv1
    L = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / L[:, None]
    f = np.array([0.25, 0.5, 0.75])
    mid = ml.uv1[:, None, :] + f[None, :, None] * d[:, None, :]
    # outside at the image's probe distance and at twice it (a sliver of the target beside
    # the line, a panel's side face seen at a grazing angle, is not sky), inside at the probe
    offs = [float(probe_px) * n[:, None, :], 2.0 * float(probe_px) * n[:, None, :]]
    plus = np.concatenate([_sample(mask, mid + o) for o in offs], axis=1)
    minus = np.concatenate([_sample(mask, mid - o) for o in offs], axis=1)
    known = np.isfinite(plus).all(axis=1) & np.isfinite(minus).all(axis=1)
    k = len(f)
    p_out, m_out = (plus == 0).all(axis=1), (minus == 0).all(axis=1)
    p_in, m_in = (plus[:, :k] > 0).all(axis=1), (minus[:, :k] > 0).all(axis=1)
    out[known & p_out & m_in] = 1
    out[known & m_out & p_in] = -1
    out[ml.extra_px > 0] = 0  # a thin part: its two sides are sky (`_thin_sides`)
    return out


def bright_outer_side(ud: np.ndarray, nm: np.ndarray, sides: SegmentSides, outer) -> np.ndarray:
    """(N, M) bool: pairs (segment i, model line j) where j is an outline edge (`outer` (M,)
    from `outline_sides`) and segment i's side towards the outside of j (ud (N, 2) the
    segments' unit directions, nm (M, 2) the model lines' unit normals) is brighter than the
    dark level and than INNER_RATIO times its other side: not the target's outline (an edge
    inside the target has it on both sides; beside a true rim the sky may sit a few DN over
    the dark level in the halo of a lit face: tumble_d seed 3803, 9-10 DN against 20-56)."""
    outer = np.asarray(outer, float)
    nd = np.column_stack([-ud[:, 1], ud[:, 0]])
    s = (nd @ nm.T) * outer[None, :]
    dn_out = np.where(s > 0, sides.dn[:, 0:1], sides.dn[:, 1:2])
    dn_in = np.where(s > 0, sides.dn[:, 1:2], sides.dn[:, 0:1])
    with np.errstate(invalid="ignore"):
        # bright: above the dark level, and not much darker than the other side (the halo of
        # a lit face beside a true rim is a few DN over the dark level, far under the face)
        bright = (dn_out > sides.dark_dn) & (dn_out > INNER_RATIO * dn_in)
        return (outer[None, :] != 0) & bright
