"""Images in the loop: the navigation filter fed by line measurements detected in rendered images.

    from spacepose.analysis.images import run_images
    res = run_images(load_scenario("roe3"), "runs/roe3-images", earth=True)

World side (may use the truth): `TruthRenderer` renders the camera image of step k from the true
pose, the true Sun direction (truth.sun_i rotated into the camera, R_c_i = R(q_i_s)^T), the true
illumination of the target (eclipse: dark; penumbra: dimmed) and optionally the Earth
(`EarthView` from truth.r_s_i and R_c_i). It also reports the Sun's angle to the boresight and the
eclipse state, which an onboard scheduler predicts from the servicer's own orbit, attitude and the
Sun ephemeris.

Navigation side (never sees the truth): `ImageTracker` is the measurement source of
`analysis.run.run_filter`: `source(k, geom, state)` receives only the step, the servicer's own
geometry and the filter state; it asks the renderer for the image of step k (an image, not a pose),
detects lines (`vision.tracking.detect_lines`), associates them with the model projected from the
filter's prediction (`vision.tracking.associate`, gates from `pose_covariance_camera`) and
returns the line measurements, or None and a counted reason (sun_in_fov, eclipse, blank_frame,
saturated_frame, few_lines, lost, ...). It also runs the track-quality logic: a track is
*tentative* after an initialisation until a second, independent `initialize_pose` agrees with
it, and *lost* after `lost_after` measurement frames in a row with fewer than `min_lines`
associated lines, `nis_frames` frames in a row with a mean normalised innovation above
`nis_threshold`, or a predicted pose 1-sigma above `max_sigma_*` (after a long gap). While
tentative or lost it tries `initialize_pose` on the current image and re-initialises the filter
when the new pose disagrees with the prediction and explains the image better. Re-initialisation
overwrites the arrays of the `FilterState` handed to the source in place (the `run_filter` loop
then continues from it; see `_overwrite_state`).

`run_images` acquires (initialises from the first image where `initialize_pose` succeeds and the
tracker validates it), runs `run_filter` from that step with the tracker as source, writes the
same files as `spacepose run` (truth.csv, estimate.csv, errors.csv, summary.json, report.md and
the plots) plus frames.csv and contact_sheet.png, and runs the simulated-correspondence filter of
the same scenario for the comparison in the report.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError, NoPoseFound, SpaceposeError
from ..io_atomic import staged_dir
from ..models import visible_segments
from ..navigation import FilterState, ServicerGeometry, initialize_state, predicted_pose
from ..navigation.mekf import carry_inertia, pose_covariance_camera
from ..render import EarthView, RenderSettings, render
from ..rotations import dcm_from_quat
from ..validation import check_output_dir, check_run
from ..vision.pose_init import InitParams, initialize_pose
from ..vision.tracking import (
    REJECT_REASONS,
    Association,
    DetectParams,
    TrackParams,
    associate,
    detect_lines,
)
from . import report  # sets matplotlib's Agg backend before pyplot is imported
from .errors import PAPER_TABLE4, paper_rms_3d, steady_state_stats
from .evidence import evidence_status, steady_state_window
from .run import (
    RunSettings,
    ScenarioResult,
    attitude_model_label,
    geometry_at,
    inertia_summary,
    run_filter,
    run_scenario,
    settings_from_scenario,
    truth_model_label,
)

SKIP_REASONS = (
    "sun_in_fov",
    "eclipse",
    "blank_frame",
    "saturated_frame",
    "few_lines",
    "lost",
    "vision_error",
)
EARTH_VIEWS = ("physical", "background")


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImageLoopParams:
    """Image-in-the-loop options (the defaults are the tuned values of docs/images_loop.md).

    detect / track / init: line detection, association and pose-initialisation parameters.
    min_lines: fewer associated lines -> the update is skipped ("few_lines").
    lost_after: that many measurement frames in a row with fewer than min_lines -> lost.
    nis_threshold / nis_frames: mean normalised squared line distance of a frame (1 when the
        prediction is consistent) above the threshold for that many frames in a row -> lost.
    max_sigma_pos_m / max_sigma_att_deg: predicted 1-sigma (largest axis) above either -> lost,
        and no update is made until an initialisation succeeds (the linearised update is not
        trusted that far from its prediction).
    recover_frames: a lost track with that many good frames in a row (>= 2 min_lines, NIS
        below the threshold) is tracked again without re-initialisation; while lost the
        associations only judge the track (no updates).
    init_every: while lost, try initialize_pose every that many frames (acquisition: every
        usable frame).
    confirm_every: while tentative, try a confirming initialize_pose every that many frames.
    confirm_frames: a tentative track with that many good frames in a row is confirmed too
        (temporal consistency; initialize_pose fails in some lighting phases).
    reacquire_sigma_pos_m / reacquire_sigma_att_deg: while the prediction is too uncertain,
        each frame also tries the prediction itself as an initialisation, with its covariance
        scaled down to at most these (gates and refinement prior), validated like an
        initialisation; success re-initialises the filter at the refined pose.
    agree_deg / agree_m: an initialisation agrees with the prediction within these.
    better_margin: a disagreeing initialisation replaces a lost track when the tracker
        associates at least that many more lines at its pose than at the prediction (or the
        prediction's NIS is above the threshold, or the prediction is too uncertain); it
        replaces a tentative track when it associates at least as many.
    init_min_lines / init_max_rms_px: an initialisation is accepted when the tracker associates
        at least that many lines at its pose with at most this RMS distance.
    init_sigma_pos_m / init_sigma_att_deg / init_sigma_vel_m_s / init_sigma_omega_deg_s:
        1-sigma of a filter (re-)initialisation, camera axes (position: range third).
    sun_margin_deg: the Sun closer than half the FOV diagonal + margin to the boresight ->
        sun_in_fov gap.
    blank_bright_dn / blank_min_pixels: a frame with fewer pixels above bright_dn is blank.
    saturated_mean_dn: a frame with a mean above it is saturated.
    """

    detect: DetectParams = DetectParams()
    track: TrackParams = TrackParams()
    init: InitParams = InitParams(
        range_m=(1.5, 8.0), range_slack=0.1, max_outside_fraction=0.8, max_border_contact=1.0
    )
    min_lines: int = 2
    lost_after: int = 10
    nis_threshold: float = 25.0
    nis_frames: int = 5
    max_sigma_pos_m: float = 0.3
    max_sigma_att_deg: float = 15.0
    reacquire_sigma_pos_m: float = 0.1
    reacquire_sigma_att_deg: float = 10.0
    recover_frames: int = 5
    init_every: int = 3
    confirm_every: int = 10
    confirm_frames: int = 30
    agree_deg: float = 8.0
    agree_m: float = 0.1
    better_margin: int = 2
    init_min_lines: int = 5
    init_max_rms_px: float = 1.5
    init_sigma_pos_m: tuple = (0.02, 0.02, 0.10)
    init_sigma_att_deg: tuple = (2.0, 2.0, 2.0)
    init_sigma_vel_m_s: tuple = (0.05, 0.05, 0.05)
    init_sigma_omega_deg_s: tuple = (3.0, 3.0, 3.0)
    sun_margin_deg: float = 5.0
    blank_bright_dn: float = 10.0
    blank_min_pixels: int = 200
    saturated_mean_dn: float = 250.0

    def __post_init__(self):
        for name in ("min_lines", "lost_after", "nis_frames", "recover_frames", "init_every"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"ImageLoopParams.{name} must be >= 1")
        if int(self.confirm_every) < 1 or int(self.init_min_lines) < 1:
            raise InputError("ImageLoopParams.confirm_every and init_min_lines must be >= 1")
        for name in ("init_sigma_pos_m", "init_sigma_att_deg", "init_sigma_vel_m_s"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or np.any(~np.isfinite(v)) or np.any(v <= 0):
                raise InputError(f"ImageLoopParams.{name} must be 3 positive numbers")


# ---------------------------------------------------------------------------------------------
def _gmst_rad(epoch_iso: str, t_s: float) -> float:
    """Greenwich mean sidereal angle (IAU 1982 linear form, ~0.1 s): which longitudes face the
    camera. Only the look of the Earth depends on it."""
    from datetime import UTC, datetime

    s = epoch_iso.replace("Z", "+00:00") if epoch_iso else "2000-01-01T12:00:00+00:00"
    dt = datetime.fromisoformat(s)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    jd = dt.timestamp() / 86400.0 + 2440587.5 + t_s / 86400.0
    deg = 280.46061837 + 360.98564736629 * (jd - 2451545.0)
    return math.radians(deg % 360.0)


@dataclass
class Frame:
    """What the camera delivers at one step: the image (None when not rendered) and the
    conditions an onboard scheduler knows (Sun angle to the boresight, eclipse)."""

    image: np.ndarray | None
    sun_angle_deg: float
    illumination: float
    timings_s: dict = field(default_factory=dict)


class TruthRenderer:
    """World side of the loop: renders the camera image of step k from the truth.

    earth: False (black sky), True (the Earth where it really is: with the default along-track
    pointing it is below the field of view) or "background" (clutter stress test: an Earth limb
    and textured ground placed behind the target, lit by the true Sun, never eclipsing it).
    eclipses=False lights the target even in the Earth's shadow (the assumption of simulated
    correspondences; with the physical Earth the renderer still darkens it).
    """

    def __init__(
        self,
        truth,
        mesh,
        camera: Camera,
        earth: bool | str = False,
        settings: RenderSettings = RenderSettings(),
        backend: str = "auto",
        seed: int = 0,
        earth_tilt_deg: float = 3.0,
        eclipses: bool = True,
    ):
        if earth not in (False, True, "physical", "background"):
            raise InputError(f"earth must be True, False or 'background', got {earth!r}")
        self._truth = truth
        self._mesh = mesh
        self.camera = camera
        self.earth = "physical" if earth is True else (earth or None)
        self.settings = settings
        self.backend = backend
        self.seed = int(seed)
        self.earth_tilt_deg = float(earth_tilt_deg)
        self.eclipses = bool(eclipses)
        self.n = len(truth.t_s)

    def sun_c(self, k: int) -> np.ndarray:
        R_c_i = dcm_from_quat(self._truth.q_i_s[k]).T
        return R_c_i @ self._truth.sun_i[k]

    def conditions(self, k: int) -> tuple[float, float]:
        """(Sun angle to the boresight (deg), illumination of the target in [0, 1])."""
        s = self.sun_c(k)
        ang = math.degrees(math.acos(float(np.clip(s[2], -1.0, 1.0))))
        return ang, float(self._truth.illumination_t[k]) if self.eclipses else 1.0

    def _earth_view(self, k: int, sun_c: np.ndarray) -> EarthView | None:
        tr = self._truth
        gmst = _gmst_rad(getattr(tr, "epoch", ""), float(tr.t_s[k]))
        if self.earth == "physical":
            return EarthView(r_i=tr.r_s_i[k], R_c_i=dcm_from_quat(tr.q_i_s[k]).T, gmst_rad=gmst)
        if self.earth == "background":
            r = float(np.linalg.norm(tr.r_s_i[k]))
            half = math.asin(6378137.0 / r)
            a = half - math.radians(self.earth_tilt_deg)
            sp = np.array([sun_c[0], sun_c[1], 0.0])
            sp = sp / np.linalg.norm(sp) if np.linalg.norm(sp) > 1e-9 else np.array([0, -1.0, 0])
            d = math.cos(a) * np.array([0.0, 0.0, 1.0]) - math.sin(a) * sp  # away from the Sun
            return EarthView.from_camera_frame(d * r, gmst_rad=gmst)
        return None

    def frame(self, k: int) -> Frame:
        """The image of step k (None in eclipse: the target is not lit, nothing to render)."""
        ang, ill = self.conditions(k)
        if ill <= 0.0:
            return Frame(None, ang, ill)
        tr = self._truth
        sun_c = self.sun_c(k)
        settings = self.settings
        if ill < 1.0:  # penumbra: less sunlight (and ambient, negligible)
            settings = replace(settings, exposure=settings.exposure * ill)
        t0 = time.perf_counter()
        res = render(
            self._mesh,
            self.camera,
            tr.q_c_t[k],
            tr.t_c[k],
            sun_c,
            earth=self._earth_view(k, sun_c),
            settings=settings,
            backend=self.backend,
            rng=self.seed * 1_000_003 + k,
        )
        return Frame(res.image, ang, ill, {"render": time.perf_counter() - t0})


# ---------------------------------------------------------------------------------------------
FRAME_COLUMNS = (
    ["k", "t_s", "mode", "status", "illumination", "sun_angle_deg"]
    + ["n_detected", "n_model", "n_associated"]
    + [f"rejected_{r}" for r in REJECT_REASONS]
    + ["rms_px", "mean_nis", "sigma_pos_m", "sigma_att_deg"]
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
        self.k_offset = 0  # step of the run's k = 0 in the full truth

    def row(self, **kw) -> dict:
        r = dict.fromkeys(FRAME_COLUMNS, "")
        r.update(kw)
        self.rows.append(r)
        return r

    def event(self, kind: str, k: int, t: float, **kw) -> None:
        self.events.append({"event": kind, "k": int(k), "t_s": float(t), **kw})

    def image(self, k_full: int, image: np.ndarray, segs: np.ndarray | None) -> None:
        if self.every and self.frames_dir is not None and k_full % self.every == 0:
            self.frames_dir.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(self.frames_dir / f"frame_{k_full:05d}.png"), image)
        for target in self.keep_steps:
            if target <= k_full and target not in self.kept:
                self.kept[target] = (k_full, image, None if segs is None else segs.copy())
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


# ---------------------------------------------------------------------------------------------
def _overwrite_state(state: FilterState, new: FilterState) -> None:
    """Re-initialise the filter in place: copy `new` into `state`.

    `run_filter` hands the source its current state and continues with the same object when the
    source returns (None, reason), so writing into it is how a measurement source can reset the
    filter without a copy of the loop. The ROE block of P is rescaled to the original a_ref
    (the error-state scale of `state`)."""
    s = new.a_ref / state.a_ref  # x_old = x_new / s for the a_ref * dROE block
    scale = np.ones(new.n_err)
    scale[:6] = 1.0 / s
    P = new.P * np.outer(scale, scale)
    if P.shape != state.P.shape:
        raise InputError("cannot re-initialise FilterState in place: error-state sizes differ")
    for name, val in (("roe", new.roe), ("q_s_t", new.q_s_t), ("omega_t", new.omega_t), ("P", P)):
        arr = getattr(state, name)
        if not isinstance(arr, np.ndarray) or not arr.flags.writeable or arr.shape != val.shape:
            raise InputError(f"cannot re-initialise FilterState.{name} in place")
        np.copyto(arr, val)
    for name in ("inertia_l", "q_t_p", "adapt", "euler_active"):
        object.__setattr__(state, name, getattr(new, name))


def _pose_distance(q1, t1, q2, t2) -> tuple[float, float]:
    R = dcm_from_quat(q1) @ dcm_from_quat(q2).T
    ang = math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    return ang, float(np.linalg.norm(np.asarray(t1) - np.asarray(t2)))


def frame_check(image: np.ndarray, params: ImageLoopParams) -> str | None:
    """'saturated_frame', 'blank_frame' or None (the frame can be used)."""
    if float(image.mean()) > params.saturated_mean_dn:
        return "saturated_frame"
    if int(np.count_nonzero(image > params.blank_bright_dn)) < params.blank_min_pixels:
        return "blank_frame"
    return None


def half_fov_diagonal_deg(camera: Camera) -> float:
    x = max(camera.K[0, 2] + 0.5, camera.width - 0.5 - camera.K[0, 2]) / camera.fx
    y = max(camera.K[1, 2] + 0.5, camera.height - 0.5 - camera.K[1, 2]) / camera.fy
    return math.degrees(math.atan(math.hypot(x, y)))


@dataclass
class _InitResult:
    q_c_t: np.ndarray
    t_c: np.ndarray
    assoc: Association
    seconds: float


class ImageTracker:
    """Measurement source `source(k, geom, state)` of `run_filter` from images.

    `frames(k) -> Frame` supplies the image of step k; nothing else of the world is visible
    here. `initializer(image, camera, model, init_params)` returns an object with q_c_t, t_c or
    raises NoPoseFound (default `vision.initialize_pose`). Modes: "tentative" (initialised, not
    yet confirmed by a second initialisation), "tracking", "lost". Counters and events go to the
    FrameRecorder.
    """

    def __init__(
        self,
        frames: Callable[[int], Frame],
        model,
        camera: Camera,
        t_s,
        params: ImageLoopParams = ImageLoopParams(),
        record: FrameRecorder | None = None,
        mode: str = "tentative",
        initializer: Callable | None = None,
        state_options: dict | None = None,
    ):
        self.frames = frames
        self.state_options = dict(state_options or {})  # initialize_state kwargs (inertia)
        self.initializer = initializer or initialize_pose
        self.model = model
        self.camera = camera
        self.t_s = np.asarray(t_s, float)
        self.p = params
        self.record = record if record is not None else FrameRecorder()
        self.mode = mode
        self.half_fov_deg = half_fov_diagonal_deg(camera)
        self.n_few = 0
        self.n_bad_nis = 0
        self.n_good = 0
        self.since_init_try = 10**9
        self.counts = {
            "reinitializations": 0,
            "confirmations": 0,
            "init_attempts": 0,
            "init_failures": 0,
            "lost_events": 0,
            "recovered_without_init": 0,
            "reacquisitions": 0,
            "confirmed_by_tracking": 0,
        }
        self._last_return = None
        self._last_row = None
        self.last_init_s = float("nan")

    # ---- helpers --------------------------------------------------------------------------
    def _detect(self, image):
        t0 = time.perf_counter()
        seg, cam = detect_lines(image, self.camera, self.p.detect)
        return seg, cam, time.perf_counter() - t0

    def try_initialize(self, image, seg, cam, k: int) -> tuple[_InitResult | None, str]:
        """initialize_pose on the image, validated by the tracker's association; the time it
        took (s) is in `self.last_init_s`."""
        self.counts["init_attempts"] += 1
        t0 = time.perf_counter()
        self.last_init_s = float("nan")
        try:
            est = self.initializer(image, self.camera, self.model, self.p.init)
        except NoPoseFound as exc:
            self.counts["init_failures"] += 1
            self.last_init_s = time.perf_counter() - t0
            return None, "no_pose: " + str(exc).split(":")[0][:40]
        except (SpaceposeError, ValueError, np.linalg.LinAlgError, cv2.error) as exc:
            self.counts["init_failures"] += 1
            self.last_init_s = time.perf_counter() - t0
            return None, f"init_error: {type(exc).__name__}"
        P0 = np.diag(
            np.concatenate(
                [
                    np.asarray(self.p.init_sigma_pos_m, float) ** 2,
                    np.deg2rad(np.asarray(self.p.init_sigma_att_deg, float)) ** 2,
                ]
            )
        )
        assoc = associate(seg, self.model, cam, est.q_c_t, est.t_c, P0, self.p.track)
        dt = self.last_init_s = time.perf_counter() - t0
        if len(assoc) < self.p.init_min_lines or not (
            assoc.refined_rms_px <= self.p.init_max_rms_px
        ):
            self.counts["init_failures"] += 1
            return None, f"rejected: {len(assoc)} lines, rms {assoc.refined_rms_px:.1f} px"
        return _InitResult(np.asarray(est.q_c_t), np.asarray(est.t_c), assoc, dt), "ok"

    def _reacquire(self, seg, cam, q_pred, t_pred, P_pose) -> _InitResult | None:
        """The prediction as an initialisation hypothesis (after a long gap): association with
        the covariance scaled down to at most `reacquire_sigma_*`, validated like an
        initialisation; its refined pose is returned."""
        p = self.p
        sig = np.sqrt(np.clip(np.diag(P_pose), 1e-30, None))
        f = min(
            1.0,
            p.reacquire_sigma_pos_m / float(sig[:3].max()),
            math.radians(p.reacquire_sigma_att_deg) / float(sig[3:].max()),
        )
        assoc = associate(seg, self.model, cam, q_pred, t_pred, P_pose * f * f, p.track)
        ok = len(assoc) >= p.init_min_lines and assoc.refined_rms_px <= p.init_max_rms_px
        if not ok or assoc.q_c_t_refined is None:
            return None
        return _InitResult(assoc.q_c_t_refined, assoc.t_c_refined, assoc, 0.0)

    def initial_state(self, init: _InitResult, t: float, geom: ServicerGeometry, state=None):
        """Filter state from an initialisation: its pose, zero velocity and rate, with the
        ImageLoopParams 1-sigma (acquisition, or a `state` that disagrees with it).

        With a `state` whose predicted position agrees with the initialisation (within 3 sigma +
        `agree_m`), its translational estimate and covariance and its rate are kept and only the
        attitude is reset (with the initialisation sigma; rate sigma as at acquisition): a
        coasted relative orbit is better than an initialisation's range, and a loose velocity
        sigma at 3 m range lets a few poor lines drag the orbit away. A disagreeing state was
        diverging: its velocity and rate are not reused."""
        p = self.p

        def fresh(v_c=None, omega_c=None):
            return initialize_state(
                t,
                init.q_c_t,
                init.t_c,
                geom,
                v_c=v_c,
                omega_c=omega_c,
                sigma_pos_c=np.asarray(p.init_sigma_pos_m, float),
                sigma_att_c=np.deg2rad(np.asarray(p.init_sigma_att_deg, float)),
                sigma_vel_c=np.asarray(p.init_sigma_vel_m_s, float),
                sigma_omega_c=np.deg2rad(np.asarray(p.init_sigma_omega_deg_s, float)),
                **self.state_options,
            )

        if state is None:
            return fresh()
        _, t_pred = predicted_pose(state, geom)
        P_pose = pose_covariance_camera(state, geom)
        gap = float(np.linalg.norm(np.asarray(init.t_c) - t_pred))
        if gap > 3.0 * math.sqrt(float(np.trace(P_pose[:3, :3]))) + p.agree_m:
            return carry_inertia(fresh(), state)
        omega_c = geom.R_c_s @ dcm_from_quat(state.q_s_t) @ state.omega_t
        new = fresh(omega_c=omega_c)
        s = new.a_ref / state.a_ref  # old error units -> new: x_new = s x_old
        new = carry_inertia(new, state)
        P = new.P.copy()
        P[:6, :6] = state.P[:6, :6] * s * s
        P[:6, 6:] = 0.0
        P[6:, :6] = 0.0
        return replace(new, roe=state.roe.copy(), P=P)

    # ---- the source -----------------------------------------------------------------------
    def __call__(self, k: int, geom: ServicerGeometry, state: FilterState):
        t_call = time.perf_counter()
        if self._last_row is not None and self._last_return is not None:
            self._last_row["filter_ms"] = 1e3 * (t_call - self._last_return)
        self._last_row = None
        meas, reason, row = self._step(k, geom, state)
        self._last_row = row if meas is not None else None
        self._last_return = time.perf_counter()
        return meas, reason

    def _step(self, k, geom, state):
        p = self.p
        rec = self.record
        kf = k + rec.k_offset
        t = float(self.t_s[k])
        row = rec.row(k=kf, t_s=t, mode=self.mode)
        frame = self.frames(k)
        row.update(illumination=frame.illumination, sun_angle_deg=frame.sun_angle_deg)
        if frame.sun_angle_deg < self.half_fov_deg + p.sun_margin_deg:
            row["status"] = "sun_in_fov"
            return None, "sun_in_fov", row
        if frame.image is None:
            row["status"] = "eclipse"
            return None, "eclipse", row
        row["render_ms"] = 1e3 * frame.timings_s.get("render", float("nan"))
        bad = frame_check(frame.image, p)
        if bad is not None:
            row["status"] = bad
            rec.image(kf, frame.image, None)
            return None, bad, row
        try:
            seg, cam, t_det = self._detect(frame.image)
        except (SpaceposeError, cv2.error) as exc:
            row["status"] = f"vision_error: {type(exc).__name__}"
            return None, "vision_error", row
        row["detect_ms"] = 1e3 * t_det
        row["n_detected"] = len(seg)
        q_pred, t_pred = predicted_pose(state, geom)
        P_pose = pose_covariance_camera(state, geom)
        sig = np.sqrt(np.clip(np.diag(P_pose), 0, None))
        sig_pos, sig_att = float(sig[:3].max()), math.degrees(float(sig[3:].max()))
        row.update(sigma_pos_m=sig_pos, sigma_att_deg=sig_att)
        too_uncertain = sig_pos > p.max_sigma_pos_m or sig_att > p.max_sigma_att_deg
        if too_uncertain and self.mode != "lost":
            self._set_lost(k, t, f"predicted sigma {sig_pos:.2f} m / {sig_att:.1f} deg")
        # ---- initialisation attempts (tentative: confirm; lost: re-acquire)
        self.since_init_try += 1
        every = p.confirm_every if self.mode == "tentative" else p.init_every
        if self.mode in ("tentative", "lost") and self.since_init_try >= every:
            self.since_init_try = 0
            init, why = self.try_initialize(frame.image, seg, cam, k)
            row["init_ms"] = 1e3 * self.last_init_s
            row["init_result"] = why if init is None else "ok"
            if init is not None:
                ang, dpos = _pose_distance(init.q_c_t, init.t_c, q_pred, t_pred)
                pred_assoc = associate(seg, self.model, cam, q_pred, t_pred, P_pose, p.track)
                agree = ang < p.agree_deg and dpos < p.agree_m
                margin = 0 if self.mode == "tentative" else p.better_margin
                better = len(init.assoc) >= len(pred_assoc) + margin or not (
                    pred_assoc.mean_nis < p.nis_threshold
                )
                if agree and not too_uncertain:
                    if self.mode == "tentative":
                        self.counts["confirmations"] += 1
                    rec.event("confirmed", k + rec.k_offset, t, angle_deg=ang, dpos_m=dpos)
                    self.mode = "tracking"
                    row["init_result"] = "agrees"
                    self._reset_counters()
                elif too_uncertain or better:
                    _overwrite_state(state, self.initial_state(init, t, geom, state))
                    self.counts["reinitializations"] += 1
                    rec.event(
                        "reinitialized",
                        k + rec.k_offset,
                        t,
                        from_mode=self.mode,
                        angle_deg=ang,
                        dpos_m=dpos,
                        lines=len(init.assoc),
                    )
                    self.mode = "tentative"
                    row["init_result"] = "reinitialized"
                    self._reset_counters()
                    q_pred, t_pred = predicted_pose(state, geom)
                    P_pose = pose_covariance_camera(state, geom)
                    too_uncertain = False
                else:
                    row["init_result"] = "disagrees_kept"
        if too_uncertain:
            # re-acquisition from the coasted prediction: its association, refined with a
            # capped prior, validated like an initialisation, re-initialises the filter
            t0 = time.perf_counter()
            re = self._reacquire(seg, cam, q_pred, t_pred, P_pose)
            row["associate_ms"] = 1e3 * (time.perf_counter() - t0)
            if re is None:
                row["status"] = "lost"
                rec.image(kf, frame.image, None)
                return None, "lost", row
            _overwrite_state(state, self.initial_state(re, t, geom, state))
            self.counts["reacquisitions"] += 1
            rec.event(
                "reacquired",
                kf,
                t,
                lines=len(re.assoc),
                rms_px=re.assoc.refined_rms_px,
                correction_deg=re.assoc.correction_deg,
                correction_m=re.assoc.correction_m,
            )
            self.mode = "tentative"
            self._reset_counters()
            q_pred, t_pred = predicted_pose(state, geom)
            P_pose = pose_covariance_camera(state, geom)
        # ---- association with the prediction
        t0 = time.perf_counter()
        try:
            assoc = associate(seg, self.model, cam, q_pred, t_pred, P_pose, p.track)
        except InputError as exc:
            row["status"] = f"vision_error: {exc}"[:60]
            return None, "vision_error", row
        row["associate_ms"] = 1e3 * (time.perf_counter() - t0)
        row.update(
            n_model=assoc.n_model,
            n_associated=len(assoc),
            rms_px=assoc.rms_distance_px,
            mean_nis=assoc.mean_nis,
            **{f"rejected_{r}": c for r, c in assoc.rejected.items()},
        )
        rec.image(kf, frame.image, np.hstack([assoc.uv1, assoc.uv2]) if len(assoc) else None)
        self._quality(k, t, assoc)
        row["mode"] = self.mode
        if len(assoc) < p.min_lines:
            row["status"] = "few_lines"
            return None, "few_lines", row
        if self.mode == "lost":  # associations only judge the track until it recovers
            row["status"] = "lost"
            return None, "lost", row
        row["status"] = "update"
        return assoc.measurements(cam, p.track.sigma_px), None, row

    def _reset_counters(self):
        self.n_few = self.n_bad_nis = self.n_good = 0

    def _set_lost(self, k, t, why):
        self.mode = "lost"
        self.counts["lost_events"] += 1
        self.record.event("lost", k + self.record.k_offset, t, reason=why)
        self._reset_counters()
        self.since_init_try = 10**9  # try an initialisation now

    def _quality(self, k, t, assoc: Association):
        p = self.p
        few = len(assoc) < p.min_lines
        bad = not few and not (assoc.mean_nis <= p.nis_threshold)
        self.n_few = self.n_few + 1 if few else 0
        self.n_bad_nis = self.n_bad_nis + 1 if bad else 0
        good = len(assoc) >= 2 * p.min_lines and not bad
        self.n_good = self.n_good + 1 if good else 0
        if self.mode == "tentative" and self.n_good >= p.confirm_frames:
            self.mode = "tracking"
            self.counts["confirmed_by_tracking"] += 1
            self.record.event("confirmed_by_tracking", k + self.record.k_offset, t)
            self._reset_counters()
            return
        if self.mode == "lost":
            if self.n_good >= p.recover_frames:
                self.mode = "tracking"
                self.counts["recovered_without_init"] += 1
                self.record.event("recovered", k + self.record.k_offset, t)
                self._reset_counters()
            return
        if self.n_few >= p.lost_after:
            self._set_lost(k, t, f"{self.n_few} frames with < {p.min_lines} lines")
        elif self.n_bad_nis >= p.nis_frames:
            self._set_lost(k, t, f"{self.n_bad_nis} frames with NIS > {p.nis_threshold:g}")


def image_source_factory(
    earth: bool | str = False,
    render_settings: RenderSettings = RenderSettings(),
    track_params: TrackParams | None = None,
    init_params: InitParams | None = None,
    record: FrameRecorder | None = None,
    params: ImageLoopParams = ImageLoopParams(),
    mesh=None,
    backend: str = "auto",
    render_seed: int = 0,
    mode: str = "tentative",
    initializer: Callable | None = None,
):
    """A `source_factory(truth, model, camera, settings)` for `run_scenario` / `run_filter`:
    renders the truth (TruthRenderer) and tracks lines in the images (ImageTracker).

    The tracker sees the renderer's `frame(k)` only (images and the onboard-predictable Sun
    angle / eclipse flag). `mode` is the track state the filter starts in ("tentative" after an
    image initialisation, "tracking" when started from a trusted state).
    """
    from ..models import load_mesh

    if track_params is not None:
        params = replace(params, track=track_params)
    if init_params is not None:
        params = replace(params, init=init_params)

    def factory(truth, model, camera: Camera, settings: RunSettings):
        m = mesh if mesh is not None else load_mesh(_mesh_name(model))
        renderer = TruthRenderer(truth, m, camera, earth, render_settings, backend, render_seed)
        return ImageTracker(
            renderer.frame, model, camera, truth.t_s, params, record, mode, initializer
        )

    return factory


def _mesh_name(model) -> str:
    name = getattr(model, "name", "tango") or "tango"
    return name if name in ("tango", "tango-speed") else "tango"


# ---------------------------------------------------------------------------------------------
def slice_truth(truth, k0: int):
    """The truth from step k0 on (same absolute times)."""
    from ..simulation.truth import Truth, TruthSample

    arrays = {f.name: getattr(truth, f.name)[k0:] for f in fields(TruthSample)}
    return Truth(**arrays, epoch=truth.epoch, mu=truth.mu, scenario_name=truth.scenario_name)


def gap_intervals(t_s, mask) -> list[tuple[float, float]]:
    """[t_start, t_end] of the runs of True in mask (N,)."""
    m = np.asarray(mask, bool)
    if not m.any():
        return []
    d = np.diff(np.r_[0, m.astype(int), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    t = np.asarray(t_s)
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]


def gap_recovery(t_s, e_t, e_r_deg, intervals, hold_s: float = 60.0, pre_s: float = 300.0):
    """Error growth across each data gap and the time to re-converge.

    For each [t0, t1]: the 3D position / attitude errors at t0, their maximum over [t0, t1 +
    re-convergence] and at t1; the re-convergence time is the time after t1 until the error
    stays below max(2 x its RMS over the `pre_s` before the gap, 5 mm / 0.2 deg) for `hold_s`.
    """
    t = np.asarray(t_s)
    ep = np.linalg.norm(e_t, axis=1)
    ea = np.linalg.norm(e_r_deg, axis=1)
    out = []
    for t0, t1 in intervals:
        row = {"t0_s": t0, "t1_s": t1, "duration_s": t1 - t0}
        pre = (t >= t0 - pre_s) & (t < t0)
        for name, e, floor in (("position_m", ep, 0.005), ("attitude_deg", ea, 0.2)):
            base = float(np.sqrt(np.mean(e[pre] ** 2))) if pre.any() else float("nan")
            thr = max(2 * base, floor) if np.isfinite(base) else floor
            i0 = int(np.searchsorted(t, t0))
            i1 = int(min(np.searchsorted(t, t1), len(t) - 1))
            after = np.flatnonzero(t > t1)
            rec_t = float("nan")
            if len(after):
                ok = e[after] <= thr
                # first index from which ok holds for hold_s
                for j in np.flatnonzero(ok):
                    end = t[after[j]] + hold_s
                    seg = (t[after] >= t[after[j]]) & (t[after] <= end)
                    if t[after][-1] >= end and ok[seg].all():
                        rec_t = float(t[after[j]] - t1)
                        break
            hi = i1 + 1 if not np.isfinite(rec_t) else int(np.searchsorted(t, t1 + rec_t)) + 1
            row[name] = {
                "pre_gap_rms": base,
                "threshold": thr,
                "at_start": float(e[min(i0, len(e) - 1)]),
                "at_end": float(e[i1]),
                "max": float(e[i0:hi].max()) if hi > i0 else float("nan"),
                "reconverged_after_s": rec_t,
            }
        out.append(row)
    return out


@dataclass
class ImageRunResult:
    scenario: object
    truth: object
    run: object
    summary: dict
    record: FrameRecorder
    simulated: ScenarioResult | None = None
    out_dir: Path | None = None


def acquire(
    tracker: ImageTracker,
    frames: Callable[[int], Frame],
    truth,
    params: ImageLoopParams,
    outages=(),
    max_steps: int | None = None,
):
    """Acquisition before the filter runs: the first step whose image initialises (validated)
    and the initial state; rows for the frames tried go to the tracker's recorder."""
    from .run import in_outage

    rec = tracker.record
    n = len(truth.t_s) if max_steps is None else min(len(truth.t_s), max_steps)
    for k in range(n):
        t = float(truth.t_s[k])
        row = rec.row(k=k, t_s=t, mode="acquire")
        if in_outage(t, outages):
            row["status"] = "outage"
            continue
        frame = frames(k)
        row.update(illumination=frame.illumination, sun_angle_deg=frame.sun_angle_deg)
        if frame.sun_angle_deg < tracker.half_fov_deg + params.sun_margin_deg:
            row["status"] = "sun_in_fov"
            continue
        if frame.image is None:
            row["status"] = "eclipse"
            continue
        row["render_ms"] = 1e3 * frame.timings_s.get("render", float("nan"))
        rec.image(k, frame.image, None)
        bad = frame_check(frame.image, params)
        if bad:
            row["status"] = bad
            continue
        seg, cam, t_det = tracker._detect(frame.image)
        row.update(detect_ms=1e3 * t_det, n_detected=len(seg))
        init, why = tracker.try_initialize(frame.image, seg, cam, k)
        row.update(init_result=why, init_ms=1e3 * tracker.last_init_s)
        if init is None:
            row["status"] = "init_failed"
            continue
        row.update(status="initialized", n_associated=len(init.assoc))
        geom = geometry_at(truth, k)
        rec.event("initialized", k, t, lines=len(init.assoc), rms_px=init.assoc.refined_rms_px)
        return k, tracker.initial_state(init, t, geom, None)
    return None, None


