"""Plots of an image-loop run: line counts per frame, images vs simulated lines, contact sheet."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..models import visible_segments
from ..rotations import dcm_from_quat
from . import report  # sets matplotlib's Agg backend before pyplot is imported
from .frame_record import FrameRecorder

__all__ = ["plot_comparison", "plot_frame_stats", "write_contact_sheet"]


def _column(rows, key) -> np.ndarray:
    return np.array([r[key] if r[key] != "" else np.nan for r in rows], float)


def plot_frame_stats(out: Path, record: FrameRecorder) -> str:
    import matplotlib.pyplot as plt

    rows = [r for r in record.rows if r["mode"] not in ("acquire", "initiate")]
    t = np.array([r["t_s"] for r in rows])
    na, nd, rms = (_column(rows, key) for key in ("n_associated", "n_detected", "rms_px"))
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(t, nd, ".", ms=1, color="0.6", label="detected")
    axes[0].plot(t, na, ".", ms=1.5, label="associated")
    axes[0].set_yscale("symlog", linthresh=10)
    axes[0].set_ylabel("segments")
    axes[0].legend(fontsize=8, markerscale=6)
    axes[1].plot(t, rms, ".", ms=1.5)
    axes[1].set_ylabel("RMS line distance\nto prediction [px]")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("Image measurements per frame")
    return report.save_figure(fig, out, "frame_stats.png")


def plot_comparison(out: Path, run, sim_run, gaps=()) -> str:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax, key, unit, f in (
        (axes[0], "e_t", "m", 1.0),
        (axes[1], "e_r", "deg", np.rad2deg(1.0)),
    ):
        report._shade_gaps(ax, gaps)
        ax.semilogy(
            sim_run.t_s,
            f * np.linalg.norm(getattr(sim_run, key), axis=1),
            lw=0.7,
            label="simulated lines",
        )
        ax.semilogy(run.t_s, f * np.linalg.norm(getattr(run, key), axis=1), lw=0.7, label="images")
        ax.set_ylabel(f"3D {'position' if key == 'e_t' else 'attitude'} error [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Images in the loop vs simulated line correspondences (gaps shaded)")
    axes[1].set_xlabel("time [s]")
    return report.save_figure(fig, out, "images_vs_simulated.png")


def write_contact_sheet(
    out: Path, record: FrameRecorder, run, model, camera, k0: int = 0, cols: int = 4
) -> str:
    """~12 frames with the estimated model (green) and the associated detected lines (yellow);
    `k0`: the step of the run's first sample."""
    tiles = []
    t_run = np.asarray(run.t_s)
    for _target, (k_full, image, segs) in sorted(record.kept.items()):
        img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        j = k_full - k0
        label = f"k={k_full}"
        if 0 <= j < len(t_run) and np.all(np.isfinite(run.t_c[j])):
            try:
                vis = visible_segments(model, dcm_from_quat(run.q_c_t[j]), run.t_c[j], camera, 5.0)
                for a, b in zip(vis.uv1, vis.uv2, strict=True):
                    cv2.line(img, _pt(a), _pt(b), (0, 220, 0), 1, cv2.LINE_AA)
            except InputError:
                pass
            label = f"t={t_run[j]:.0f} s"
        if segs is not None:
            for s in segs:
                cv2.line(img, _pt(s[:2]), _pt(s[2:]), (0, 230, 255), 2, cv2.LINE_AA)
        cv2.putText(img, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        tiles.append(cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), cv2.INTER_AREA))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)]
    name = "contact_sheet.png"
    cv2.imwrite(str(out / name), np.vstack(rows))
    return name


def _pt(p):
    return (int(round(float(p[0]))), int(round(float(p[1]))))
