"""What `spacepose init --debug DIR` saves, and the pose file it writes: a user can see why the
pose initialization worked or not (gradients, WGE mask, ROI, segments, groups, final overlay)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError
from .edges import detect_segments, load_image
from .evaluate import overlay_image
from .groups import image_groups

_GROUP_COLOURS = [(0, 200, 255), (255, 0, 200), (0, 255, 120), (255, 200, 0), (180, 120, 255)]


def pose_file_dict(est) -> dict:
    """The pose JSON of `spacepose init`: q_c_t, t_c_m, confidence, the 6x6 covariance (with its
    convention), the ranked distinct alternatives (symmetric flips flagged), reprojection error,
    hypotheses, runtime_s, the timing split and all refined candidates (best first)."""
    d = est.to_dict()
    d["hypotheses"] = int(est.hypotheses_tried)
    d["candidates"] = [
        {
            "q_c_t": [float(x) for x in c.q_c_t],
            "t_c_m": [float(x) for x in c.t_c],
            "reprojection_error_px": float(c.reprojection_error_px),
            "score": float(c.score),
            "verification_score": float(c.verification),
            "kind": c.kind,
            "source": c.source,
        }
        for c in est.candidates
    ]
    d["runner_up"] = d["alternatives"][0] if d.get("alternatives") else None
    return d


def _to_u8(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.dtype == bool or a.max() <= 1.0:
        return (np.clip(a, 0, 1) * 255).astype(np.uint8)
    hi = np.percentile(a, 99.5) or 1.0
    return (np.clip(a / hi, 0, 1) * 255).astype(np.uint8)


def save_debug_images(image, camera: Camera, model, est, out_dir) -> list[Path]:
    """Write the intermediate images of one initialization into `out_dir` (PNG) and return the
    paths: 1_gradient, 2_wge, 3_edges_long, 4_edges_short, 5_roi_segments, 6_groups, 7_overlay.
    `est` may be None (no pose found): everything but the final pose is still drawn."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create debug folder {out}: {exc}") from exc
    img = load_image(image)
    seg = est.segments if est is not None and est.segments is not None else None
    if seg is None:
        seg = detect_segments(img, camera)
    files = []

    def save(name, arr):
        p = out / f"{name}.png"
        cv2.imwrite(str(p), arr)
        files.append(p)

    for i, key in enumerate(("gradient", "wge", "edges_long", "edges_short"), start=1):
        if key in seg.debug:
            save(f"{i}_{key}", _to_u8(seg.debug[key]))
    base = seg.debug.get("rectified", img)
    vis = cv2.cvtColor(np.asarray(base, np.uint8), cv2.COLOR_GRAY2BGR)
    u0, v0, u1, v1 = seg.roi
    cv2.rectangle(vis, (int(u0), int(v0)), (int(u1) - 1, int(v1) - 1), (0, 255, 255), 1)
    for e in np.rint(seg.endpoints).astype(int):
        cv2.line(vis, (e[0], e[1]), (e[2], e[3]), (255, 128, 0), 1)
    save("5_roi_segments", vis)
    groups, _ = image_groups(seg)
    gv = cv2.cvtColor(np.asarray(base, np.uint8), cv2.COLOR_GRAY2BGR)
    for j, (kind, gs) in enumerate(sorted(groups.sets.items())):
        colour = _GROUP_COLOURS[j % len(_GROUP_COLOURS)]
        for pts in np.asarray(gs.points)[:60]:  # the group's points (end-points / corners)
            poly = np.rint(np.asarray(pts)[:, :2]).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(gv, [poly], False, colour, 1)
        cv2.putText(
            gv, f"{kind}: {len(gs)}", (8, 18 + 16 * j), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1
        )
    save("6_groups", gv)
    save("7_overlay", overlay_image(img, camera, model, est, segments=seg))
    return files