def run_images(scenario, out_dir=None, *args, seed: int | None = None, **kwargs):
    """Image-in-the-loop run of `scenario` (arguments as `_run_images`), checked before it
    starts (spacepose.validation.check_run) and written transactionally (io_atomic): an
    interrupted run leaves a previous result in `out_dir` untouched. When no image initialises
    the filter, `out_dir` holds only the new frames.csv (why, frame by frame)."""
    seed = check_run(scenario, seed)
    if out_dir is None:
        return _run_images(scenario, None, *args, seed=seed, **kwargs)
    target = check_output_dir(out_dir)
    failure = None
    with staged_dir(target) as tmp:
        try:
            res = _run_images(scenario, tmp, *args, seed=seed, **kwargs)
        except NoPoseFound as exc:
            failure = NoPoseFound(str(exc).replace(str(tmp), str(target)))
    if failure is not None:
        raise failure
    res.out_dir = target
    return res


def _run_images(
    scenario,
    out_dir=None,
    earth: bool | str = True,
    seed: int | None = None,
    every: int = 0,
    contact_sheet: bool = True,
    params: ImageLoopParams = ImageLoopParams(),
    render_settings: RenderSettings = RenderSettings(),
    truth=None,
    compare_simulated: bool = True,
    simulated_result: ScenarioResult | None = None,
    progress: Callable[[str, float], None] | None = None,
    backend: str = "auto",
    initializer: Callable | None = None,
    eclipses: bool = True,
) -> ImageRunResult:
    """Image-in-the-loop run of `scenario` (see the module docstring).

    earth: True (physical Earth), False (black sky) or "background" (clutter stress test).
    seed: measurement seed of the simulated-correspondence comparison and of the sensor noise.
    every: save the raw frame of every `every`-th step to out_dir/frames (0 = none).
    initializer: replaces `vision.initialize_pose` (see ImageTracker).
    eclipses: False lights the target in the Earth's shadow too (TruthRenderer).
    Raises NoPoseFound when no image of the run initialises the filter.
    """
    from ..models import load_mesh, load_wireframe
    from ..simulation.truth import simulate_truth

    def prog(stage):
        return None if progress is None else (lambda f: progress(stage, f))

    t_start = time.perf_counter()
    timings = {}
    model = load_wireframe(scenario.target.spacecraft.model or "tango")
    mesh = load_mesh(_mesh_name(model))
    camera = scenario.camera.load()
    if truth is None:
        truth = simulate_truth(scenario, progress=prog("truth"))
    timings["truth"] = time.perf_counter() - t_start
    # the image tracker runs its own acquisition and re-initialisation (no batch initiation in
    # the filter loop, no simulated re-acquisition)
    settings = replace(
        settings_from_scenario(scenario, seed, model), initiation=None, reacquire=False
    )
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    renderer_full = TruthRenderer(
        truth, mesh, camera, earth, render_settings, backend, settings.seed, eclipses=eclipses
    )
    keep = []
    if contact_sheet:  # 12 frames spread over the sunlit steps (for the report only)
        lit = [k for k in range(len(truth.t_s)) if renderer_full.conditions(k)[1] > 0]
        if lit:
            keep = sorted({lit[int(i)] for i in np.linspace(0, len(lit) - 1, 12).round()})
    record = FrameRecorder(keep, every, None if out is None else out / "frames")
    opts = settings.state_options()
    tracker0 = ImageTracker(
        renderer_full.frame,
        model,
        camera,
        truth.t_s,
        params,
        record,
        "tentative",
        initializer,
        opts,
    )
    # ---- acquisition
    t0 = time.perf_counter()
    k0, state0 = acquire(tracker0, renderer_full.frame, truth, params, settings.outages_s)
    timings["acquisition"] = time.perf_counter() - t0
    if k0 is None:
        where = ""
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            record.write_csv(out / "frames.csv")
            where = f" (why, frame by frame: {out / 'frames.csv'})"
        raise NoPoseFound(f"no image of the run initialised the filter{where}")
    # ---- the filter from k0 with the image tracker as source
    tr = slice_truth(truth, k0) if k0 > 0 else truth
    record.k_offset = k0
    renderer = TruthRenderer(
        tr, mesh, camera, earth, render_settings, backend, settings.seed, eclipses=eclipses
    )
    tracker = ImageTracker(
        renderer.frame, model, camera, tr.t_s, params, record, "tentative", initializer, opts
    )
    tracker.counts["init_attempts"] = tracker0.counts["init_attempts"]
    tracker.counts["init_failures"] = tracker0.counts["init_failures"]
    tracker.since_init_try = 0  # the first confirmation after `confirm_every` frames
    t0 = time.perf_counter()
    run = run_filter(  # the tracker has its own lost / re-initialise logic: no monitor
        tr,
        model,
        camera,
        settings,
        source=tracker,
        progress=prog("filter"),
        state0=state0,
        monitor=False,
    )
    timings["filter_loop"] = time.perf_counter() - t0
    timings.update({f"loop_{k}": v for k, v in run.timings_s.items()})

    # ---- simulated-correspondence run of the same scenario (comparison)
    sim = simulated_result
    if sim is None and compare_simulated:
        t0 = time.perf_counter()
        sim = run_scenario(scenario, None, seed=seed, truth=truth, progress=progress)
        timings["simulated_run"] = time.perf_counter() - t0
    summary = _summary(
        scenario, truth, tr, run, settings, record, tracker, params, earth, sim, eclipses
    )
    window, notes = steady_state_window(
        settings.steady_state_window_s, float(tr.t_s[-1] - tr.t_s[0])
    )
    gaps = [(a, b, "eclipse") for a, b in summary["gaps"]["eclipse_s"]]
    gaps += [(a, b, "Sun in view") for a, b in summary["gaps"]["sun_in_fov_s"]]
    summary = {
        **evidence_status(
            run, settings.interval_s, settings.outages_s, window, notes, expected_gaps=gaps
        ),
        **summary,
    }
    result = ImageRunResult(scenario, truth, run, summary, record, sim)
    if out is not None:
        t0 = time.perf_counter()
        report.write_time_series(out, tr, run)
        record.write_csv(out / "frames.csv")
        figs = report.plot_errors(out, scenario.name, run, summary["gaps"]["intervals_s"])
        figs.append(report.plot_trajectory(out, {scenario.name: truth}))
        figs.append(plot_frame_stats(out, record))
        if "inertia" in summary:
            f = report.plot_inertia(
                out, scenario.name, run, summary["inertia"], summary["gaps"]["intervals_s"]
            )
            if f:
                figs.append(f)
        if sim is not None:
            figs.append(plot_comparison(out, run, sim.run, summary["gaps"]["intervals_s"]))
        if contact_sheet and record.kept:
            figs.append(write_contact_sheet(out, record, run, model, camera))
        timings["report"] = time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
        report.write_json(out / "summary.json", summary)
        report.write_run_report(out, scenario, summary, figs, _report_sections(summary))
        result.out_dir = out
    else:
        timings["total"] = time.perf_counter() - t_start
        summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
    return result


