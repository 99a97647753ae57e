"""Images in the loop: the navigation filter fed by line measurements detected in rendered
images, as a pipeline of small parts (docs/images_loop.md).

    from spacepose.analysis.images import run_images
    res = run_images(load_scenario("roe3"), "runs/roe3-images", earth=True)

- camera feed, `simulation.camera_feed`: renders the truth (`TruthRenderer.frame(k)`) and
  says when a frame is unusable (`frame_condition`);
- tracker, `vision.tracker`: `track(image, pose, cov) -> TrackResult`, `initialize(image)`;
- track manager, `navigation.track_manager`: `step(mode, quality) -> (mode, action)`;
- navigator, `navigation.image_nav`: the filter's measurement source (frames -> tracker ->
  manager), track initiation and parallel hypothesis filters;
- run, `analysis.image_run`: `run_filter(start_by_source=True)` with the navigator, and the outputs;
- recorder, `analysis.frame_record`: the observer (frames.csv rows, events, kept frames);
- summary and plots, `analysis.image_summary`, `analysis.image_plots`.

This module re-exports the public names of the image loop.
"""

from __future__ import annotations

from ..navigation.image_nav import ImageLoopParams, ImageNavigator
from ..navigation.track_manager import Mode
from ..simulation.camera_feed import (
    FRAME_REASONS,
    Frame,
    FrameChecks,
    TruthRenderer,
    frame_check,
    frame_condition,
    half_fov_diagonal_deg,
)
from .frame_record import FRAME_COLUMNS, FrameRecorder
from .image_plots import plot_comparison, plot_frame_stats, write_contact_sheet
from .image_run import (
    ImageRunResult,
    image_source_factory,
    mode_series,
    run_images,
    slice_run,
    slice_truth,
)
from .image_summary import gap_intervals, gap_recovery, image_summary, report_sections

EARTH_VIEWS = ("physical", "background")
SKIP_REASONS = (
    *FRAME_REASONS, "cluttered", "vision_error", "few_lines", "lost", "acquire", "initiate",
)  # fmt: skip

__all__ = [
    "EARTH_VIEWS",
    "FRAME_COLUMNS",
    "FRAME_REASONS",
    "SKIP_REASONS",
    "Frame",
    "FrameChecks",
    "FrameRecorder",
    "ImageLoopParams",
    "ImageNavigator",
    "ImageRunResult",
    "Mode",
    "TruthRenderer",
    "frame_check",
    "frame_condition",
    "gap_intervals",
    "gap_recovery",
    "half_fov_diagonal_deg",
    "image_source_factory",
    "image_summary",
    "mode_series",
    "plot_comparison",
    "plot_frame_stats",
    "report_sections",
    "run_images",
    "slice_run",
    "slice_truth",
    "write_contact_sheet",
]
