"""Image processing of the pose initialization: weak gradient elimination and line segments.

Sharma, Ventura & D'Amico (JSR 2018) / Sharma & D'Amico, "Pose initialization", routine 1:

1. gradient magnitude (3x3 Sobel) of the lightly smoothed image;
2. weak gradient elimination (WGE): gradients below a percentile of the image's gradient
   distribution (clipped to [min, max] fractions of the strongest gradient) are set to zero.
   Soft Earth texture, noise and shading gradients drop out; the target's edges remain;
3. region of interest (ROI) from the remaining gradient mass: the largest cluster of strong
   gradient on a coarse grid (plus nearby clusters of >= 10 % of its mass: parts separated by
   unlit gaps), cut to a central fraction of its mass, extended to its faint cells and padded.
   When that cluster fills most of the frame (high-contrast clouds survive WGE), the ROI is the
   "core" cluster of the very strongest gradients instead. When the frame is cluttered (strong
   gradient spread over many cells) and the cluster is large, the ROI is located by straight-line
   evidence instead (`straight_segment_evidence`): the target is a compact cluster of long,
   straight, high-contrast edges with a quiet side, clouds give short wavy edges textured on
   both sides; a "core" ROI that overlaps that cluster is merged with it (`Segments.stats`:
   "clutter", "roi_mode" in wge / core / straight / core+straight);
4. the ROI is resampled (down only) to a fixed work diagonal, so that feature sizes are the
   same at 3 m and 30 m, fine texture averages out and the cost is bounded; two streams run on
   it: (a) the Sobel gradient thresholded at the WGE level and thinned, then HoughLinesP tuned
   for long edges (large gap tolerance: truncated / partly shadowed edges); (b) Canny with
   hysteresis around the WGE level, then HoughLinesP tuned for short features (antennae);
5. fusion of the two streams: merging of duplicate / collinear segments (TLS line through the
   members), a sub-pixel refit of every segment to the gradient maximum across it (one edge
   polarity per segment, trimmed to its longest supported run), removal of unsupported or
   curved segments and of the interior lines of regular parallel families (solar-cell grids);
   back in full-resolution pixels, a final refit, end extension along the gradient and merge.

Every size is a fraction of the image diagonal (noise/blur scale, with the 752x580 PRISMA image
as reference) or of the ROI / work diagonal (feature lengths), so the same parameters work for
752x580 and 1920x1200 images. All steps are vectorised (numpy + OpenCV).

When a `Camera` with distortion is given, the image is first rectified (undistorted to the ideal
pinhole image with the same K) so that straight edges stay straight for the Hough transform; the
returned segments are then in ideal (undistorted) pixel coordinates (`Segments.rectified`).
Coordinates follow docs/conventions.md: (u, v) with u right, v down, OpenCV pixel centres.

This module holds `Segments` and `detect_segments` (the steps put together); the steps are in
`image_io` (reading, size checks, rectification), `roi` (steps 1-3), `segment_ops` (Hough,
merge, refit, extension, texture families) and `edge_params` (`EdgeParams`); their public names
are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import Camera
from .edge_params import REF_DIAG_PX, SOURCE_LONG, SOURCE_SHORT, EdgeParams
from .image_io import ImageSizeError, check_image_size, load_image, rectify_image
from .roi import (
    _percentile,
    gradient_magnitude,
    roi_from_gradient,
    roi_from_straight_segments,
    straight_segment_evidence,
    weak_gradient_elimination,
)
from .segment_ops import (
    _hough,
    _or_by_label,
    extend_segments,
    merge_segments,
    refine_segments,
    side_texture,
    texture_families,
)

__all__ = [
    "check_image_size",
    "detect_segments",
    "draw_segments",
    "EdgeParams",
    "extend_segments",
    "gradient_magnitude",
    "ImageSizeError",
    "load_image",
    "merge_segments",
    "rectify_image",
    "REF_DIAG_PX",
    "refine_segments",
    "roi_from_gradient",
    "roi_from_straight_segments",
    "Segments",
    "side_texture",
    "SOURCE_LONG",
    "SOURCE_SHORT",
    "straight_segment_evidence",
    "texture_families",
    "weak_gradient_elimination",
]


@dataclass(frozen=True, eq=False)
class Segments:
    """Detected line segments.

    endpoints: (N, 4) [u1, v1, u2, v2] in pixels (ideal/undistorted pixels when `rectified`).
    source: (N,) bit mask of the streams that found it (1 long/Sobel, 2 short/Canny).
    strength: (N,) mean gradient magnitude along the segment (same units as `wge_threshold`).
    support: (N,) fraction of the segment's length with a gradient maximum under it.
    roi: (u0, v0, u1, v1) region of interest (u1, v1 exclusive), pixels.
    image_shape: (height, width).
    rectified: True if the image was undistorted with the camera before detection.
    wge_threshold: the WGE level (gradient magnitude units of a 3x3 Sobel on 0..255 images).
    stats: scalar diagnostics (gradient levels, mass fractions, border contact, timings).
    debug: intermediate images (gradient, wge, edges_long, edges_short, rectified image, ...).
    """

    endpoints: np.ndarray
    source: np.ndarray
    strength: np.ndarray
    support: np.ndarray
    roi: tuple[int, int, int, int]
    image_shape: tuple[int, int]
    rectified: bool
    wge_threshold: float
    stats: dict = field(default_factory=dict)
    debug: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.endpoints)

    @property
    def lengths(self) -> np.ndarray:
        d = self.endpoints[:, 2:] - self.endpoints[:, :2]
        return np.hypot(d[:, 0], d[:, 1])

    @property
    def directions(self) -> np.ndarray:
        """Unit directions (N, 2) from end-point 1 to end-point 2."""
        d = self.endpoints[:, 2:] - self.endpoints[:, :2]
        return d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]

    @property
    def angles(self) -> np.ndarray:
        """Line orientation in [0, pi) (rad)."""
        d = self.endpoints[:, 2:] - self.endpoints[:, :2]
        return np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)

    @property
    def midpoints(self) -> np.ndarray:
        return 0.5 * (self.endpoints[:, :2] + self.endpoints[:, 2:])

    @property
    def roi_diagonal_px(self) -> float:
        u0, v0, u1, v1 = self.roi
        return float(np.hypot(u1 - u0, v1 - v0))


# ---------------------------------------------------------------------------------------------
# input checks and rectification


def detect_segments(
    image, camera: Camera | None = None, params: EdgeParams = EdgeParams()
) -> Segments:
    """Line segments of the target in `image` (array or file path).

    With a camera: the image size is checked (ImageSizeError) and, if the camera has distortion,
    the image is rectified first (segments in ideal pixels, `Segments.rectified = True`).
    Never raises for an image without a target: it returns few/no segments and the statistics
    (`Segments.stats`) that `pose_init` uses to decide on NoPoseFound.
    """
    img = load_image(image)
    check_image_size(img, camera)
    h, w = img.shape
    scale = float(np.hypot(w, h)) / REF_DIAG_PX
    valid = None
    rectified = False
    if camera is not None and camera.has_distortion:
        img, valid = rectify_image(img, camera)
        rectified = True
    p = params
    stats: dict = {"scale": scale, "mean_intensity": float(img.mean())}
    stats["saturated_fraction"] = float(np.count_nonzero(img >= 250)) / img.size
    stats["intensity_std"] = float(img.std())

    smooth, gx, gy, mag = gradient_magnitude(img, p.blur_sigma_px * scale)
    if valid is not None:
        mag[~valid] = 0.0
    wge, level, gmax = weak_gradient_elimination(
        mag, p.wge_percentile, p.wge_min_fraction, p.wge_max_fraction
    )
    stats.update(gradient_max=gmax, wge_threshold=level)
    stats["wge_fraction"] = float(np.count_nonzero(wge)) / wge.size
    cell = max(4, int(round(12 * scale)))
    roi, roi_info = roi_from_gradient(
        wge, p.roi_mass_fraction, p.roi_pad_fraction, p.roi_pad_px * scale, cell
    )
    stats.update(roi_info)
    # the strongest gradients locate the target even over a high-contrast Earth; the WGE cluster
    # grows that core to the target's fainter parts unless it spreads far beyond it (clutter)
    area_wge = (roi[2] - roi[0]) * (roi[3] - roi[1]) / float(w * h)
    level_hi = max(level, p.roi_core_fraction * gmax)
    stats["roi_mode"] = "wge"
    if level_hi > level:
        core = np.where(mag >= level_hi, mag, 0.0).astype(np.float32)
        roi_c, info_c = roi_from_gradient(
            core, p.roi_mass_fraction, p.roi_pad_fraction, p.roi_pad_px * scale, cell
        )
        stats["occupancy_core"] = info_c["occupancy_high"]
        stats["border_contact_core"] = info_c["border_contact"]
        area = (roi[2] - roi[0]) * (roi[3] - roi[1])
        area_c = max((roi_c[2] - roi_c[0]) * (roi_c[3] - roi_c[1]), 1)
        if area > p.roi_max_area * w * h and area_c < p.roi_core_shrink * area:
            cw_, ch_ = roi_c[2] - roi_c[0], roi_c[3] - roi_c[1]
            pu, pv = int(p.roi_core_pad * cw_), int(p.roi_core_pad * ch_)
            roi = (
                max(0, roi_c[0] - pu),
                max(0, roi_c[1] - pv),
                min(w, roi_c[2] + pu),
                min(h, roi_c[3] + pv),
            )
            stats["roi_mode"] = "core"
            stats["border_contact"] = info_c["border_contact"]
    else:
        stats["occupancy_core"] = roi_info["occupancy_high"]
        stats["border_contact_core"] = roi_info["border_contact"]
    # clutter (clouds) spreads the gradient mass: locate the target by straight-line evidence
    # clutter: strong gradient spread over many cells, or more than (100 - percentile) % of the
    # frame above the WGE floor (a target against space leaves most of the frame flat)
    occ = roi_info.get("occupied_fraction", 0.0)
    unclipped = _percentile(mag, p.wge_percentile) >= p.wge_min_fraction * gmax
    clutter = occ >= p.roi_clutter_occupancy or (unclipped and occ >= 0.1)
    stats["clutter"] = bool(clutter)
    if clutter and p.roi_straight_area > 0 and area_wge > p.roi_straight_area and gmax >= 4.0:
        sseg, sw = straight_segment_evidence(smooth, gx, gy, mag, level, gmax, scale, p, valid)
        roi_s = roi_from_straight_segments((h, w), sseg, sw, cell, 8.0 * scale, p.straight_roi_pad)
        stats["n_straight_evidence"] = len(sseg)
        if roi_s is not None:
            overlap = max(0, min(roi[2], roi_s[2]) - max(roi[0], roi_s[0])) * max(
                0, min(roi[3], roi_s[3]) - max(roi[1], roi_s[1])
            )
            if stats["roi_mode"] == "core" and overlap > 0:
                roi = (
                    min(roi[0], roi_s[0]),
                    min(roi[1], roi_s[1]),
                    max(roi[2], roi_s[2]),
                    max(roi[3], roi_s[3]),
                )
                stats["roi_mode"] = "core+straight"
            else:
                roi = roi_s
                stats["roi_mode"] = "straight"
                bs = max(2, cell // 4)
                sides = (
                    (roi[0] <= bs)
                    + (roi[2] >= w - 1 - bs)
                    + (roi[1] <= bs)
                    + (roi[3] >= h - 1 - bs)
                )
                stats["border_contact"] = 0.25 * float(sides) if sides >= 2 else 0.0
    u0, v0, u1, v1 = roi
    roi_diag = float(np.hypot(u1 - u0, v1 - v0))
    stats["roi_area_fraction"] = (u1 - u0) * (v1 - v0) / float(w * h)
    band = max(2, int(round(3 * scale)))
    stats["roi_border_sides"] = int(
        (u0 <= band) + (v0 <= band) + (u1 >= w - band) + (v1 >= h - band)
    )
    debug = {"gradient": mag, "wge": wge, "smooth": smooth}
    if rectified:
        debug["rectified"] = img

    empty = Segments(
        np.zeros((0, 4)),
        np.zeros(0, np.int8),
        np.zeros(0),
        np.zeros(0),
        roi,
        (h, w),
        rectified,
        level,
        stats,
        debug,
    )
    if gmax < 4.0 or roi_diag < 8:
        stats["n_raw_long"] = stats["n_raw_short"] = 0
        return empty

    # ---- work frame: the ROI crop, downsampled when the target is large (the streams then see
    # the target at a normalised size: consistent feature scales, fine texture averaged out,
    # bounded cost). x_full = (x_work + 0.5) / f - 0.5 + (u0, v0).
    f = min(1.0, p.work_diagonal_px / max(roi_diag, 1.0)) if p.work_diagonal_px > 0 else 1.0
    stats["work_scale"] = f
    if f < 0.95:
        crop = img[v0:v1, u0:u1]
        wsz = (max(8, int(round((u1 - u0) * f))), max(8, int(round((v1 - v0) * f))))
        work = cv2.resize(crop, wsz, interpolation=cv2.INTER_AREA)
        fx_, fy_ = wsz[0] / (u1 - u0), wsz[1] / (v1 - v0)
        wscale = 1.0  # the work image is at the reference scale
        wsmooth, wgx, wgy, wmag = gradient_magnitude(work, p.blur_sigma_px)
        wvalid = None
        if valid is not None:
            wvalid = (
                cv2.resize(
                    valid[v0:v1, u0:u1].astype(np.uint8), wsz, interpolation=cv2.INTER_NEAREST
                )
                > 0
            )
            wmag[~wvalid] = 0.0
    else:
        fx_ = fy_ = 1.0
        wscale = scale
        wsmooth, wgx, wgy, wmag = (
            smooth[v0:v1, u0:u1],
            gx[v0:v1, u0:u1],
            gy[v0:v1, u0:u1],
            mag[v0:v1, u0:u1],
        )
        wvalid = None if valid is None else valid[v0:v1, u0:u1]
    wdiag = float(np.hypot(*wsmooth.shape))
    # stream (a): Sobel gradient at the WGE level, thinned (non-maximum suppression) -> long edges
    edges_long = cv2.Canny(wsmooth, level, level, L2gradient=True)
    # stream (b): Canny hysteresis around the WGE level -> short features
    edges_short = cv2.Canny(wsmooth, p.canny_low * level, p.canny_high * level, L2gradient=True)
    if wvalid is not None:
        edges_long[~wvalid] = 0
        edges_short[~wvalid] = 0
    debug["edges_long"], debug["edges_short"] = edges_long, edges_short
    min_px = p.min_length_px * wscale
    seg_l = _hough(
        edges_long,
        max(min_px * 2, p.long_min_length * wdiag),
        max(2.0, p.long_max_gap * wdiag),
        (0, 0),
    )
    seg_s = _hough(
        edges_short,
        max(min_px, p.short_min_length * wdiag),
        max(1.0, p.short_max_gap * wdiag),
        (0, 0),
    )
    stats["n_raw_long"], stats["n_raw_short"] = len(seg_l), len(seg_s)
    seg = np.vstack([seg_l, seg_s])
    src = np.concatenate([np.full(len(seg_l), SOURCE_LONG), np.full(len(seg_s), SOURCE_SHORT)])
    if len(seg) == 0:
        return empty
    merge_args = (
        np.deg2rad(p.merge_angle_deg),
        p.merge_distance_px * wscale,
        p.merge_gap * wdiag,
    )
    seg, lab = merge_segments(seg, *merge_args)
    src = _or_by_label(src, lab, len(seg))
    seg, support, strength, rms = refine_segments(
        seg, wmag, wgx, wgy, level, p.refine_radius_px * wscale, return_rms=True
    )
    keep = (support >= p.min_support) & (np.hypot(*(seg[:, 2:] - seg[:, :2]).T) >= min_px)
    keep &= rms <= p.max_residual_px * wscale
    stats["n_curved"] = int(np.count_nonzero(rms > p.max_residual_px * wscale))
    seg, src, support, strength = seg[keep], src[keep], support[keep], strength[keep]
    if len(seg) > 1:  # refits can make near-duplicates coincide
        seg2, lab2 = merge_segments(seg, *merge_args)
        if len(seg2) < len(seg):
            ncomp = len(seg2)
            src = _or_by_label(src, lab2, ncomp)
            wl = np.hypot(*(seg[:, 2:] - seg[:, :2]).T)
            support = np.bincount(lab2, support * wl, ncomp) / np.bincount(lab2, wl, ncomp)
            strength = np.bincount(lab2, strength * wl, ncomp) / np.bincount(lab2, wl, ncomp)
            seg = seg2
    if p.texture_min_run > 0 and len(seg) >= p.texture_min_run:
        tex = texture_families(
            seg,
            np.deg2rad(p.texture_angle_deg),
            p.texture_max_spacing * wdiag,
            p.texture_min_run,
        )
        stats["n_texture"] = int(tex.sum())
        seg, src, support, strength = seg[~tex], src[~tex], support[~tex], strength[~tex]
        if tex.any():
            debug["texture_segments_work"] = tex
    # back to full-image pixels; final sub-pixel refit and end extension at full resolution
    seg = seg.copy()
    seg[:, [0, 2]] = (seg[:, [0, 2]] + 0.5) / fx_ - 0.5 + u0
    seg[:, [1, 3]] = (seg[:, [1, 3]] + 0.5) / fy_ - 0.5 + v0
    if len(seg):
        if f < 0.95:
            radius = p.refine_radius_px * scale / f
            seg2, sup2, _ = refine_segments(seg, mag, gx, gy, 0.5 * level, radius)
            seg = np.where((sup2 >= 0.5)[:, None], seg2, seg)
        ext = p.extend_px * scale / f + 0.05 * np.hypot(*(seg[:, 2:] - seg[:, :2]).T).max()
        seg = extend_segments(seg, gx, gy, level, ext, radius_px=max(1.0, scale), cos_across=0.85)
        if len(seg) > 1:  # the full-resolution refit can make near-duplicates coincide
            full_args = (
                np.deg2rad(p.merge_angle_deg),
                p.merge_distance_px * scale,
                p.merge_gap * roi_diag,
            )
            seg2, lab2 = merge_segments(seg, *full_args)
            if len(seg2) < len(seg):
                ncomp = len(seg2)
                src = _or_by_label(src, lab2, ncomp)
                wl = np.hypot(*(seg[:, 2:] - seg[:, :2]).T)
                support = np.bincount(lab2, support * wl, ncomp) / np.bincount(lab2, wl, ncomp)
                strength = np.bincount(lab2, strength * wl, ncomp) / np.bincount(lab2, wl, ncomp)
                seg = seg2
    if clutter and p.clutter_side_texture > 0 and len(seg):
        # over clutter, edges textured on both sides are cloud boundaries, not the target
        tex = side_texture(seg, smooth, 4.0 * scale)
        quiet = tex <= p.clutter_side_texture
        stats["n_textured_sides"] = int(np.count_nonzero(~quiet))
        seg, src, support, strength = seg[quiet], src[quiet], support[quiet], strength[quiet]
    lengths = np.hypot(*(seg[:, 2:] - seg[:, :2]).T)
    order = np.argsort(-(lengths * np.sqrt(np.maximum(strength, 1e-9)) * support))[: p.max_segments]
    stats["n_segments"] = len(order)
    return Segments(
        endpoints=seg[order],
        source=src[order].astype(np.int8),
        strength=strength[order],
        support=support[order],
        roi=roi,
        image_shape=(h, w),
        rectified=rectified,
        wge_threshold=level,
        stats=stats,
        debug=debug,
    )


def draw_segments(image: np.ndarray, segments, color=(0, 255, 0), thickness: int = 1) -> np.ndarray:
    """BGR copy of `image` with segments (Segments or (N, 4)) drawn (debugging / overlays)."""
    ep = segments.endpoints if isinstance(segments, Segments) else np.asarray(segments, float)
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    for u1, v1, u2, v2 in np.rint(ep).astype(int):
        cv2.line(out, (int(u1), int(v1)), (int(u2), int(v2)), color, thickness, cv2.LINE_AA)
    return out
