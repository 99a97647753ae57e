"""Evaluation of the pose initialization over a folder of (labelled) images.

    from spacepose.vision.evaluate import evaluate_folder
    res = evaluate_folder("data/set1", load_camera("prisma"), load_wireframe("tango"),
                          out_dir="runs/eval_set1")
    res.summary["success_rate"], res.csv_path, res.markdown_path

Labels (first match wins):

- ``labels.json`` with ``"images": {file: {"q_vbs2tango_true", "r_Vo2To_vbs_true"} | null}`` or a
  list ``[{"filename", "q_vbs2tango_true", "r_Vo2To_vbs_true"}, ...]`` (SPEED/SPEED+ style):
  converted at this edge with R_c_t = dcm(q)^T, `dcm` being the SPEED document's formula
  (numerically q_c_t = q, docs/conventions.md); ``r_Vo2To_vbs_true`` is t_c;
- ``labels.json`` with ``"images": [{"image", "q_c_t", "t_c_m", "earth"?}, ...]`` (this project's
  `render.make_dataset` index);
- per-image ``<stem>.json`` next to the image with ``q_c_t`` / ``t_c_m`` (pose files).

Images without a label (null or missing) are still processed and overlaid, but have no errors.
Errors (Sharma & D'Amico Eq. 30-32): E_T = t_true - t_est (camera axes, m); E_R = Euler angles of
R_est R_true^T about C1, C2, C3 (`rotations.attitude_error_euler`). Success: rotation angle of
R_est R_true^T < 10 deg and |E_T| < 5 % of the range |t_true|. SPEED+ score as SLAB's
reference code (`speed_score`): e_t + e_q with per-term thresholds. Precision: share of the
returned poses that are successes. Outputs in `out_dir`: results.csv, report.md (the paper's
Table 1 format beside the paper's values) and overlays/<stem>.png (estimate red, truth green,
segments blue).
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera, load_camera
from ..errors import AmbiguousPose, InputError, NoPoseFound, as_array
from ..io_atomic import staged_dir
from ..models import Wireframe, load_wireframe, visible_segments
from ..render.labels import pose_from_speed_label as pose_from_speed
from ..rotations import attitude_error_euler, dcm_from_quat, quat_from_dcm, rotation_angle
from ..validation import check_image_complete, check_int, check_output_dir
from .pose_init import InitParams, initialize_pose

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")

# Sharma & D'Amico, Table 1 (PRISMA flight images): E_R [deg], E_T [m]
PAPER_TABLE_1 = (
    ((0.43, -0.95, 7.04), (0.05, -0.003, 0.13)),
    ((-0.97, -0.72, 5.12), (0.04, -0.06, 0.23)),
    ((1.60, -1.10, 10.61), (-0.05, 0.04, 0.18)),
    ((-1.45, -1.78, 7.17), (-0.06, -0.04, 0.17)),
)
PAPER_RUNTIME_S = 8.2163  # MATLAB, 2.4 GHz Core i5-4570T, mean of the four cases

SUCCESS_ROTATION_DEG = 10.0
SUCCESS_TRANSLATION_FRACTION = 0.05


@dataclass(frozen=True)
class ImageResult:
    """One image: estimate, truth (if labelled) and errors (None where not applicable)."""

    file: str
    labelled: bool
    found: bool
    reason: str
    runtime_s: float
    earth: bool | None = None
    q_true: np.ndarray | None = None
    t_true: np.ndarray | None = None
    q_est: np.ndarray | None = None
    t_est: np.ndarray | None = None
    E_T_m: np.ndarray | None = None
    E_R_deg: np.ndarray | None = None
    rotation_error_deg: float | None = None
    translation_error_m: float | None = None
    range_m: float | None = None
    success: bool | None = None
    speed_score: float | None = None
    speed_score_t: float | None = None
    speed_score_q: float | None = None
    confidence: float | None = None
    reprojection_error_px: float | None = None
    score: float | None = None
    hypotheses_tried: int | None = None
    timings: dict = field(default_factory=dict)
    ambiguous: bool = False  # no pose, but two (the best and its flip): AmbiguousPose
    truth_among: bool | None = None  # ambiguous and one of the two within the success tolerance


@dataclass(frozen=True)
class EvalResult:
    """All per-image results, a summary dict and the written files."""

    results: tuple
    summary: dict
    csv_path: Path | None
    markdown_path: Path | None
    overlay_dir: Path | None


# ---------------------------------------------------------------------------------------------
# labels


def _label_vector(lab: dict, key: str, n: int, where: str) -> np.ndarray:
    v = lab[key]
    if isinstance(v, str | bytes) or not isinstance(v, list | tuple):
        raise InputError(f"{where}: {key} must be a list of {n} numbers, got {v!r}")
    try:
        arr = as_array(v, (n,), f"{where}: {key}")
    except InputError as exc:
        raise InputError(f"{where}: {key} must be a list of {n} finite numbers, got {v!r}") from exc
    return arr


def _label_entry(lab, where: str = "label", strict: bool = True):
    """(q_c_t, t_c, earth) from one label; None for null (an unlabelled image). A label with
    bad values raises InputError naming `where` and the field; one with neither pose
    convention raises too (`strict`) or counts as unlabelled."""
    if lab is None:
        return None
    if not isinstance(lab, dict):
        raise InputError(f"{where} must be an object, got {lab!r}")
    if "q_c_t" in lab and ("t_c_m" in lab or "t_c" in lab):
        q = _label_vector(lab, "q_c_t", 4, where)
        if np.linalg.norm(q) < 1e-9:
            raise InputError(f"{where}: q_c_t must be a non-zero quaternion")
        q = q / np.linalg.norm(q)
        t = _label_vector(lab, "t_c_m" if "t_c_m" in lab else "t_c", 3, where)
        earth = lab.get("earth")
        return q, t, (bool(earth) if earth is not None else None)
    if "q_vbs2tango_true" in lab and "r_Vo2To_vbs_true" in lab:
        q0 = _label_vector(lab, "q_vbs2tango_true", 4, where)
        t0 = _label_vector(lab, "r_Vo2To_vbs_true", 3, where)
        q, t = pose_from_speed(q0, t0)
        return q, t, None
    if strict:
        raise InputError(
            f"{where} has neither q_c_t + t_c_m nor q_vbs2tango_true + r_Vo2To_vbs_true "
            f"(keys: {sorted(lab)})"
        )
    return None


def speed_style_labels(folder) -> bool:
    """True when `folder`'s labels.json uses the SPEED/SPEED+ keys (``q_vbs2tango_true``): its
    poses are then of the SPEED body frame, the `tango-speed` model's (docs/models.md)."""
    index = Path(folder) / "labels.json"
    try:
        data = json.loads(index.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    entries = data.get("images", data) if isinstance(data, dict) else data
    if isinstance(entries, dict):
        entries = list(entries.values())
    if not isinstance(entries, list):
        return False
    return any(isinstance(lab, dict) and "q_vbs2tango_true" in lab for lab in entries)


def read_labels(folder) -> dict:
    """{image file name: (q_c_t, t_c, earth) or None} for the images of `folder`."""
    folder = Path(folder)
    images = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    labels: dict = dict.fromkeys(images)
    index = folder / "labels.json"
    if index.is_file():
        try:
            data = json.loads(index.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{index} is not readable JSON: {exc}") from exc
        entries = data.get("images", data) if isinstance(data, dict) else data
        if isinstance(entries, dict):
            for name, lab in entries.items():
                labels[name] = _label_entry(lab, f"{index} [{name!r}]")
        elif isinstance(entries, list):
            for k, lab in enumerate(entries):
                if not isinstance(lab, dict):
                    raise InputError(f"{index}: entry {k} must be an object, got {lab!r}")
                name = lab.get("image", lab.get("filename"))
                if not isinstance(name, str) or not name:
                    raise InputError(f"{index}: entry {k} needs an 'image' file name")
                labels[name] = _label_entry(lab, f"{index} [{name!r}]")
        else:
            raise InputError(
                f"{index} must hold an object or a list of labels, got {type(entries).__name__}"
            )
    for name in images:
        if labels.get(name) is None:
            side = (folder / name).with_suffix(".json")
            if side.is_file() and side.name != "labels.json":
                try:
                    lab = json.loads(side.read_text())
                except (OSError, json.JSONDecodeError) as exc:
                    raise InputError(f"{side} is not readable JSON: {exc}") from exc
                labels[name] = _label_entry(lab, str(side), strict=False)
    return {k: v for k, v in labels.items() if k in images}


# ---------------------------------------------------------------------------------------------
# overlays


def _polyline(camera: Camera, p1_c, p2_c, n: int = 12) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = p1_c[None] + s * (p2_c - p1_c)[None]
    pts = pts[pts[:, 2] > 1e-6]
    if len(pts) < 2:
        return np.zeros((0, 2))
    return camera.project(pts)


def draw_pose(image_bgr, camera: Camera, model: Wireframe, q_c_t, t_c, color, thickness=1):
    """Draw the visible model edges of pose (q_c_t, t_c) into a BGR image (distortion applied)."""
    R = dcm_from_quat(q_c_t)
    try:
        vis = visible_segments(model, R, np.asarray(t_c, float), camera)
    except InputError:
        return image_bgr
    sh = 4
    for a, b in zip(vis.p1_c, vis.p2_c, strict=False):
        uv = _polyline(camera, a, b)
        if len(uv) >= 2 and np.all(np.isfinite(uv)):
            pts = np.rint(uv * (1 << sh)).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(image_bgr, [pts], False, color, thickness, cv2.LINE_AA, shift=sh)
    return image_bgr


def _ideal_to_image(camera: Camera, uv: np.ndarray) -> np.ndarray:
    if not camera.has_distortion or len(uv) == 0:
        return uv
    xy = (uv - camera.K[:2, 2]) / np.array([camera.fx, camera.fy])
    return camera.project(np.column_stack([xy, np.ones(len(xy))]))


def overlay_image(image, camera, model, est=None, q_true=None, t_true=None, segments=None):
    """BGR overlay: detected segments (blue), truth (green), estimate (red)."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    if segments is not None and len(segments):
        ep = segments.endpoints
        p1 = _ideal_to_image(camera, ep[:, :2]) if segments.rectified else ep[:, :2]
        p2 = _ideal_to_image(camera, ep[:, 2:]) if segments.rectified else ep[:, 2:]
        for a, b in zip(np.rint(p1).astype(int), np.rint(p2).astype(int), strict=False):
            cv2.line(out, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), (255, 128, 0), 1)
    lw = max(1, int(round(np.hypot(camera.width, camera.height) / 950.0)))
    if q_true is not None:
        draw_pose(out, camera, model, q_true, t_true, (0, 255, 0), lw)
    if est is not None:
        draw_pose(out, camera, model, est.q_c_t, est.t_c, (0, 0, 255), lw)
    return out


# ---------------------------------------------------------------------------------------------
# evaluation


# SPEED+ / SPEC2021 score (Park et al. 2022; SLAB's reference code `speed_score` in
# tpark94/spnv2 core/utils/metrics.py): each term is set to 0 below the calibration accuracy
# of SLAB's robotic testbed (TRON)
SPEED_ROTATION_THRESHOLD_DEG = 0.169
SPEED_TRANSLATION_THRESHOLD = 2.173e-3


def speed_score(q_est, t_est, q_true, t_true, apply_threshold: bool = True):
    """SLAB's SPEED+ score of one pose: (score_t, score_q, score) with
    e_q = 2 acos(|q_est . q_true|) (rad), e_t = |t_true - t_est| / |t_true|; e_q is set to 0
    when below 0.169 deg and e_t when below 2.173e-3 (strictly below, as the reference code),
    score = e_t + e_q. Quaternions in any consistent order (the dot product does not care);
    q and -q are the same rotation."""
    q1 = np.asarray(q_est, float)
    q2 = np.asarray(q_true, float)
    q1 = q1 / np.linalg.norm(q1)
    q2 = q2 / np.linalg.norm(q2)
    e_q = 2.0 * float(np.arccos(min(abs(float(q1 @ q2)), 1.0)))
    t_true = np.asarray(t_true, float)
    e_t = float(np.linalg.norm(t_true - np.asarray(t_est, float)) / np.linalg.norm(t_true))
    if apply_threshold and np.rad2deg(e_q) < SPEED_ROTATION_THRESHOLD_DEG:
        e_q = 0.0
    if apply_threshold and e_t < SPEED_TRANSLATION_THRESHOLD:
        e_t = 0.0
    return e_t, e_q, e_t + e_q


def _errors(q_est, t_est, q_true, t_true):
    E_T = t_true - t_est
    E_R = np.rad2deg(attitude_error_euler(q_est, q_true))
    R_diff = dcm_from_quat(q_est) @ dcm_from_quat(q_true).T
    ang = float(rotation_angle(quat_from_dcm(R_diff)))
    rng = float(np.linalg.norm(t_true))
    et = float(np.linalg.norm(E_T))
    success = bool(
        np.rad2deg(ang) < SUCCESS_ROTATION_DEG and et < SUCCESS_TRANSLATION_FRACTION * rng
    )
    return (
        E_T,
        E_R,
        float(np.rad2deg(ang)),
        et,
        rng,
        success,
        speed_score(q_est, t_est, q_true, t_true),
    )


def evaluate_image(image_path, camera, model, label=None, params=InitParams()):
    """(ImageResult, PoseEstimate | None, the loaded image) for one image file. An image that
    cannot be used is a row with the reason; a camera or model of the wrong type raises."""
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    if not isinstance(model, Wireframe):
        raise InputError(f"model must be a Wireframe, got {type(model).__name__}")
    name = Path(image_path).name
    img = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
    why = "unreadable image file"
    try:
        if img is not None:
            check_image_complete(image_path)
    except InputError:
        img, why = None, "truncated image file"
    if img is None:
        return ImageResult(name, label is not None, False, why, 0.0), None, None
    q_true = t_true = earth = None
    if label is not None:
        q_true, t_true, earth = label
    t0 = time.perf_counter()
    est = None
    reason = ""
    kw_amb: dict = {}
    try:
        est = initialize_pose(img, camera, model, params)
    except AmbiguousPose as exc:
        reason = str(exc)
        kw_amb = {"ambiguous": True}
        if q_true is not None:
            kw_amb["truth_among"] = any(
                _errors(np.asarray(h["q_c_t"]), np.asarray(h["t_c_m"]), q_true, t_true)[5]
                for h in exc.hypotheses
            )
    except (NoPoseFound, InputError) as exc:  # one bad image is its own row, not the folder's end
        reason = str(exc)
    runtime = time.perf_counter() - t0
    kw: dict = {}
    if est is not None:
        kw.update(
            q_est=est.q_c_t,
            t_est=est.t_c,
            reprojection_error_px=est.reprojection_error_px,
            score=est.score,
            confidence=float(getattr(est, "confidence", float("nan"))),
            hypotheses_tried=est.hypotheses_tried,
            timings=dict(est.timings),
        )
        if q_true is not None:
            E_T, E_R, ang, et, rng, success, speed = _errors(est.q_c_t, est.t_c, q_true, t_true)
            kw.update(
                E_T_m=E_T,
                E_R_deg=E_R,
                rotation_error_deg=ang,
                translation_error_m=et,
                range_m=rng,
                success=success,
                speed_score=speed[2],
                speed_score_t=speed[0],
                speed_score_q=speed[1],
            )
    elif q_true is not None:
        kw.update(success=False, range_m=float(np.linalg.norm(t_true)))
    res = ImageResult(
        file=name,
        labelled=q_true is not None,
        found=est is not None,
        reason=reason,
        runtime_s=runtime,
        earth=earth,
        q_true=q_true,
        t_true=t_true,
        **kw,
        **kw_amb,
    )
    return res, est, img


def _median_abs(rows, attr):
    vals = [np.abs(getattr(r, attr)) for r in rows if getattr(r, attr) is not None]
    return np.median(np.array(vals), axis=0).tolist() if vals else None


def summarize(results) -> dict:
    """Success rates, per-axis median |E_T| and |E_R|, runtimes; overall and with/without Earth."""

    def block(rows):
        lab = [r for r in rows if r.labelled]
        found = [r for r in lab if r.found]
        succ = [r for r in lab if r.success]
        rt = [r.runtime_s for r in rows]
        tim = [r.timings for r in rows if r.timings]
        return {
            "n_images": len(rows),
            "n_labelled": len(lab),
            "n_found": len([r for r in rows if r.found]),
            "n_success": len(succ),
            "n_ambiguous": len([r for r in rows if r.ambiguous]),
            "n_ambiguous_truth_among": len([r for r in lab if r.truth_among]),
            "success_rate": len(succ) / len(lab) if lab else None,
            "found_rate": len(found) / len(lab) if lab else None,
            "precision": len(succ) / len(found) if found else None,
            "median_abs_E_T_m": _median_abs(found, "E_T_m"),
            "median_abs_E_R_deg": _median_abs(found, "E_R_deg"),
            "median_abs_E_T_m_success": _median_abs(succ, "E_T_m"),
            "median_abs_E_R_deg_success": _median_abs(succ, "E_R_deg"),
            "median_speed_score": float(np.median([r.speed_score for r in found]))
            if found
            else None,
            "mean_speed_score": float(np.mean([r.speed_score for r in found])) if found else None,
            "mean_speed_score_t": float(np.mean([r.speed_score_t for r in found]))
            if found
            else None,
            "mean_speed_score_q": float(np.mean([r.speed_score_q for r in found]))
            if found
            else None,
            "p95_runtime_s": float(np.percentile(rt, 95)) if rt else None,
            "median_runtime_s": float(np.median(rt)) if rt else None,
            "median_timings_s": {
                k: float(np.median([t.get(k, np.nan) for t in tim]))
                for k in ("image_processing", "hypotheses", "refinement", "verification")
            }
            if tim
            else {},
        }

    out = {"all": block(list(results))}
    if any(r.earth is not None for r in results):
        out["with_earth"] = block([r for r in results if r.earth])
        out["without_earth"] = block([r for r in results if r.earth is False])
    out["success_rate"] = out["all"]["success_rate"]
    return out


def _fmt(v, nd=2):
    return "[" + ", ".join(f"{x:.{nd}f}" for x in v) + "]" if v is not None else "-"


def write_markdown(path, results, summary, folder, camera, model) -> None:
    lines = [
        f"# Pose initialization on `{folder}`",
        "",
        f"Camera `{camera.name}` ({camera.width}x{camera.height}), model `{model.name}`. "
        f"E_T = t_true - t_est (camera axes, m); E_R = Euler angles of R_est R_true^T about "
        f"C1, C2, C3 (deg). Success: rotation < {SUCCESS_ROTATION_DEG:g} deg and "
        f"|E_T| < {100 * SUCCESS_TRANSLATION_FRACTION:g} % of the range.",
        "",
        "## Table 1 format (this run beside Sharma & D'Amico, PRISMA flight images)",
        "",
        "| Test case | E_R [deg] | E_T [m] | range [m] | SPEED+ score (e_t + e_q) | confidence | "
        "runtime [s] | paper E_R [deg] | paper E_T [m] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    labelled = [r for r in results if r.labelled]
    for i, r in enumerate(labelled):
        paper = PAPER_TABLE_1[i] if i < len(PAPER_TABLE_1) else None
        er = _fmt(r.E_R_deg) if r.E_R_deg is not None else "no pose"
        et = _fmt(r.E_T_m, 3) if r.E_T_m is not None else "no pose"
        sp = (
            f"{r.speed_score:.4f} ({r.speed_score_t:.4f} + {r.speed_score_q:.4f})"
            if r.speed_score is not None
            else "-"
        )
        cf = f"{r.confidence:.2f}" if r.confidence is not None else "-"
        lines.append(
            f"| {r.file} | {er} | {et} | {r.range_m:.2f} | {sp} | {cf} | {r.runtime_s:.2f} | "
            f"{_fmt(paper[0]) if paper else ''} | {_fmt(paper[1], 3) if paper else ''} |"
        )
    for i in range(len(labelled), len(PAPER_TABLE_1)):
        lines.append(f"| (paper case {i + 1}) | | | | | | | {_fmt(PAPER_TABLE_1[i][0])} | "
                     f"{_fmt(PAPER_TABLE_1[i][1], 3)} |")  # fmt: skip
    lines += ["", f"Paper runtime: {PAPER_RUNTIME_S} s per image (MATLAB, 2.4 GHz i5).", ""]
    lines += ["## Summary", "", "| set | images | labelled | success | found | precision | "
              "median abs E_T [m] | median abs E_R [deg] | mean SPEED+ score (answered) | median / "
              "p95 runtime [s] | image proc. / hypotheses / refinement / verification [s] |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for key in ("all", "without_earth", "with_earth"):
        b = summary.get(key)
        if not b or not b["n_images"]:
            continue
        sr = f"{100 * b['success_rate']:.0f} %" if b["success_rate"] is not None else "-"
        fr = f"{100 * b['found_rate']:.0f} %" if b["found_rate"] is not None else "-"
        pr = f"{100 * b['precision']:.0f} %" if b["precision"] is not None else "-"
        tm = b["median_timings_s"]
        stages = ("image_processing", "hypotheses", "refinement", "verification")
        split = " / ".join(f"{tm.get(k, np.nan):.3f}" for k in stages) if tm else "-"
        ms = f"{b['mean_speed_score']:.4f}" if b.get("mean_speed_score") is not None else "-"
        lines.append(
            f"| {key} | {b['n_images']} | {b['n_labelled']} | {sr} | {fr} | {pr} | "
            f"{_fmt(b['median_abs_E_T_m'], 3)} | {_fmt(b['median_abs_E_R_deg'])} | {ms} | "
            f"{b['median_runtime_s']:.3f} / {b['p95_runtime_s']:.3f} | {split} |"
        )
    amb = summary.get("all", {}).get("n_ambiguous", 0)
    if amb:
        lines += ["", f"Ambiguous (no pose, but the best pose and its flip, every other pose "
                      f"excluded): {amb} images, the truth one of the two in "
                      f"{summary['all']['n_ambiguous_truth_among']}."]  # fmt: skip
    lines += ["", "## Images without a pose", ""]
    for r in results:
        if not r.found:
            lines.append(f"- {r.file}: {r.reason}")
    Path(path).write_text("\n".join(lines) + "\n")


CSV_FIELDS = (
    "file", "labelled", "earth", "found", "success", "range_m", "E_T1_m", "E_T2_m", "E_T3_m",
    "E_R1_deg", "E_R2_deg", "E_R3_deg", "rotation_error_deg", "translation_error_m",
    "speed_score", "speed_score_t", "speed_score_q", "confidence", "reprojection_error_px",
    "score", "hypotheses_tried", "runtime_s",
    "t_image_processing_s", "t_hypotheses_s", "t_refinement_s", "t_verification_s", "q_est",
    "t_est_m", "q_true",
    "t_true_m", "reason", "ambiguous", "truth_among",
)  # fmt: skip


def write_csv(path, results) -> None:
    def vec(v, i):
        return "" if v is None else f"{v[i]:.6g}"

    def arr(v):
        return "" if v is None else " ".join(f"{x:.8g}" for x in v)

    def num(v):
        return "" if v is None else f"{v:.6g}"

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_FIELDS)
        for r in results:
            w.writerow(
                [
                    r.file, r.labelled, "" if r.earth is None else r.earth, r.found,
                    "" if r.success is None else r.success, num(r.range_m),
                    vec(r.E_T_m, 0), vec(r.E_T_m, 1), vec(r.E_T_m, 2),
                    vec(r.E_R_deg, 0), vec(r.E_R_deg, 1), vec(r.E_R_deg, 2),
                    num(r.rotation_error_deg), num(r.translation_error_m), num(r.speed_score),
                    num(r.speed_score_t), num(r.speed_score_q), num(r.confidence),
                    num(r.reprojection_error_px), num(r.score),
                    "" if r.hypotheses_tried is None else r.hypotheses_tried, f"{r.runtime_s:.4f}",
                    num(r.timings.get("image_processing")), num(r.timings.get("hypotheses")),
                    num(r.timings.get("refinement")), num(r.timings.get("verification")),
                    arr(r.q_est), arr(r.t_est), arr(r.q_true),
                    arr(r.t_true), r.reason, r.ambiguous,
                    "" if r.truth_among is None else r.truth_among,
                ]
            )  # fmt: skip


def evaluate_folder(
    folder,
    camera=None,
    model=None,
    params: InitParams = InitParams(),
    out_dir=None,
    overlays: bool = True,
    limit: int | None = None,
    background: str = "unknown",
) -> EvalResult:
    """Run `initialize_pose` on every image of `folder` and compare with its labels.

    background: "unknown" (params as given), "dark" (every image has space behind the target:
    `InitParams.dark_background`) or "labels" (dark where the image's label says there is no
    Earth, as the image loop knows from the servicer's orbit and attitude; rendered sets).

    camera: a Camera or anything `load_camera` takes; None: the folder's camera.json when it
    has one (as SPEED/SPEED+ folders do), else "prisma"; model: a Wireframe or anything
    `load_wireframe` takes; None: "tango-speed" when the labels are SPEED/SPEED+ style (their
    poses are of that body frame: with "tango" every answer would be off by the frames'
    difference), else "tango". out_dir: where results.csv, report.md and overlays/ go (default
    runs/pose_init_eval/<folder name>; never inside `folder`, which may be read-only data).
    limit: evaluate only the first `limit` images (sorted by name).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"not a folder: {folder}")
    if background not in ("unknown", "dark", "labels"):
        raise InputError(f'background must be "unknown", "dark" or "labels", got {background!r}')
    if camera is None:
        camera = folder / "camera.json" if (folder / "camera.json").is_file() else "prisma"
    cam = camera if isinstance(camera, Camera) else load_camera(camera)
    if model is None:
        model = "tango-speed" if speed_style_labels(folder) else "tango"
    mdl = model if isinstance(model, Wireframe) else load_wireframe(model)
    if limit is not None:
        limit = check_int(limit, "limit", ge=1)
    target = check_output_dir(
        Path(out_dir) if out_dir is not None else Path("runs") / "pose_init_eval" / folder.name
    )
    labels = read_labels(folder)
    names = sorted(labels)[: limit if limit is not None else None]
    if not names:
        raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    with staged_dir(target) as out:  # all old or all new (io_atomic)
        res = _evaluate(folder, names, labels, cam, mdl, params, out, overlays, background)
    return EvalResult(
        res.results,
        res.summary,
        target / res.csv_path.name,
        target / res.markdown_path.name,
        None if res.overlay_dir is None else target / res.overlay_dir.name,
    )


def _evaluate(
    folder, names, labels, cam, mdl, params, out: Path, overlays: bool, background="unknown"
) -> EvalResult:
    ov_dir = out / "overlays" if overlays else None
    if ov_dir is not None:
        ov_dir.mkdir(exist_ok=True)
    results = []
    dark = replace(params, dark_background=True)
    for name in names:
        lab = labels[name]
        earth = lab[2] if lab is not None else None
        p = dark if background == "dark" or (background == "labels" and earth is False) else params
        res, est, img = evaluate_image(folder / name, cam, mdl, lab, p)
        results.append(res)
        if ov_dir is not None and img is not None:
            ov = overlay_image(
                img, cam, mdl, est, res.q_true, res.t_true, est.segments if est else None
            )
            cv2.imwrite(str(ov_dir / (Path(name).stem + ".png")), ov)
    summary = summarize(results)
    csv_path = out / "results.csv"
    md_path = out / "report.md"
    write_csv(csv_path, results)
    write_markdown(md_path, results, summary, folder, cam, mdl)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return EvalResult(tuple(results), summary, csv_path, md_path, ov_dir)