# ---------------------------------------------------------------------------------------------
def _median_ms(rows, key, status=None):
    v = [r[key] for r in rows if isinstance(r[key], float) and np.isfinite(r[key])]
    if status is not None:
        v = [
            r[key]
            for r in rows
            if r["status"] in status and isinstance(r[key], float) and np.isfinite(r[key])
        ]
    return (float(np.median(v)), float(np.percentile(v, 90)), len(v)) if v else (np.nan,) * 3


def _window_stats(t, e_t, e_r_deg, t_end, window_s):
    m = (t <= t_end) & (t >= t_end - window_s)
    if m.sum() < 2:
        return None
    s = steady_state_stats(t[m], e_t[m], e_r_deg[m], window_s)
    s["window_s"] = [float(t[m][0]), float(t[m][-1])]
    return s


def _summary(
    scenario, truth, tr, run, settings, record, tracker, params, earth, sim, eclipses=True
) -> dict:
    s = {
        "scenario": scenario.name,
        "mode": "images",
        **run.summary(settings.steady_state_window_s),
        "duration_s": float(truth.t_s[-1] - truth.t_s[0]),
        "interval_s": settings.interval_s,
        "lines": "detected",
        "pixel_noise_px": params.track.sigma_px,
        "seed": settings.seed,
        "dynamics": settings.filter.dynamics,
        "attitude_model": attitude_model_label(settings.filter),
        "truth_model": truth_model_label(scenario),
    }
    inertia = inertia_summary(run, scenario.target.spacecraft.inertia, settings.inertia_prior)
    if inertia is not None:
        s["inertia"] = inertia
    rows = [r for r in record.rows if r["mode"] != "acquire"]
    status = {}
    for r in record.rows:
        key = r["status"].split(":")[0] or "none"
        status[key] = status.get(key, 0) + 1
    t_run = np.asarray(run.t_s)
    updates = np.asarray([r["t_s"] for r in rows if r["status"] == "update"])
    # gaps: scenario outages and automatic ones (eclipse, Sun in the FOV) over the run
    skip_t = {r: [] for r in ("eclipse", "sun_in_fov")}
    for r in rows:
        if r["status"] in skip_t:
            skip_t[r["status"]].append(r["t_s"])
    intervals = [tuple(map(float, iv)) for iv in settings.outages_s]
    auto = {}
    for name, ts in skip_t.items():
        mask = np.isin(t_run, np.asarray(ts))
        auto[name] = gap_intervals(t_run, mask)
    all_iv = sorted(intervals + auto["eclipse"] + auto["sun_in_fov"])
    e_r_deg = np.rad2deg(run.e_r)
    img = {
        "earth": earth if isinstance(earth, str) else bool(earth),
        "eclipses": bool(eclipses),
        "detector": params.detect.method,
        "sigma_px": params.track.sigma_px,
        "initialized_at_s": float(tr.t_s[0]),
        "frames": status,
        "updates": int(len(updates)),
        "tracking": {**tracker.counts, "events": record.events},
    }
    tm = {}
    for key in ("render_ms", "detect_ms", "associate_ms", "filter_ms", "init_ms"):
        med, p90, cnt = _median_ms(rows, key)
        tm[key] = {"median": med, "p90": p90, "frames": cnt}
    vis = [
        r["detect_ms"] + r["associate_ms"]
        for r in rows
        if isinstance(r["detect_ms"], float) and isinstance(r["associate_ms"], float)
    ]
    if vis:
        tm["vision_ms"] = {
            "median": float(np.median(vis)),
            "p90": float(np.percentile(vis, 90)),
            "frames": len(vis),
            "note": "detect + associate (everything but rendering and the filter)",
        }
    img["timings"] = tm
    assoc_counts = [r["n_associated"] for r in rows if r["status"] == "update"]
    img["lines_per_update"] = {
        "mean": float(np.mean(assoc_counts)) if assoc_counts else float("nan"),
        "median": float(np.median(assoc_counts)) if assoc_counts else float("nan"),
    }
    s["images"] = img
    s["gaps"] = {
        "outages_s": intervals,
        "eclipse_s": auto["eclipse"],
        "sun_in_fov_s": auto["sun_in_fov"],
        "intervals_s": all_iv,
        "recovery": gap_recovery(t_run, run.e_t, e_r_deg, all_iv) if all_iv else [],
    }
    # steady state over the last window with measurements (the standard window may be a gap)
    w = settings.steady_state_window_s
    last_upd = float(updates.max()) if len(updates) else float(t_run[-1])
    s["tracked_window"] = _window_stats(t_run, run.e_t, e_r_deg, last_upd, w)
    if sim is not None:
        sr = sim.run
        st = np.asarray(sr.t_s)
        ss = {
            **steady_state_stats(st, sr.e_t, np.rad2deg(sr.e_r), w),
            "tracked_window": _window_stats(st, sr.e_t, np.rad2deg(sr.e_r), last_upd, w),
        }
        s["simulated"] = ss
        s["ratio_to_simulated"] = {
            k: s[k]["rms_3d"] / ss[k]["rms_3d"] for k in ("position_error_m", "attitude_error_deg")
        }
        if s["tracked_window"] and ss["tracked_window"]:
            s["ratio_to_simulated_tracked_window"] = {
                k: s["tracked_window"][k]["rms_3d"] / ss["tracked_window"][k]["rms_3d"]
                for k in ("position_error_m", "attitude_error_deg")
            }
    return s


