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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..camera import Camera
from ..errors import InputError, NoPoseFound, check_fields
from ..validation import check_image_complete, check_input_file

REF_DIAG_PX = float(np.hypot(752.0, 580.0))  # the PRISMA image: pixel-scale parameters refer to it

SOURCE_LONG = 1  # Sobel + Hough stream (long edges)
SOURCE_SHORT = 2  # Canny + Hough stream (short features)


class ImageSizeError(NoPoseFound, InputError):
    """The image does not have the camera's size (both a NoPoseFound and an InputError)."""


@dataclass(frozen=True)
class EdgeParams:
    """Parameters of the image processing (sizes relative to the image or ROI, see module doc).

    blur_sigma_px: Gaussian smoothing sigma at the reference diagonal (scaled with the image).
    wge_percentile: percentile of the gradient magnitudes (all pixels) eliminated as weak.
    wge_min_fraction: gradients below this fraction of the strongest gradient are eliminated too.
    wge_max_fraction: cap of the WGE level as a fraction of the strongest gradient (a target that
        fills the frame must not lose its own edges to the percentile).
    roi_mass_fraction: central fraction of the strong-gradient mass kept in the ROI (per axis).
    roi_pad_fraction: ROI padding as a fraction of its size (plus `roi_pad_px`).
    roi_core_fraction / roi_max_area / roi_core_shrink / roi_core_pad: the ROI "core" is the
        cluster of gradients above `roi_core_fraction` of the strongest. When the WGE cluster
        covers more than `roi_max_area` of the image (clutter: the Earth) and the core is less
        than `roi_core_shrink` of its area, the ROI is the core padded by `roi_core_pad`.
    long_min_length / long_max_gap: Sobel-stream HoughLinesP, fractions of the ROI diagonal.
    short_min_length / short_max_gap: Canny-stream HoughLinesP, fractions of the ROI diagonal.
    min_length_px: absolute floor of segment lengths at the reference diagonal.
    canny_low / canny_high: Canny hysteresis thresholds as multiples of the WGE level.
    merge_angle_deg, merge_distance_px, merge_gap: duplicate/collinear merging tolerances
        (distance at the reference diagonal, gap as a fraction of the ROI diagonal).
    refine_radius_px: half-width of the sub-pixel search across each segment (reference scale).
    min_support: minimum fraction of a segment's length with a gradient maximum under it.
    texture_min_run / texture_angle_deg / texture_max_spacing: regular families of at least
        `texture_min_run` parallel lines spaced by less than `texture_max_spacing` (fraction of
        the ROI diagonal) are texture (solar cells): their interior lines are dropped (0 = off).
    max_segments: keep at most this many segments (longest and strongest first).
    max_residual_px: segments whose gradient peaks scatter more than this (RMS, px) about
        their line are not straight (cloud boundaries, folds) and are dropped.
    extend_px: segments are extended along their lines by up to this (plus 5 % of the longest
        segment) while the gradient continues (reference scale, per work-frame pixel).
    work_diagonal_px: the streams run on the ROI resampled (down only) to this diagonal (0 = off).
    roi_straight_area: when the gradient-mass ROI covers more than this fraction of the image
        (clutter: clouds), the ROI is located by straight-line evidence instead (0 = off): the
        cluster of long, straight, high-contrast segments with one untextured side (see
        `straight_segment_evidence`); a small "core" ROI that overlaps it is merged with it.
    roi_clutter_occupancy: the frame is cluttered when the strong-gradient cells occupy more than
        this fraction of it (or >= 10 % while the WGE percentile is above its floor).
    clutter_side_texture: over clutter, segments whose quieter side still has an intensity std
        above this (grey levels) are dropped (0 = off, the default: on the rendered Earth set it
        removes textured target edges too, 8-15 cost 1 of 51 successes).
    straight_min_length_px / straight_max_gap_px: HoughLinesP of that evidence (reference scale).
    straight_rms_px: segments whose gradient peaks scatter more than this (RMS) get no weight.
    straight_texture: intensity std (grey levels) on the quieter side of a segment at which its
        weight drops by 1/e (cloud edges are textured on both sides).
    straight_roi_pad: padding of that ROI as a fraction of the extent of its segments.
    """

    blur_sigma_px: float = 0.9
    wge_percentile: float = 93.0
    wge_min_fraction: float = 0.06
    wge_max_fraction: float = 0.25
    roi_mass_fraction: float = 0.99
    roi_pad_fraction: float = 0.06
    roi_pad_px: float = 6.0
    roi_core_fraction: float = 0.35
    roi_max_area: float = 0.45
    roi_core_shrink: float = 0.6
    roi_core_pad: float = 0.15
    long_min_length: float = 0.10
    long_max_gap: float = 0.03
    short_min_length: float = 0.04
    short_max_gap: float = 0.006
    min_length_px: float = 10.0
    canny_low: float = 0.7
    canny_high: float = 1.6
    merge_angle_deg: float = 2.5
    merge_distance_px: float = 2.0
    merge_gap: float = 0.03
    refine_radius_px: float = 2.5
    work_diagonal_px: float = 420.0
    max_residual_px: float = 0.6
    extend_px: float = 3.0
    min_support: float = 0.65
    max_segments: int = 120
    texture_min_run: int = 5
    texture_angle_deg: float = 8.0
    texture_max_spacing: float = 0.12
    roi_straight_area: float = 0.1
    roi_clutter_occupancy: float = 0.13
    clutter_side_texture: float = 0.0
    straight_min_length_px: float = 14.0
    straight_max_gap_px: float = 2.0
    straight_rms_px: float = 0.5
    straight_texture: float = 3.0
    straight_roi_pad: float = 0.25

    def __post_init__(self):
        check_fields(self, list(self.__dict__), "EdgeParams")
        if not 0 < self.wge_percentile < 100:
            raise InputError("EdgeParams.wge_percentile must be in (0, 100)")
        if not 0 < self.roi_mass_fraction <= 1:
            raise InputError("EdgeParams.roi_mass_fraction must be in (0, 1]")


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


