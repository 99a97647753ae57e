"""Options of the pose initialization's image processing (`EdgeParams`, `edges.detect_segments`)
and its reference sizes: every size is a fraction of the image diagonal, with the 752x580
PRISMA image (`REF_DIAG_PX`) as reference."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, check_fields

REF_DIAG_PX = float(np.hypot(752.0, 580.0))  # the PRISMA image: pixel-scale parameters refer to it


SOURCE_LONG = 1  # Sobel + Hough stream (long edges)


SOURCE_SHORT = 2  # Canny + Hough stream (short features)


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