def _pm(mean, std, d):
    return " | ".join(f"{m:+.{d}f} ± {s:.{d}f}" for m, s in zip(mean, std, strict=True))


def _row(label, st):
    if not st:
        return f"| {label} | - | - | - | - | - | - | - | - |"
    pos, att = st["position_error_m"], st["attitude_error_deg"]
    return (
        f"| {label} | {_pm(pos['mean'], pos['std'], 4)} | {pos['rms_3d']:.4f} | "
        f"{_pm(att['mean'], att['std'], 2)} | {att['rms_3d']:.2f} |"
    )


def _report_sections(s: dict) -> list[str]:
    name = s["scenario"]
    hdr = [
        "| run | E_T,C1 [m] | E_T,C2 [m] | E_T,C3 [m] | 3D rms [m] | E_R,C1 [deg] | "
        "E_R,C2 [deg] | E_R,C3 [deg] | 3D rms [deg] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    out = ["## Images in the loop", ""]
    img = s["images"]
    sky = {
        True: "physical Earth and Sun",
        False: "black sky",
        "background": "Earth limb and ground behind the target (clutter stress test)",
    }.get(img["earth"], str(img["earth"]))
    out += [
        f"Rendered images ({sky}{'' if img.get('eclipses', True) else ', target lit in eclipse'}), "
        f"lines detected with `{img['detector']}` and associated with the filter's prediction "
        f"(end-point sigma {img['sigma_px']:g} px); filter initialised from the image at "
        f"t = {img['initialized_at_s']:.0f} s; {img['updates']} updates, "
        f"{img['lines_per_update']['mean']:.1f} lines per update on average.",
        "",
        "### Steady state beside the simulated correspondences and the paper (mean ± std)",
        "",
        f"Last {s['steady_state_window_s']:.0f} s of the run:",
        "",
        *hdr,
        _row("images", s),
        _row("simulated lines", s.get("simulated")),
    ]
    p = PAPER_TABLE4.get(name)
    if p:
        ps = {
            "position_error_m": {
                "mean": p["position_mean"],
                "std": p["position_std"],
                "rms_3d": paper_rms_3d(p["position_mean"], p["position_std"]),
            },
            "attitude_error_deg": {
                "mean": p["attitude_mean"],
                "std": p["attitude_std"],
                "rms_3d": paper_rms_3d(p["attitude_mean"], p["attitude_std"]),
            },
        }
        out.append(_row("paper Table 4", ps))
    tw = s.get("tracked_window")
    if tw:
        a, b = tw["window_s"]
        out += [
            "",
            f"Last {s['steady_state_window_s']:.0f} s with image measurements ({a:.0f}-{b:.0f} s):",
            "",
            *hdr,
            _row("images", tw),
            _row("simulated lines", (s.get("simulated") or {}).get("tracked_window")),
        ]
    if "ratio_to_simulated" in s:
        r = s["ratio_to_simulated"]
        out += [
            "",
            f"- Ratio images / simulated (3D rms, last window): position "
            f"{r['position_error_m']:.2f}, attitude {r['attitude_error_deg']:.2f}.",
        ]
        if "ratio_to_simulated_tracked_window" in s:
            r = s["ratio_to_simulated_tracked_window"]
            out.append(
                f"- Ratio images / simulated (3D rms, tracked window): position "
                f"{r['position_error_m']:.2f}, attitude {r['attitude_error_deg']:.2f}."
            )
    g = s["gaps"]
    out += ["", "### Data gaps (shaded in the plots)", ""]
    out.append(
        f"- Outages (scenario): {g['outages_s'] or 'none'}; eclipse: "
        f"{[(round(a), round(b)) for a, b in g['eclipse_s']] or 'none'}; Sun in the field of "
        f"view: {[(round(a), round(b)) for a, b in g['sun_in_fov_s']] or 'none'}."
    )
    if g["recovery"]:
        out += [
            "",
            "| gap [s] | pos. error at start / max / end [m] | re-converged after [s] | "
            "att. error at start / max / end [deg] | re-converged after [s] |",
            "|---|---|---|---|---|",
        ]
        for r in g["recovery"]:
            pp, aa = r["position_m"], r["attitude_deg"]
            out.append(
                f"| {r['t0_s']:.0f}-{r['t1_s']:.0f} | {pp['at_start']:.4f} / {pp['max']:.4f} / "
                f"{pp['at_end']:.4f} | {pp['reconverged_after_s']:.0f} | "
                f"{aa['at_start']:.2f} / {aa['max']:.2f} / {aa['at_end']:.2f} | "
                f"{aa['reconverged_after_s']:.0f} |"
            )
    tr = img["tracking"]
    out += [
        "",
        "### Tracking",
        "",
        f"- Frames by status: {img['frames']}.",
        f"- Initialisation attempts {tr['init_attempts']} (failed {tr['init_failures']}), "
        f"confirmations {tr['confirmations']}, lost-track events {tr['lost_events']}, "
        f"re-initialisations {tr['reinitializations']}, recovered without re-initialisation "
        f"{tr['recovered_without_init']}, re-acquisitions from the coasted prediction "
        f"{tr.get('reacquisitions', 0)}, confirmed by tracking "
        f"{tr.get('confirmed_by_tracking', 0)}.",
    ]
    for e in tr["events"][:30]:
        extra = ", ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in e.items()
            if k not in ("event", "k", "t_s")
        )
        out.append(f"  - t = {e['t_s']:.0f} s: {e['event']} ({extra})")
    tm = img["timings"]
    out += ["", "### Time per frame (median / p90, ms)", ""]
    out += [
        f"- {k.replace('_ms', '')}: {v['median']:.1f} / {v['p90']:.1f} ({v['frames']} frames)"
        for k, v in tm.items()
    ]
    out += [
        "",
        "`frames.csv` has one row per frame (status, counts, rejections by reason, timings); "
        "`filter_ms` is the time from a frame's measurements to the next frame (update + "
        "propagation).",
    ]
    return out