def load_image(image) -> np.ndarray:
    """A uint8 grayscale (H, W) image from an array or an image file path.

    Colour arrays/files are converted to grayscale. InputError for unreadable files, empty
    arrays, wrong dtypes/shapes or non-finite values.
    """
    if isinstance(image, str | Path):
        path = check_input_file(image, "image file")
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"image file {path} is not a readable image")
        check_image_complete(path)
        return img
    if not isinstance(image, np.ndarray):
        raise InputError(f"image must be a numpy array or a file path, got {type(image).__name__}")
    img = image
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype != np.uint8:
            raise InputError(f"colour images must be uint8, got {img.dtype}")
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(img, code)
    if img.ndim != 2 or img.shape[0] < 16 or img.shape[1] < 16:
        raise InputError(
            f"image must be a grayscale (H, W) array of at least 16x16, got {img.shape}"
        )
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.bool_ or not np.issubdtype(img.dtype, np.number):
        raise InputError(f"image must be numeric (uint8 preferred), got {img.dtype}")
    if not np.all(np.isfinite(img)):
        raise InputError("image contains non-finite values")
    if np.issubdtype(img.dtype, np.floating) and float(img.max(initial=0.0)) <= 1.0:
        img = img * 255.0
    elif img.dtype == np.uint16:
        img = img / 257.0
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def check_image_size(image: np.ndarray, camera: Camera | None) -> None:
    if camera is not None and image.shape != (camera.height, camera.width):
        raise ImageSizeError(
            f"image is {image.shape[1]}x{image.shape[0]} px but camera '{camera.name}' is "
            f"{camera.width}x{camera.height} px"
        )


_RECTIFY_CACHE: dict = {}


