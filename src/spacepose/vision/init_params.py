"""The options of pose initialization (`initialize_pose`): the image processing, the feature
groups, the hypotheses' ranking and refinement, the whole-image verification, the view-sphere
fallback and the answer's thresholds (docs/pose_init.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .edges import EdgeParams
from .groups import GROUP_KINDS, ImageGroupParams, ModelGroupParams
from .verify import VerifyParams


@dataclass(frozen=True)
class InitParams:
    """Parameters of `initialize_pose` (pixel values at the 752x580 reference diagonal; they
    scale with the image diagonal).

    range_m: range prior (m) of the target centre (z in the camera frame), widened by
        `range_slack` (fraction) on both sides.
    kinds: feature-group kinds that form hypotheses.
    max_hypotheses: cap on PnP solves (the largest image groups are kept first).
    n_prescreen: best solutions of the chamfer ranking re-scored with a light coverage term.
    n_coverage: best of those re-scored with the full coverage term (texture-aware).
    n_refine: solutions refined (the paper refines five; 8 here, see docs).
    n_model_samples: sample points on the model edges for scoring.
    dt_bins: orientation bins of the oriented distance transform.
    tau_px / tau_fraction: truncation of the chamfer distance (max of px and ROI fraction).
    inlier_px: a model sample is explained by the image within this distance.
    gates_px / gate_fraction: association gates of the successive refinement passes (the first
        is max(gate_px, gate_fraction * ROI diagonal)).
    inner_iterations: Gauss-Newton steps per refinement pass.
    huber_px: Huber threshold of the refinement.
    max_reprojection_error_px, min_inlier_fraction, min_coverage, min_score: trust thresholds.
    min_segments: fewer detected segments -> NoPoseFound.
    max_outside_fraction: more of the model outside the frame -> NoPoseFound.
    blank_std / saturated_fraction / noise_occupancy / max_border_contact: image checks.
    antenna_weight: weight of thin parts (antennae) per metre in the final score: they are
        what breaks the near-symmetry of the body and panel.
    outside_penalty: weight, in the coverage, of detected segments outside the projected target
        that the pose leaves unexplained (1 = plain coverage).
    coverage_beta: the score is the F-beta of inlier fraction and coverage (beta > 1 favours
        explaining the detected edges over seeing every model edge).
    clutter_coverage_beta: the beta used instead of `coverage_beta` when the frame is cluttered
        (`Segments.stats["clutter"]`: the Earth, clouds) and > 0: there the target's dark parts
        vanish against the dark ocean, so missing model edges say little, while the detected
        straight edges near the target are (after the straight-line ROI) mostly the target's.
    region_weight: the final score is multiplied by (1 - region_weight * H), H the intensity
        inhomogeneity of the projected faces and of a background band (0 = off).
    compact_roi_fraction: an ROI up to this fraction of the image is taken to isolate the target:
        all its detected segments count in the coverage; otherwise (clutter, the Earth) only the
        segments near each pose's projection do.
    n_alternatives: the best refined candidates whose symmetric alternatives (model symmetries,
        weak-perspective mirror flips) are refined and scored too.
    mirror_partners: the verified candidates' alternatives also include the weak-perspective
        (Necker) flips about the lit part's plane for the axis mirrors that are not model
        symmetries (`ModelFeatures.partial_mirrors`), as rivals only: when only a
        mirror-symmetric part of the target is lit, the flip explains the image as well and
        lowers the confidence. Off by default: on 180 realistic renders it turned one confident
        wrong answer into a refusal and refused two right ones (docs/pose_init.md).
    dark_stretch_dn: with `dark_background`, an image that gets no answer is tried again with
        its dark end stretched by a log tone map of this scale (DN above the sky;
        `image_io.stretch_dark`; 0 = off): a back-lit target's shadowed faces, 4-6 DN above
        the black sky, then show the outline that a single lit face leaves ambiguous. Off by
        default: on 140 black-sky renders it answered 25 more right and 8 more wrong (precision
        92.8 -> 87.3 %); the image loop, whose validation and parallel hypotheses stand behind
        its initialization, uses 8 (`vision.tracker.TrackerParams.init`).
    body_flips: the verified candidates' alternatives also include the rotations of the bus's
        bounding box that are not model symmetries (`ModelFeatures.body_rotations`: a box maps
        onto itself under 180 deg about each axis; the panel and the antennae break it):
        "off", "rival" (rivals only, like mirror_partners; the default: on 288 images it
        turned one confident wrong answer into a refusal and changed nothing else) or
        "candidate" (they may win; the same outcome there).

    Whole-image verification (`verify`, docs/pose_init.md):
    verify: VerifyParams of the dense edge evidence and the robust dense fit.
    n_verify: refined candidates fitted densely and verified (0 = the paper's segment score).
    n_perturb / perturb_deg / perturb_below: multi-start of the best few by +-perturb_deg about
        the two out-of-plane camera axes, only when the best score is below perturb_below.
    coverage_exponent: ranking score = verification * coverage ** coverage_exponent.
    verify_max_scale: larger images are verified on a crop resampled to this scale (coarse
        level); polish_search_px: search ranges of the winner's full-resolution polish.
    View-sphere fallback (`_view_scan_candidates`; n_view_refine = 0: off), run when the
    verified candidates give no answer (it would be refused) or the best scores below
    view_fallback_below, and with `view_check_dark` on every image with space behind the
    target (`dark_background`, or the image's border band dark: `silhouette_scan.border_dark`)
    whatever the feature groups found: the scan's poses, refined and verified, are then the
    answer's rivals (a confident flip of the groups meets the truth the scan finds, and loses
    to it or is refused). Measured on fresh black-sky renders (docs/pose_init.md, "The view
    sphere as the answer's check"): wrong answers 17 -> 11 of 400, right 158 -> 159, for
    ~0.4 s more per image (median); over the Earth (off there: the border band is not dark) it fixed
    none of 5 wrong answers and refused one right one of 200 images:
    view_sphere: (boresights, rolls) of the rotation grid.
    view_scan_samples / view_scan_tau_px: model samples and chamfer truncation of the coarse
        scan over target centres and depths.
    view_depth_factors: depths tried, as factors of the depth at which each template's box
        fits the detected segments' box (the lit part of the target may be smaller).
    view_scan_from_candidates / view_candidate_depth_factors: the projected centroids of that
        many best candidates are scan centres too, at these factors of their depth.
    view_scan_keep: best scan poses (spread evenly over the centres and depths) re-ranked with
        the segment coverage (two-sided);
    n_view_refine: distinct poses of that ranking refined (local chamfer descent) and verified;
    view_symmetric: their symmetric alternatives (model symmetries, mirror flip) too.
    n_silhouette_refine: with space behind the target (dark_background, or the image's border
        band dark: `silhouette_scan.border_dark`) the best distinct poses of the silhouette
        scan (`vision.silhouette_scan`) join those refined and verified (0: off, the default:
        measured, it puts a right pose first in 7-10 % more images but answers 1 more in 180,
        the flips it brings along refuse the rest, for 0.1-0.4 s more; docs/pose_init.md).
    view_min_margin: a new answer that the fallback brings must not trail any other candidate
        that is a different answer on the edges where they differ: its margin over each is at
        least this (`_fallback_accepted`; -1: no such test).
    n_alternatives_out: distinct alternatives reported with the answer.
    dim_sigma / dim_min_pixels: a dim target (that many pixels dim_sigma noise sigmas above the
        median, compactly) makes a low-contrast frame not "blank".
    min_score_final / min_verification / min_confidence: the answer is refused below any of
        them; confidence_coefficients: (b0, b1, b2[, b3]) of `confidence`.
    pair_min_confidence: an ambiguous pair ("the best pose or its flip", `AmbiguousPose`) needs
        this confidence against every other pose (`init_decision.pair_candidate`). The pair's
        confidence is over-optimistic where it claims less than near-certainty: on 34 fresh
        pairs (docs/pose_init.md, "Ambiguous pairs that hold the truth") 13 of the 16 at
        >= 0.99 held the truth, 5 of the 18 at 0.7-0.99. The image loop keeps 0.7
        (`TrackerParams.init`): its parallel filters test every pose it starts.
    max_sigma_range_fraction / max_sigma_att_deg: the answer is refused when its own dense
        fit does not fix it within the success tolerance (`init_decision._undetermined`): the
        1-sigma of its covariance along the line of sight above this fraction of the range
        (2 sigma beyond 5 %), or about its worst axis above this (3 sigma beyond 10 deg): a lit
        sliver or a single face leaves the range or a rotation free (0 = off). Measured on
        fresh renders (docs/pose_init.md, "An answer its own fit does not fix"): 7 of 16 wrong
        answers refused for 5 of 216 right ones; held out 4 of 12 for 3 of 233. Off in the
        image loop (`TrackerParams.init`; not measured there).
    n_pairwise / pairwise_within / pairwise_margin / pairwise_min_px: the winner is compared
        with up to n_pairwise distinct alternatives scoring >= pairwise_within of its score on
        the edges where the two differ (`_discriminative_margin`, >= pairwise_min_px of such
        edges together); the one furthest ahead there, by more than pairwise_margin, takes its
        place (n_pairwise = 0: off).
    dark_background / max_unexplained_bright / silhouette_grow_px: the caller knows that
        nothing but the target is bright in the frame (space behind it: no Earth or Moon in
        view; in the image loop the servicer's orbit and attitude say so). Then a verified
        candidate whose silhouette (dilated by silhouette_grow_px) leaves more than
        max_unexplained_bright of the image's bright pixels outside it may not win
        (`vision.silhouette`); with none left the answer is "no pose". Off by default: with
        the Earth in view every pose leaves the Earth unexplained, and a comparison between
        poses favours the larger silhouettes (tried: it turned a refusal into a wrong answer).
    border_dark_veto: without dark_background, when the image's border band is dark anyway
        (`silhouette_scan.border_dark`: space all around the target), a verified candidate
        leaving more than max_unexplained_bright of the bright pixels outside its silhouette
        may not be the answer (nor one pose of an ambiguous pair). A veto only, the order is
        kept: it refuses a pose fitted to a part of the target (measured in docs/pose_init.md).
    sun_c / max_dark_where_lit: the Sun direction in camera axes when known (the image loop:
        the servicer's attitude and the ephemeris); a verified candidate that shows sunlit
        faces (not of a dark material) where the image is dark, over more than
        max_dark_where_lit of their area, may not win either (`vision.silhouette`).
    """

    edges: EdgeParams = EdgeParams()
    image_groups: ImageGroupParams = ImageGroupParams()
    model_groups: ModelGroupParams = ModelGroupParams()
    range_m: tuple[float, float] = (3.0, 30.0)
    range_slack: float = 0.25
    kinds: tuple[str, ...] = GROUP_KINDS
    max_hypotheses: int = 5000
    n_prescreen: int = 800
    n_coverage: int = 80
    n_refine: int = 8
    n_model_samples: int = 240
    dt_bins: int = 12
    tau_px: float = 6.0
    tau_fraction: float = 0.02
    inlier_px: float = 2.5
    gates_px: tuple[float, ...] = (12.0, 7.0, 4.0, 3.0)
    gate_fraction: float = 0.04
    inner_iterations: int = 4
    huber_px: float = 1.5
    max_reprojection_error_px: float = 2.5
    min_inlier_fraction: float = 0.3
    min_coverage: float = 0.3
    min_score: float = 0.55
    min_segments: int = 4
    max_outside_fraction: float = 0.35
    blank_std: float = 2.0
    saturated_fraction: float = 0.5
    noise_occupancy: float = 0.6
    antenna_weight: float = 1.0
    outside_penalty: float = 2.0
    coverage_beta: float = 1.0
    clutter_coverage_beta: float = 2.0
    compact_roi_fraction: float = 0.3
    region_weight: float = 0.0
    region_in_ranking: bool = False
    n_alternatives: int = 2
    mirror_partners: bool = False
    body_flips: str = "rival"
    dark_stretch_dn: float = 0.0
    max_border_contact: float = 0.5
    verify: VerifyParams = VerifyParams()
    n_verify: int = 8
    n_perturb: int = 2
    perturb_below: float = 0.55
    perturb_deg: float = 15.0
    coverage_exponent: float = 1.0
    min_verification: float = 0.3
    verify_max_scale: float = 1.0
    polish_search_px: tuple[float, ...] = (3.0, 2.0)
    view_sphere: tuple[int, int] = (160, 18)
    view_depth_factors: tuple[float, ...] = (0.6, 0.8, 1.0)
    view_scan_samples: int = 80
    view_scan_tau_px: float = 8.0
    view_scan_from_candidates: int = 3
    view_candidate_depth_factors: tuple[float, ...] = (0.85, 1.0, 1.15)
    view_scan_keep: int = 300
    view_symmetric: bool = True
    n_silhouette_refine: int = 0
    view_min_margin: float = 0.0
    n_view_refine: int = 6
    view_fallback_below: float = 0.0
    view_check_dark: bool = True
    n_alternatives_out: int = 8
    dim_sigma: float = 8.0
    dim_min_pixels: float = 40.0
    min_score_final: float = 0.3
    min_confidence: float = 0.7
    pair_min_confidence: float = 0.99
    max_sigma_range_fraction: float = 0.025
    max_sigma_att_deg: float = 3.33
    confidence_coefficients: tuple[float, ...] = (-7.25, 7.88, 27.22, 4.54)
    n_pairwise: int = 3
    pairwise_within: float = 0.8
    pairwise_margin: float = 0.2
    pairwise_min_px: float = 60.0
    dark_background: bool = False
    max_unexplained_bright: float = 0.25
    border_dark_veto: bool = True
    silhouette_grow_px: float = 8.0
    sun_c: tuple | None = None
    max_dark_where_lit: float = 0.6

    def __post_init__(self):
        lo, hi = self.range_m
        if not (0 < lo < hi and np.isfinite(hi)):
            raise InputError(f"InitParams.range_m must be 0 < min < max, got {self.range_m}")
        if self.sun_c is not None:
            sun = np.asarray(self.sun_c, float)
            if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) < 1e-9:
                raise InputError(
                    f"InitParams.sun_c must be a finite non-zero 3-vector, got {self.sun_c}"
                )
        for k in self.kinds:
            if k not in GROUP_KINDS:
                raise InputError(f"InitParams.kinds: unknown kind {k!r}, use {GROUP_KINDS}")
        if not (np.isfinite(self.dark_stretch_dn) and self.dark_stretch_dn >= 0):
            raise InputError(
                f"InitParams.dark_stretch_dn must be >= 0 (0 = off), got {self.dark_stretch_dn}"
            )
        if self.body_flips not in ("off", "rival", "candidate"):
            raise InputError(
                "InitParams.body_flips must be 'off', 'rival' or 'candidate', "
                f"got {self.body_flips!r}"
            )
        if not (self.max_sigma_range_fraction >= 0 and self.max_sigma_att_deg >= 0):
            raise InputError(
                "InitParams.max_sigma_range_fraction and max_sigma_att_deg must be >= 0 (0 = off)"
            )
        if not 0 <= self.pair_min_confidence <= 1:
            raise InputError(
                f"InitParams.pair_min_confidence must be in [0, 1], got {self.pair_min_confidence}"
            )
        if self.n_refine < 1 or self.max_hypotheses < 1 or self.dt_bins < 4:
            raise InputError("InitParams: n_refine, max_hypotheses >= 1 and dt_bins >= 4")