def plot_frame_stats(out: Path, record: FrameRecorder) -> str:
    import matplotlib.pyplot as plt

    rows = [r for r in record.rows if r["mode"] != "acquire"]
    t = np.array([r["t_s"] for r in rows])
    na = np.array([r["n_associated"] if r["n_associated"] != "" else np.nan for r in rows], float)
    nd = np.array([r["n_detected"] if r["n_detected"] != "" else np.nan for r in rows], float)
    rms = np.array([r["rms_px"] if r["rms_px"] != "" else np.nan for r in rows], float)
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


def write_contact_sheet(out: Path, record: FrameRecorder, run, model, camera, cols: int = 4) -> str:
    """~12 frames with the estimated model (green) and the associated detected lines (yellow)."""
    tiles = []
    t_run = np.asarray(run.t_s)
    for _target, (k_full, image, segs) in sorted(record.kept.items()):
        img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        j = k_full - record.k_offset
        label = f"k={k_full}"
        if 0 <= j < len(t_run):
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
    sheet = np.vstack(rows)
    name = "contact_sheet.png"
    cv2.imwrite(str(out / name), sheet)
    return name


def _pt(p):
    return (int(round(float(p[0]))), int(round(float(p[1]))))


__all__ = [
    "EARTH_VIEWS",
    "FRAME_COLUMNS",
    "SKIP_REASONS",
    "Frame",
    "FrameRecorder",
    "ImageLoopParams",
    "ImageRunResult",
    "ImageTracker",
    "TruthRenderer",
    "acquire",
    "frame_check",
    "gap_intervals",
    "gap_recovery",
    "image_source_factory",
    "run_images",
    "slice_truth",
]
