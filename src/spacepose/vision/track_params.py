"""Options of model-based line tracking (`vision.tracking.associate`, `vision.model_lines`)."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError, check_fields

__all__ = ["TrackParams"]


@dataclass(frozen=True)
class TrackParams:
    """Association gates and options (pixels of the image the segments come from).

    angle_gate_deg / distance_gate_px: base gates (certain prediction); the distance is the RMS
        perpendicular distance of the two detected end-points to the projected model line.
    gate_sigma: gates grow to hypot(base, gate_sigma * predicted 1-sigma) with P_pose.
    max_angle_gate_deg / max_distance_gate_px: caps of the widened gates.
    min_overlap: fraction of the detected segment that must lie on the model segment (extended
        by `overlap_margin_px` at both ends).
    min_segment_px: shorter detected segments are rejected ("short").
    min_model_px: shorter visible model segments are not matched.
    ambiguity_ratio: a detected segment whose best model line has cost c1 and second-best c2
        with c2 < ambiguity_ratio * c1 + ambiguity_floor is rejected ("ambiguous"); 0 = off.
    border_margin_px: the ambiguity test also counts the model lines predicted outside the
        frame but within this many pixels of it (`model_lines.border_lines`): a pose a few
        pixels off puts such a line inside the frame, where its detection would otherwise be
        taken for a parallel neighbour that is inside (they are never matched themselves);
        skipped when the pose's 3-sigma image motion is below the base gate (a converged
        track); 0 = off. Measured in docs/images_loop.md ("Lines at the frame's border").
    rival_offset_px: the same test from the model line's side: a model line whose best
        detection has cost c1 and a rival detection, whose mean perpendicular offset from the
        line differs from the best's by more than this (not a fragment of the same edge: an
        edge the wireframe lacks beside it, a solar-cell gap, a panel's second face, a
        material boundary), has cost c2 < ambiguity_ratio * c1 + ambiguity_floor, is not
        matched, and the detections in its gate are matched to no other line ("ambiguous");
        0 = off (the default; `ImageLoopParams.update_rival_offset_px` sets it for the image
        loop's filter updates, an option measured in docs/images_loop.md). Thin edges are
        exempt (the detector finds either side of a whip, `thin_edges`). As the gates shrink
        with the pose covariance the far rival stops competing, so a converged track keeps
        such edges.
    outline_probe_px: the outline test (`vision.outline`), with space behind the target (the
        frame's `Detections.sides`): a model edge on the target's outline is not matched to a
        detection whose side towards the sky, sampled this far from it, is brighter than the
        frame's dark level ("outline"); 0 = off. Measured in docs/images_loop.md ("The outline
        test"): tumble_c's and intermediate_axis_b's silent wrong tracks ended.
    coverage_weight: cost term (1 - covered fraction of the model segment): prefers the longest
        of several fragments of one edge.
    silhouette_min_px: thick edges whose radius projects to more are "thick" in the image.
    thick_edges: "skip" (default) drops thick edges (rendered or real cylinders show facet and
        shading edges inside their silhouette that are mistaken for it, measured up to 12 px
        off), "silhouettes" tracks their two silhouette lines.
    thin_edges: thin edges (radius r projecting to at most `silhouette_min_px`, the whips) are
        matched by their axis. The detector finds one side of the thin bright line, r f / z px
        off the axis, and the same side for tens of frames (measured on roe3: +-1.0 px at 3.7 m,
        a bias, not noise). "sides" (default) moves each match to the silhouette on the side
        where the detected line lies (`associate`), when it is more than `thin_side_fraction` of
        r f / z off the axis at the refined pose; the end-point noise of such a line gets
        `thin_side_extra` * r f / z added in quadrature, that of a line left on its axis
        r f / z. "axis" keeps every match on the axis (r f / z added: the former model).
    sigma_px: end-point noise (1-sigma, px) of the line measurements; measured residuals of the
        detected lines at the true pose, see docs/images_loop.md.
    max_lines: keep at most this many associations (lowest cost first); 0 = all.
    assignment: "hungarian" (globally optimal one-to-one) or "greedy" (best-first).
    exclude_tags: model edge tags not tracked (e.g. ("antenna",)).
    refine_iterations: pose corrections from the matches followed by re-association (0 = off).
    refine_min_lines: fewest matches for a correction.
    refine_keep_fraction: a correction is kept only if the new association keeps this fraction
        of the previous matches.
    huber_k: Huber threshold of the correction (units of sigma_px).
    snoop_nis: data snooping (`vision.snooping`): a match whose leave-one-out NIS (its
        two end-points predicted from the prior and the other matches, chi-square with 2 dof)
        exceeds this is removed, worst first, at most a third of the matches ("inconsistent");
        0 = off. Default 18.4, the 99.99 % quantile: measured in docs/images_loop.md.
    prior_position_m / prior_attitude_deg: prior 1-sigma of the correction when P_pose is None.
    """

    angle_gate_deg: float = 4.0
    distance_gate_px: float = 4.0
    gate_sigma: float = 3.0
    max_angle_gate_deg: float = 20.0
    max_distance_gate_px: float = 60.0
    min_overlap: float = 0.6
    overlap_margin_px: float = 6.0
    min_segment_px: float = 15.0
    min_model_px: float = 15.0
    ambiguity_ratio: float = 1.5
    ambiguity_floor: float = 0.25
    border_margin_px: float = 60.0
    rival_offset_px: float = 0.0
    outline_probe_px: float = 3.0
    coverage_weight: float = 0.3
    silhouette_min_px: float = 2.0
    thick_edges: str = "skip"
    thin_edges: str = "sides"
    thin_side_fraction: float = 0.5
    thin_side_extra: float = 0.5
    sigma_px: float = 1.0
    max_lines: int = 0
    assignment: str = "hungarian"
    exclude_tags: tuple = ()
    refine_iterations: int = 2
    refine_min_lines: int = 4
    refine_keep_fraction: float = 0.8
    huber_k: float = 2.0
    snoop_nis: float = 18.4
    prior_position_m: float = 0.05
    prior_attitude_deg: float = 3.0

    def __post_init__(self):
        check_fields(
            self,
            (
                "angle_gate_deg",
                "distance_gate_px",
                "gate_sigma",
                "max_angle_gate_deg",
                "max_distance_gate_px",
                "min_overlap",
                "overlap_margin_px",
                "min_segment_px",
                "min_model_px",
                "ambiguity_ratio",
                "ambiguity_floor",
                "border_margin_px",
                "rival_offset_px",
                "outline_probe_px",
                "coverage_weight",
                "silhouette_min_px",
                "thin_side_fraction",
                "thin_side_extra",
                "sigma_px",
                "refine_keep_fraction",
                "huber_k",
                "snoop_nis",
                "prior_position_m",
                "prior_attitude_deg",
            ),
            "TrackParams",
        )
        if self.sigma_px <= 0 or self.angle_gate_deg <= 0 or self.distance_gate_px <= 0:
            raise InputError("TrackParams.sigma_px and the base gates must be > 0")
        if self.thick_edges not in ("skip", "silhouettes"):
            raise InputError(
                f"TrackParams.thick_edges must be 'skip' or 'silhouettes', got {self.thick_edges!r}"
            )
        if self.thin_edges not in ("sides", "axis"):
            raise InputError(
                f"TrackParams.thin_edges must be 'sides' or 'axis', got {self.thin_edges!r}"
            )
        if self.assignment not in ("hungarian", "greedy"):
            raise InputError(
                f"TrackParams.assignment must be 'hungarian' or 'greedy', got {self.assignment!r}"
            )
        if int(self.max_lines) < 0 or int(self.refine_iterations) < 0:
            raise InputError("TrackParams.max_lines and refine_iterations must be >= 0")
        if self.huber_k <= 0 or self.prior_position_m <= 0 or self.prior_attitude_deg <= 0:
            raise InputError("TrackParams.huber_k and the priors must be > 0")