def _rectify_maps(camera: Camera):
    key = (camera.width, camera.height, camera.K.tobytes(), camera.dist.tobytes())
    maps = _RECTIFY_CACHE.get(key)
    if maps is None:
        m1, m2 = cv2.initUndistortRectifyMap(
            camera.K, camera.dist, None, camera.K, (camera.width, camera.height), cv2.CV_16SC2
        )
        ones = np.full((camera.height, camera.width), 255, np.uint8)
        valid = cv2.remap(ones, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        valid = cv2.erode(valid, np.ones((5, 5), np.uint8)) == 255
        if len(_RECTIFY_CACHE) > 8:
            _RECTIFY_CACHE.clear()
        maps = _RECTIFY_CACHE[key] = (m1, m2, valid)
    return maps


def rectify_image(image: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted (ideal pinhole, same K) image and its valid-pixel mask."""
    m1, m2, valid = _rectify_maps(camera)
    out = cv2.remap(image, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out, valid


# ---------------------------------------------------------------------------------------------
# gradients, WGE, ROI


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


def side_texture(seg: np.ndarray, smooth: np.ndarray, offset_px: float) -> np.ndarray:
    """Intensity std (N,) along the quieter side of each segment (samples `offset_px` to either
    side over the central 70 % of its length): low for an edge of a uniform face or against
    space, high for a cloud boundary (texture on both sides)."""
    if len(seg) == 0:
        return np.zeros(0)
    dirs, _ = _seg_geometry(seg)
    nrm = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    fr = np.linspace(0.15, 0.85, 9)
    P = seg[:, None, :2] + fr[None, :, None] * (seg[:, None, 2:] - seg[:, None, :2])
    off = offset_px * nrm[:, None, :]
    sm = smooth.astype(np.float32)
    side_a = _bilinear(sm, (P + off)[..., 0], (P + off)[..., 1])
    side_b = _bilinear(sm, (P - off)[..., 0], (P - off)[..., 1])
    return np.minimum(side_a.std(axis=1), side_b.std(axis=1))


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


def _hough(binary: np.ndarray, min_len: float, max_gap: float, offset) -> np.ndarray:
    votes = int(max(6, round(0.5 * min_len)))
    lines = cv2.HoughLinesP(
        binary, 1.0, np.pi / 360.0, votes, minLineLength=float(min_len), maxLineGap=float(max_gap)
    )
    if lines is None:
        return np.zeros((0, 4))
    seg = lines.reshape(-1, 4).astype(float)
    seg[:, [0, 2]] += offset[0]
    seg[:, [1, 3]] += offset[1]
    return seg


def _seg_geometry(seg: np.ndarray):
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    dirs = d / np.maximum(length, 1e-12)[:, None]
    return dirs, length


def merge_segments(
    seg: np.ndarray, angle_tol_rad: float, dist_tol_px: float, gap_tol_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Merge duplicate / overlapping / collinear segments (N, 4).

    Two segments are linked when their directions differ by less than `angle_tol_rad`, every
    end-point of each lies within `dist_tol_px` of the other's line, and the gap between their
    extents along the line is below `gap_tol_px`. Linked components (transitively) are replaced
    by one segment: the length-weighted mean line, spanning the extreme end-point projections.
    Returns (merged segments (M, 4), component label (N,) of every input segment).
    """
    n = len(seg)
    if n <= 1:
        return seg.copy(), np.zeros(n, int)
    dirs, length = _seg_geometry(seg)
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    p1, p2 = seg[:, :2], seg[:, 2:]
    cos = np.abs(dirs @ dirs.T)
    # distance of j's end-points to line i: |n_i . (p_j - p1_i)|
    off1 = np.abs(np.einsum("ik,ijk->ij", normals, p1[None, :, :] - p1[:, None, :]))
    off2 = np.abs(np.einsum("ik,ijk->ij", normals, p2[None, :, :] - p1[:, None, :]))
    dist = np.maximum(off1, off2)  # [i, j]: j's end-points to line i
    # the shorter segment's end-points against the longer one's line (a short fragment's own
    # line is too uncertain to test the long segment's far end against)
    dist = np.where(length[:, None] >= length[None, :], dist, dist.T)
    # extents along the direction of the longer of the two
    a1 = np.einsum("ik,ijk->ij", dirs, p1[None, :, :] - p1[:, None, :])
    a2 = np.einsum("ik,ijk->ij", dirs, p2[None, :, :] - p1[:, None, :])
    lo_j, hi_j = np.minimum(a1, a2), np.maximum(a1, a2)
    gap_i = np.maximum(lo_j - length[:, None], -hi_j)  # gap between [0, L_i] and [lo_j, hi_j]
    longer = length[:, None] >= length[None, :]
    gap = np.where(longer, gap_i, gap_i.T)
    short = np.minimum(length[:, None], length[None, :])
    tol = np.maximum(angle_tol_rad, 2.0 * np.arctan(dist_tol_px / np.maximum(short, 1e-9)))
    link = (cos > np.cos(np.minimum(tol, np.deg2rad(10.0)))) & (dist < dist_tol_px)
    link &= gap < gap_tol_px
    np.fill_diagonal(link, False)
    ncomp, labels = connected_components(coo_matrix(link), directed=False)
    if ncomp == n:
        return seg.copy(), labels
    # component lines: total least squares through all member end-points (weighted by length)
    wsum = np.bincount(labels, 2.0 * length, ncomp)
    P = np.vstack([p1, p2])
    lab2 = np.concatenate([labels, labels])
    w2 = np.concatenate([length, length])
    cmid = (
        np.column_stack(
            [np.bincount(lab2, w2 * P[:, 0], ncomp), np.bincount(lab2, w2 * P[:, 1], ncomp)]
        )
        / np.maximum(wsum, 1e-12)[:, None]
    )
    dP = P - cmid[lab2]
    cxx = np.bincount(lab2, w2 * dP[:, 0] ** 2, ncomp)
    cyy = np.bincount(lab2, w2 * dP[:, 1] ** 2, ncomp)
    cxy = np.bincount(lab2, w2 * dP[:, 0] * dP[:, 1], ncomp)
    theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    cdir = np.column_stack([np.cos(theta), np.sin(theta)])
    d_lab = cdir[labels]
    t1 = np.sum((p1 - cmid[labels]) * d_lab, axis=1)
    t2 = np.sum((p2 - cmid[labels]) * d_lab, axis=1)
    tmin = np.full(ncomp, np.inf)
    tmax = np.full(ncomp, -np.inf)
    np.minimum.at(tmin, labels, np.minimum(t1, t2))
    np.maximum.at(tmax, labels, np.maximum(t1, t2))
    out = np.column_stack([cmid + cdir * tmin[:, None], cmid + cdir * tmax[:, None]])
    return out, labels


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = img.shape
    u = np.clip(u, 0.0, w - 1.001)
    v = np.clip(v, 0.0, h - 1.001)
    u0 = u.astype(np.int32)
    v0 = v.astype(np.int32)
    fu = u - u0
    fv = v - v0
    a = img[v0, u0]
    b = img[v0, u0 + 1]
    c = img[v0 + 1, u0]
    d = img[v0 + 1, u0 + 1]
    return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv


def refine_segments(
    seg: np.ndarray,
    mag: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    level: float,
    radius_px: float,
    step_px: float = 1.0,
    max_samples: int = 160,
    return_rms: bool = False,
):
    """Sub-pixel refit of segments (N, 4) to the gradient maximum across them.

    Samples along each segment; at each sample the gradient magnitude is searched across the
    segment within +-radius_px (bilinear, parabolic peak); samples whose peak is below `level`
    or whose gradient is not across the segment are rejected. A weighted total-least-squares
    line through the accepted peaks replaces the segment's line (end-points projected on it).
    Returns (refined segments, support fraction (N,), mean peak gradient (N,)) and, with
    `return_rms`, the RMS distance (N,) of the accepted peaks to the fitted line (straightness).
    """
    n = len(seg)
    if n == 0:
        return seg.copy(), np.zeros(0), np.zeros(0)
    dirs, length = _seg_geometry(seg)
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    ns = np.clip(np.ceil(length / step_px).astype(int), 3, max_samples)
    sid = np.repeat(np.arange(n), ns)
    start = np.concatenate([[0], np.cumsum(ns)[:-1]])
    k = np.arange(sid.size) - start[sid]
    frac = (k + 0.5) / ns[sid]
    base = seg[sid, :2] + (seg[sid, 2:] - seg[sid, :2]) * frac[:, None]
    offs = np.arange(-radius_px, radius_px + 1e-9, 0.5)
    nrm = normals[sid]
    pu = base[:, 0:1] + nrm[:, 0:1] * offs[None, :]
    pv = base[:, 1:2] + nrm[:, 1:2] * offs[None, :]
    # signed derivative across the segment: one polarity per segment (a thin bright line has
    # two edges of opposite polarity; a straight edge has one)
    dn = _bilinear(gx, pu, pv) * nrm[:, 0:1] + _bilinear(gy, pu, pv) * nrm[:, 1:2]  # (S, O)
    pos = dn.max(axis=1)
    neg = (-dn).max(axis=1)
    pol = np.where(np.bincount(sid, pos, n) >= np.bincount(sid, neg, n), 1.0, -1.0)
    prof = np.maximum(dn * pol[sid][:, None], 0.0)
    j = np.argmax(prof, axis=1)
    jc = np.clip(j, 1, len(offs) - 2)
    rows = np.arange(len(j))
    fm, f0, fp = prof[rows, jc - 1], prof[rows, jc], prof[rows, jc + 1]
    denom = fm - 2 * f0 + fp
    delta = np.where(np.abs(denom) > 1e-9, 0.5 * (fm - fp) / np.where(denom == 0, 1, denom), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    interior = (j > 0) & (j < len(offs) - 1)
    off = offs[jc] + delta * 0.5
    peak = prof[rows, j]
    pts = base + nrm * off[:, None]
    gxs = _bilinear(gx, pts[:, 0], pts[:, 1])
    gys = _bilinear(gy, pts[:, 0], pts[:, 1])
    gn = np.hypot(gxs, gys)
    across = np.abs(gxs * nrm[:, 0] + gys * nrm[:, 1]) > 0.8 * np.maximum(gn, 1e-9)
    ok = interior & (peak >= level) & across
    # trim every segment to its longest supported run (gaps up to ~8% of its samples): Hough
    # lines with large gap tolerance can bridge separate structures
    first = np.zeros(n, int)
    last = ns - 1
    for i in range(n):
        oki = np.flatnonzero(ok[start[i] : start[i] + ns[i]])
        if len(oki) < 2:
            continue
        brk = np.flatnonzero(np.diff(oki) > max(2, int(np.ceil(0.08 * ns[i]))))
        lo = np.r_[0, brk + 1]
        hi = np.r_[brk, len(oki) - 1]
        b = int(np.argmax(oki[hi] - oki[lo]))
        first[i], last[i] = oki[lo[b]], oki[hi[b]]
    inrun = (k >= first[sid]) & (k <= last[sid])
    span = (last - first + 1).astype(float)
    ok &= inrun
    wgt = np.where(ok, peak, 0.0)
    support = np.bincount(sid, ok.astype(float), n) / span
    strength = np.bincount(sid, wgt, n) / np.maximum(np.bincount(sid, ok.astype(float), n), 1)
    # weighted TLS per segment
    sw = np.bincount(sid, wgt, n)
    good = (sw > 0) & (np.bincount(sid, ok.astype(float), n) >= 3)
    sw_safe = np.where(sw > 0, sw, 1.0)
    mu = np.column_stack(
        [np.bincount(sid, wgt * pts[:, 0], n), np.bincount(sid, wgt * pts[:, 1], n)]
    )
    mu /= sw_safe[:, None]
    d = pts - mu[sid]
    cxx = np.bincount(sid, wgt * d[:, 0] ** 2, n)
    cyy = np.bincount(sid, wgt * d[:, 1] ** 2, n)
    cxy = np.bincount(sid, wgt * d[:, 0] * d[:, 1], n)
    theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # principal direction
    # residual across the fitted line (smallest principal variance): straightness
    tr_ = cxx + cyy
    det_ = cxx * cyy - cxy**2
    lam_min = 0.5 * tr_ - np.sqrt(np.maximum(0.25 * tr_**2 - det_, 0.0))
    rms = np.sqrt(np.maximum(lam_min, 0.0) / sw_safe)
    ndir = np.column_stack([np.cos(theta), np.sin(theta)])
    ndir *= np.where(np.sum(ndir * dirs, axis=1) < 0, -1.0, 1.0)[:, None]
    a_end = seg[:, :2] + (seg[:, 2:] - seg[:, :2]) * (first / ns)[:, None]
    b_end = seg[:, :2] + (seg[:, 2:] - seg[:, :2]) * ((last + 1) / ns)[:, None]
    t1 = np.sum((a_end - mu) * ndir, axis=1)
    t2 = np.sum((b_end - mu) * ndir, axis=1)
    new = np.column_stack([mu + ndir * t1[:, None], mu + ndir * t2[:, None]])
    # do not let a refit swing a segment far from its Hough line
    moved = np.maximum(
        np.hypot(*(new[:, :2] - seg[:, :2]).T), np.hypot(*(new[:, 2:] - seg[:, 2:]).T)
    )
    trimmed = (first > 0) | (last < ns - 1)
    moved_line = np.abs(np.sum((new[:, :2] - seg[:, :2]) * normals, axis=1))
    moved_line = np.maximum(moved_line, np.abs(np.sum((new[:, 2:] - seg[:, :2]) * normals, axis=1)))
    accept = good & (np.where(trimmed, moved_line, moved) < 2.0 * radius_px + 1.0)
    out = np.where(accept[:, None], new, seg)
    rms = np.where(good, rms, np.inf)
    if return_rms:
        return out, support, strength, rms
    return out, support, strength


def extend_segments(
    seg: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    level: float,
    max_px: float,
    radius_px: float = 1.5,
    cos_across: float = 0.5,
) -> np.ndarray:
    """Extend segments (N, 4) at both ends along their lines while the gradient across the line
    (same polarity as the segment's middle, above `level`, within +-radius_px) continues, by at
    most `max_px` (blur and Hough rounding shorten edges near corners)."""
    n = len(seg)
    if n == 0 or max_px < 1:
        return seg.copy()
    dirs, length = _seg_geometry(seg)
    nrm = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    g_mid = _bilinear(gx, mid[:, 0], mid[:, 1]) * nrm[:, 0]
    g_mid += _bilinear(gy, mid[:, 0], mid[:, 1]) * nrm[:, 1]
    pol = np.sign(g_mid)
    pol[pol == 0] = 1.0
    steps = np.arange(1.0, max_px + 1e-9, 1.0)
    offs = np.arange(-radius_px, radius_px + 1e-9, 0.5)
    out = seg.copy()
    for end, sgn in ((0, -1.0), (1, 1.0)):
        base = seg[:, 2 * end : 2 * end + 2]
        P = base[:, None, :] + sgn * steps[None, :, None] * dirs[:, None, :]  # (N, S, 2)
        Q = P[:, :, None, :] + offs[None, None, :, None] * nrm[:, None, None, :]  # (N, S, O, 2)
        gxs = _bilinear(gx, Q[..., 0], Q[..., 1])
        gys = _bilinear(gy, Q[..., 0], Q[..., 1])
        dn = (gxs * nrm[:, None, None, 0] + gys * nrm[:, None, None, 1]) * pol[:, None, None]
        gn = np.hypot(gxs, gys)
        ok = ((dn >= level) & (dn >= cos_across * gn)).any(axis=2)  # (N, S)
        run = np.cumprod(ok, axis=1).sum(axis=1)  # consecutive steps from the end
        out[:, 2 * end : 2 * end + 2] = base + sgn * run[:, None] * dirs
    return out


def texture_families(
    seg: np.ndarray,
    angle_tol_rad: float,
    max_spacing_px: float,
    min_run: int = 5,
    max_ratio: float = 1.7,
    same_px: float = 2.0,
) -> np.ndarray:
    """Mask (N,) of segments inside a regular family of parallel lines (solar-cell grids).

    For each segment, the segments within `angle_tol_rad` of its direction that overlap it
    side by side are ordered by their offset across it (offsets within `same_px` are one line).
    A run of at least `min_run` lines whose consecutive spacings are below `max_spacing_px` and
    within a factor `max_ratio` of each other is a texture family: its interior lines are
    flagged, the two outermost lines (the boundary of the textured area) are kept.
    """
    n = len(seg)
    flag = np.zeros(n, bool)
    if n < min_run:
        return flag
    dirs, length = _seg_geometry(seg)
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    cos = np.abs(dirs @ dirs.T)
    par = cos > np.cos(angle_tol_rad)
    for i in range(n):
        js = np.flatnonzero(par[i])
        if len(js) < min_run:
            continue
        # overlap along the direction with segment i
        a1 = (seg[js, :2] - mid[i]) @ dirs[i]
        a2 = (seg[js, 2:] - mid[i]) @ dirs[i]
        lo = np.maximum(np.minimum(a1, a2), -0.5 * length[i])
        hi = np.minimum(np.maximum(a1, a2), 0.5 * length[i])
        js = js[(hi - lo) > 0.3 * np.minimum(length[js], length[i])]
        if len(js) < min_run:
            continue
        off = (mid[js] - mid[i]) @ normals[i]
        order = np.argsort(off)
        off_s = off[order]
        # unique offsets (lines), with the segments of each
        line_id = np.concatenate([[0], np.cumsum(np.diff(off_s) > same_px)])
        starts = np.flatnonzero(np.r_[True, np.diff(line_id) > 0])
        lines_off = off_s[starts]
        if len(lines_off) < min_run:
            continue
        gaps = np.diff(lines_off)
        ok_gap = gaps < max_spacing_px
        ratio = np.maximum(gaps[1:], gaps[:-1]) / np.maximum(np.minimum(gaps[1:], gaps[:-1]), 1e-9)
        regular = ok_gap[1:] & ok_gap[:-1] & (ratio < max_ratio)  # interior line k+1 regular
        # runs of regular interior lines: a run of r interior lines spans r + 2 lines
        run = np.zeros(len(lines_off), bool)
        k = 0
        while k < len(regular):
            if not regular[k]:
                k += 1
                continue
            e = k
            while e + 1 < len(regular) and regular[e + 1]:
                e += 1
            if (e - k + 1) + 2 >= min_run:
                run[k + 1 : e + 2] = True  # interior lines of the family
            k = e + 1
        my_line = line_id[np.flatnonzero(js[order] == i)[0]]
        if run[my_line]:
            flag[i] = True
    return flag


# ---------------------------------------------------------------------------------------------
# the detector


def _or_by_label(flags: np.ndarray, labels: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n, np.int64)
    np.bitwise_or.at(out, labels, flags.astype(np.int64))
    return out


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
