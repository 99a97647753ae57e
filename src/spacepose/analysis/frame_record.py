"""The image loop's observer: one row per frame (FRAME_COLUMNS of frames.csv), the tracking
events, the frames kept for the contact sheet and raw frames every `every` steps.

Passed to the navigator (`navigation.image_nav.ImageNavigator(observer=...)`), which calls
`row(**fields)`, `event(kind, k, t, **info)` and `image(k, image, segments)`.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from ..vision.tracking import REJECT_REASONS

__all__ = ["FRAME_COLUMNS", "FrameRecorder"]

FRAME_COLUMNS = (
    ["k", "t_s", "mode", "status", "illumination", "sun_angle_deg"]
    + ["n_detected", "n_detected_in_box", "searched_fraction", "n_model", "n_associated"]
    + [f"rejected_{r}" for r in REJECT_REASONS]
    + ["rms_px", "mean_nis", "track_score", "sigma_pos_m", "sigma_att_deg"]
    + ["render_ms", "detect_ms", "associate_ms", "filter_ms", "init_ms", "init_result"]
)


class FrameRecorder:
    """Per-frame rows (FRAME_COLUMNS), tracking events, kept images for the contact sheet and
    raw frames every `every` steps (written to `frames_dir`)."""

    def __init__(self, keep_steps=(), every: int = 0, frames_dir: Path | None = None):
        self.rows: list[dict] = []
        self.events: list[dict] = []
        self.keep_steps = sorted(int(k) for k in keep_steps)
        self.kept: dict = {}  # target step -> (k, image, assoc uv (K,4))
        self.every = int(every)
        self.frames_dir = None if frames_dir is None else Path(frames_dir)

    def row(self, **kw) -> dict:
        r = dict.fromkeys(FRAME_COLUMNS, "")
        r.update(kw)
        self.rows.append(r)
        return r

    def event(self, kind: str, k: int, t: float, **kw) -> None:
        self.events.append({"event": kind, "k": int(k), "t_s": float(t), **kw})

    def image(self, k: int, image: np.ndarray, segs: np.ndarray | None) -> None:
        if self.every and self.frames_dir is not None and k % self.every == 0:
            self.frames_dir.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(self.frames_dir / f"frame_{k:05d}.png"), image)
        for target in self.keep_steps:
            if target <= k and target not in self.kept:
                self.kept[target] = (k, image, None if segs is None else segs.copy())
                break

    def write_csv(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FRAME_COLUMNS)
            w.writeheader()
            for r in self.rows:
                w.writerow({k: _fmt(v) for k, v in r.items()})
        tmp.replace(path)


def _fmt(v):
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return v
