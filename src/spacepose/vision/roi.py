"""Weak gradient elimination and the region of interest (`edges.detect_segments`, steps 1-3):
the gradient magnitude, the WGE threshold, the ROI from the remaining gradient mass, and in a
cluttered frame the ROI from straight-line evidence (`roi_from_straight_segments`)."""

from __future__ import annotations

import cv2
import numpy as np

from .edge_params import EdgeParams
from .segment_ops import _hough, _seg_geometry, merge_segments, refine_segments, side_texture


def gradient_magnitude(image: np.ndarray, sigma_px: float):
    """(smoothed uint8 image, gx, gy, |g|) with a 3x3 Sobel on the image smoothed by sigma_px."""
    if sigma_px > 0.05:
        smooth = cv2.GaussianBlur(image, (0, 0), sigma_px)
    else:
        smooth = image
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    return smooth, gx, gy, cv2.magnitude(gx, gy)


def _percentile(values: np.ndarray, q: float, max_samples: int = 400_000) -> float:
    flat = values.ravel()
    if flat.size > max_samples:
        flat = flat[:: flat.size // max_samples + 1]
    return float(np.percentile(flat, q))


def weak_gradient_elimination(
    mag: np.ndarray, percentile: float, min_fraction: float, max_fraction: float = 1.0
) -> tuple[np.ndarray, float, float]:
    """(gradient with weak values set to 0, WGE level, robust maximum gradient).

    The level is the `percentile` of all gradient magnitudes, at least `min_fraction` and at most
    `max_fraction` of the robust maximum (the 99.95th percentile, insensitive to single hot
    pixels).
    """
    gmax = max(_percentile(mag, 99.95), 1e-6)
    level = _percentile(mag, percentile)
    level = float(np.clip(level, min_fraction * gmax, max(max_fraction, min_fraction) * gmax))
    out = np.where(mag >= level, mag, 0.0).astype(np.float32)
    return out, level, gmax


def roi_from_gradient(
    wge: np.ndarray, mass_fraction: float, pad_fraction: float, pad_px: float, cell_px: int
) -> tuple[tuple[int, int, int, int], dict]:
    """ROI (u0, v0, u1, v1) around the largest cluster of strong-gradient mass.

    The mass is accumulated on a grid of `cell_px` cells; occupied cells (with at least 2% of the
    densest cell's mass) are grouped into 8-connected clusters after a one-cell dilation; the
    cluster with the largest mass is kept, and the ROI is the central `mass_fraction` of that
    cluster's mass along u and v, padded. Returns the ROI and diagnostics.
    """
    h, w = wge.shape
    gh, gw = -(-h // cell_px), -(-w // cell_px)
    padded = np.zeros((gh * cell_px, gw * cell_px), np.float32)
    padded[:h, :w] = wge
    cells = padded.reshape(gh, cell_px, gw, cell_px).sum(axis=(1, 3))
    total = float(cells.sum())
    info = {"gradient_mass": total}
    if total <= 0:
        return (0, 0, w, h), info | {
            "cluster_mass_fraction": 0.0,
            "occupied_fraction": 0.0,
            "occupancy_high": 0.0,
            "border_contact": 0.0,
            "n_clusters": 0,
        }
    occupied = cells >= 0.02 * cells.max()
    info["occupancy_high"] = float(np.mean(cells >= 0.2 * cells.max()))
    grown = cv2.dilate(occupied.astype(np.uint8), np.ones((3, 3), np.uint8))
    n, labels = cv2.connectedComponents(grown, connectivity=8)
    lab_mass = np.bincount(labels.ravel(), weights=(cells * occupied).ravel(), minlength=n)
    lab_mass[0] = 0.0
    best = int(np.argmax(lab_mass))
    keep = labels == best
    # parts of one target separated by unlit gaps: add clusters with >= 10% of the main mass
    # within half the main cluster's size
    if n > 2:
        rr, cc = np.nonzero(keep)
        r0, r1, c0, c1 = rr.min(), rr.max(), cc.min(), cc.max()
        size = np.hypot(r1 - r0 + 1, c1 - c0 + 1)
        for lab in np.flatnonzero(lab_mass >= 0.1 * lab_mass[best]):
            if lab == best:
                continue
            rl, cl = np.nonzero(labels == lab)
            gap_r = max(0, rl.min() - r1, r0 - rl.max())
            gap_c = max(0, cl.min() - c1, c0 - cl.max())
            if np.hypot(gap_r, gap_c) <= 0.5 * size:
                keep |= labels == lab
    keep &= occupied
    info["cluster_mass_fraction"] = float((cells * keep).sum() / total)
    info["occupied_fraction"] = float(occupied.mean())
    info["n_clusters"] = int(n - 1)
    mass = np.where(np.kron(keep, np.ones((cell_px, cell_px), bool))[:h, :w], wge, 0.0)
    col = np.cumsum(mass.sum(axis=0, dtype=np.float64))
    row = np.cumsum(mass.sum(axis=1, dtype=np.float64))
    lo, hi = 0.5 * (1.0 - mass_fraction), 0.5 * (1.0 + mass_fraction)
    u0, u1 = np.searchsorted(col, [lo * col[-1], hi * col[-1]])
    v0, v1 = np.searchsorted(row, [lo * row[-1], hi * row[-1]])
    # faint parts of the target (a dark solar panel) carry little mass: extend the box to the
    # cluster's cells that hold at least 5% of the densest cell's mass
    solid = keep & (cells >= 0.05 * cells.max())
    if solid.any():
        rr, cc = np.nonzero(solid)
        u0 = min(u0, cc.min() * cell_px)
        v0 = min(v0, rr.min() * cell_px)
        u1 = max(u1, min(w - 1, (cc.max() + 1) * cell_px - 1))
        v1 = max(v1, min(h - 1, (rr.max() + 1) * cell_px - 1))
    # fraction of the (unpadded) mass box perimeter that runs along the image border
    band = max(2, cell_px // 4)
    side_u, side_v = max(u1 - u0, 1), max(v1 - v0, 1)
    on_border = side_v * ((u0 <= band) + (u1 >= w - 1 - band)) + side_u * (
        (v0 <= band) + (v1 >= h - 1 - band)
    )
    info["border_contact"] = float(on_border / (2.0 * (side_u + side_v)))
    pu = pad_fraction * (u1 - u0) + pad_px
    pv = pad_fraction * (v1 - v0) + pad_px
    roi = (
        int(max(0, np.floor(u0 - pu))),
        int(max(0, np.floor(v0 - pv))),
        int(min(w, np.ceil(u1 + 1 + pu))),
        int(min(h, np.ceil(v1 + 1 + pv))),
    )
    return roi, info


def straight_segment_evidence(
    smooth: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    mag: np.ndarray,
    level: float,
    gmax: float,
    scale: float,
    params: EdgeParams,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(segments (N, 4), evidence weights (N,)) of the straight edges of the whole image.

    The target is a compact cluster of long, straight, high-contrast edges with (at least) one
    quiet side (a uniform face or space); clouds give short, wavy edges textured on both sides.
    Segments (Canny at the WGE level + HoughLinesP, merged, refit) weigh
    length^1.5 * straightness * exp(-side texture / straight_texture) * strength/gmax * support.
    """
    edges = cv2.Canny(smooth, level, level, L2gradient=True)
    if valid is not None:
        edges[~valid] = 0
    seg = _hough(
        edges, params.straight_min_length_px * scale, params.straight_max_gap_px * scale, (0, 0)
    )
    if len(seg) == 0:
        return seg, np.zeros(0)
    seg, _ = merge_segments(seg, np.deg2rad(2.5), 2.0 * scale, 6.0 * scale)
    seg, sup, stren, rms = refine_segments(seg, mag, gx, gy, level, 2.5 * scale, return_rms=True)
    _, length = _seg_geometry(seg)
    tex = side_texture(seg, smooth, 4.0 * scale)
    straight = np.clip(1.0 - rms / (params.straight_rms_px * scale), 0.0, 1.0)
    w = (length / scale) ** 1.5 * straight * np.exp(-tex / max(params.straight_texture, 1e-6))
    w *= np.clip(stren / max(gmax, 1e-6), 0.0, 1.0) * sup
    return seg, w


def _border_sides(seg: np.ndarray, h: int, w: int, band: float) -> int:
    """Image sides (0..4) that the extent of segments `seg` (N, 4) comes within `band` px of."""
    if len(seg) == 0:
        return 0
    u0, u1 = seg[:, [0, 2]].min(), seg[:, [0, 2]].max()
    v0, v1 = seg[:, [1, 3]].min(), seg[:, [1, 3]].max()
    return int(u0 <= band) + int(v0 <= band) + int(u1 >= w - 1 - band) + int(v1 >= h - 1 - band)


def roi_from_straight_segments(
    shape: tuple[int, int],
    seg: np.ndarray,
    weight: np.ndarray,
    cell_px: int,
    pad_px: float,
    pad_fraction: float = 0.25,
    min_mass: float = 0.5,
    max_link_cells: int = 3,
) -> tuple[int, int, int, int] | None:
    """ROI around the densest cluster of straight-line evidence (None without evidence).

    The weights are spread along the segments on a grid of `cell_px` cells; the peak of the
    smoothed grid seeds the cluster of cells with >= 5 % of the densest cell's weight
    (8-connected after a dilation by one cell, or by up to `max_link_cells` cells until the
    cluster holds `min_mass` of the total evidence); the ROI is the extent of the segments
    whose midpoints lie in that cluster, padded by `pad_fraction` of its size plus `pad_px`.
    """
    h, w = shape
    if len(seg) == 0 or not np.any(weight > 0):
        return None
    gh, gw = -(-h // cell_px), -(-w // cell_px)
    fr = np.linspace(0.0, 1.0, 7)
    P = seg[:, None, :2] + fr[None, :, None] * (seg[:, None, 2:] - seg[:, None, :2])
    ci = np.clip((P[..., 1] // cell_px).astype(int), 0, gh - 1).ravel()
    cj = np.clip((P[..., 0] // cell_px).astype(int), 0, gw - 1).ravel()
    cells = np.zeros((gh, gw), np.float64)
    np.add.at(cells, (ci, cj), np.repeat(weight / len(fr), len(fr)))
    smooth = cv2.GaussianBlur(cells.astype(np.float32), (0, 0), 1.5)
    r, c = np.unravel_index(int(np.argmax(smooth)), smooth.shape)
    occupied = (cells >= 0.05 * cells.max()).astype(np.uint8)
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    mi = np.clip((mid[:, 1] // cell_px).astype(int), 0, gh - 1)
    mj = np.clip((mid[:, 0] // cell_px).astype(int), 0, gw - 1)
    total = float(weight[weight > 0].sum())
    sel = None
    # a target larger than the frame breaks its outline into fragments (a textured face's
    # jagged edge) farther apart than one cell: grow the link distance until the cluster holds
    # most of the straight evidence, unless it then spans the frame (3 or 4 sides: the Earth)
    for link in range(1, max_link_cells + 1):
        grown = cv2.dilate(occupied, np.ones((2 * link + 1, 2 * link + 1), np.uint8))
        _, labels = cv2.connectedComponents(grown, connectivity=8)
        if labels[r, c] == 0:
            return None
        keep = labels == labels[r, c]
        s_k = keep[mi, mj] & (weight > 0)
        if sel is not None and _border_sides(seg[s_k], h, w, cell_px) >= 3:
            break
        sel = s_k
        if float(weight[sel].sum()) >= min_mass * total:
            break
    if sel is None or not sel.any():
        return None
    S = seg[sel]
    u0, u1 = S[:, [0, 2]].min(), S[:, [0, 2]].max()
    v0, v1 = S[:, [1, 3]].min(), S[:, [1, 3]].max()
    pu = pad_fraction * (u1 - u0) + pad_px
    pv = pad_fraction * (v1 - v0) + pad_px
    return (
        int(max(0, np.floor(u0 - pu))),
        int(max(0, np.floor(v0 - pv))),
        int(min(w, np.ceil(u1 + 1 + pu))),
        int(min(h, np.ceil(v1 + 1 + pv))),
    )


# ---------------------------------------------------------------------------------------------
# segments: Hough, merging, refinement
