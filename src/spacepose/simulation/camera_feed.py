"""The camera feed of the image loop: rendered frames of the truth and the frame conditions.

World side (may use the truth): `TruthRenderer.frame(k)` renders the camera image of step k from
the true pose, the true Sun direction (truth.sun_i rotated into the camera, R_c_i = R(q_i_s)^T),
the true illumination of the target (eclipse: no image; penumbra: dimmed) and optionally the
Earth (`EarthView` from truth.r_s_i and R_c_i). A `Frame` also carries the Sun's angle to the
boresight and the illumination, which an onboard scheduler predicts from the servicer's own
orbit, attitude and the Sun ephemeris.

`PrefetchedFeed(renderer, steps)` renders the frames of the given steps ahead, in child
processes, as a camera delivers frames independently of the computer that processes them: the
same frames (same seeds, same backend), while the loop works on the previous ones.

Onboard side (no truth): `frame_condition(frame, checks)` says why a frame cannot be used
(Sun in the field of view, eclipse, blank or saturated image) or None.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import queue
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..orbits import R_EARTH_WGS84, gmst_rad
from ..render import EarthView, RenderSettings, render
from ..rotations import dcm_from_quat

__all__ = [
    "FRAME_REASONS",
    "Frame",
    "FrameChecks",
    "PrefetchedFeed",
    "TruthRenderer",
    "earth_in_view",
    "frame_check",
    "frame_condition",
    "half_fov_diagonal_deg",
]

FRAME_REASONS = ("sun_in_fov", "eclipse", "blank_frame", "saturated_frame")
"""Why a frame cannot be used (`frame_condition`), in the order they are tested."""


@dataclass(frozen=True)
class Frame:
    """What the camera delivers at one step: the image (None when not rendered: eclipse) and
    the conditions an onboard scheduler knows (Sun angle to the boresight (deg), illumination
    of the target in [0, 1], the Sun direction in camera axes `sun_c`: the servicer's Sun
    sensor or ephemeris and its own attitude; `earth_in_view`: whether the Earth's disc
    reaches the field of view, from the servicer's orbit and attitude, None: not known);
    timings_s: {"render": s}."""

    image: np.ndarray | None
    sun_angle_deg: float
    illumination: float
    timings_s: dict = field(default_factory=dict)
    sun_c: np.ndarray | None = None
    earth_in_view: bool | None = None


@dataclass(frozen=True)
class FrameChecks:
    """When a frame is unusable.

    half_fov_deg: half the field-of-view diagonal (`half_fov_diagonal_deg`; None: not known
    yet, `frame_condition` needs it); sun_margin_deg: the
    Sun closer than half_fov + margin to the boresight -> sun_in_fov; blank_bright_dn /
    blank_min_pixels: fewer pixels above bright_dn -> blank_frame; saturated_mean_dn: a mean
    above it -> saturated_frame."""

    half_fov_deg: float | None = 30.0
    sun_margin_deg: float = 5.0
    blank_bright_dn: float = 10.0
    blank_min_pixels: int = 200
    saturated_mean_dn: float = 250.0


def half_fov_diagonal_deg(camera: Camera) -> float:
    """Half the angle of the field-of-view diagonal (deg), from the principal point to the
    farthest image corner."""
    x = max(camera.K[0, 2] + 0.5, camera.width - 0.5 - camera.K[0, 2]) / camera.fx
    y = max(camera.K[1, 2] + 0.5, camera.height - 0.5 - camera.K[1, 2]) / camera.fy
    return math.degrees(math.atan(math.hypot(x, y)))


def earth_in_view(
    r_i, R_c_i, half_fov_deg: float, radius_m: float = R_EARTH_WGS84, margin_deg: float = 2.0
) -> bool:
    """Whether the Earth's disc (radius_m, seen from r_i, ECI, m) comes within margin_deg of a
    field of view of half-diagonal half_fov_deg around the boresight (camera z; x_c = R_c_i
    x_i). The margin covers the atmosphere's glow and the corners' distance to the diagonal."""
    r = np.asarray(r_i, float)
    d = float(np.linalg.norm(r))
    if d <= radius_m:
        return True
    bore = np.asarray(R_c_i, float).T @ np.array([0.0, 0.0, 1.0])
    ang = math.degrees(math.acos(float(np.clip(-bore @ r / d, -1.0, 1.0))))
    return ang < math.degrees(math.asin(radius_m / d)) + half_fov_deg + margin_deg


def frame_check(image: np.ndarray, checks) -> str | None:
    """'saturated_frame', 'blank_frame' or None (the image can be used). `checks`: any object
    with the FrameChecks image fields."""
    if float(image.mean()) > checks.saturated_mean_dn:
        return "saturated_frame"
    if int(np.count_nonzero(image > checks.blank_bright_dn)) < checks.blank_min_pixels:
        return "blank_frame"
    return None


def frame_condition(frame: Frame, checks: FrameChecks) -> str | None:
    """Why `frame` cannot be used (one of FRAME_REASONS) or None."""
    if checks.half_fov_deg is None:
        raise InputError("FrameChecks.half_fov_deg is not set (half_fov_diagonal_deg(camera))")
    if frame.sun_angle_deg < checks.half_fov_deg + checks.sun_margin_deg:
        return "sun_in_fov"
    if frame.image is None:
        return "eclipse"
    return frame_check(frame.image, checks)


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
        self._half_fov_deg = half_fov_diagonal_deg(camera)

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
        gmst = gmst_rad(getattr(tr, "epoch", ""), float(tr.t_s[k]))
        if self.earth == "physical":
            return EarthView(r_i=tr.r_s_i[k], R_c_i=dcm_from_quat(tr.q_i_s[k]).T, gmst_rad=gmst)
        if self.earth == "background":
            r = float(np.linalg.norm(tr.r_s_i[k]))
            half = math.asin(R_EARTH_WGS84 / r)
            a = half - math.radians(self.earth_tilt_deg)
            sp = np.array([sun_c[0], sun_c[1], 0.0])
            sp = sp / np.linalg.norm(sp) if np.linalg.norm(sp) > 1e-9 else np.array([0, -1.0, 0])
            d = math.cos(a) * np.array([0.0, 0.0, 1.0]) - math.sin(a) * sp  # away from the Sun
            return EarthView.from_camera_frame(d * r, gmst_rad=gmst)
        return None

    def earth_in_view(self, k: int) -> bool:
        """Whether the Earth is in the field of view at step k (`earth_in_view`): never on the
        black sky, always for the clutter background."""
        if self.earth is None:
            return False
        if self.earth == "background":
            return True
        tr = self._truth
        return earth_in_view(tr.r_s_i[k], dcm_from_quat(tr.q_i_s[k]).T, self._half_fov_deg)

    def frame(self, k: int) -> Frame:
        """The image of step k (None in eclipse: the target is not lit, nothing to render)."""
        ang, ill = self.conditions(k)
        sun_c = self.sun_c(k)
        if ill <= 0.0:
            return Frame(None, ang, ill, sun_c=sun_c, earth_in_view=self.earth_in_view(k))
        tr = self._truth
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
        timings = {"render": time.perf_counter() - t0}
        return Frame(res.image, ang, ill, timings, sun_c, self.earth_in_view(k))


def prefetch_possible() -> bool:
    """Whether a feed can render ahead here: more than one CPU, and this process may start
    children (a daemonic process, e.g. a Dask worker, may not)."""
    return (os.cpu_count() or 1) > 1 and not multiprocessing.current_process().daemon


def _render_ahead(renderer: TruthRenderer, steps: list[int], out, gl_threads) -> None:
    """Child process of `PrefetchedFeed`: (k, Frame) for each step, in order; (k, exception)
    and stop when a frame fails. gl_threads: llvmpipe's threads (LP_NUM_THREADS), None: its
    default (one per CPU)."""
    if gl_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(int(gl_threads))  # before the child's GL context
    for k in steps:
        try:
            item = (k, renderer.frame(k))
        except Exception as exc:  # handed to the loop, which raises it
            out.put((k, exc))
            return
        out.put(item)


class PrefetchedFeed:
    """`renderer.frame` for the steps `steps` (increasing), rendered ahead in `workers`
    spawned child processes (step i of the list by child i % workers), each at most `depth`
    frames ahead (bounded memory: a 752 x 580 frame is 0.44 MB). gl_threads: each child's
    llvmpipe threads (None: llvmpipe's default, one per CPU; GPUs ignore it).

    Calling it with a step of `steps` returns that step's Frame, identical to
    `renderer.frame(k)`; the steps skipped on the way are dropped. Any other step (or one
    asked again) is rendered here. An exception of a child's render is raised here, at its
    step, and the children stop (the later frames render here); a child that dies raises
    RuntimeError. `wait_s`: time spent waiting for frames. Use as a context manager (or call
    `close`) so that the children stop with the loop."""

    def __init__(
        self,
        renderer: TruthRenderer,
        steps,
        depth: int = 16,
        workers: int = 1,
        gl_threads: int | None = None,
    ):
        self._renderer = renderer
        self._steps = [int(k) for k in steps]
        if any(b <= a for a, b in zip(self._steps, self._steps[1:], strict=False)):
            raise InputError("PrefetchedFeed: steps must be increasing")
        if depth < 1 or workers < 1:
            raise InputError(
                f"PrefetchedFeed: depth and workers must be >= 1, got {depth} and {workers}"
            )
        self._index = {k: i for i, k in enumerate(self._steps)}
        self._pos = 0  # the next position of `steps` to take from the children
        self._stopped = False  # a child stopped at a failed frame
        self.wait_s = 0.0
        ctx = multiprocessing.get_context("spawn")  # no GL context or threads inherited
        self._queues = [ctx.Queue(maxsize=int(depth)) for _ in range(workers)]
        self._procs = [
            ctx.Process(
                target=_render_ahead,
                args=(renderer, self._steps[i::workers], q, gl_threads),
                daemon=True,
            )
            for i, q in enumerate(self._queues)
        ]
        try:
            for p in self._procs:
                p.start()
        except BaseException:  # e.g. a renderer that cannot be pickled: no child left behind
            self.close()
            raise

    @property
    def camera(self) -> Camera:
        return self._renderer.camera

    def _take(self):
        """(k, Frame or exception) of the next position."""
        i = self._pos % len(self._queues)
        q, proc = self._queues[i], self._procs[i]
        t0 = time.perf_counter()
        try:
            while True:
                try:
                    item = q.get(timeout=1.0)
                    self._pos += 1
                    return item
                except queue.Empty:
                    if not proc.is_alive():
                        raise RuntimeError(
                            f"the render process stopped (exit code {proc.exitcode}) before "
                            f"step {self._steps[self._pos]}'s frame"
                        ) from None
        finally:
            self.wait_s += time.perf_counter() - t0

    def __call__(self, k: int) -> Frame:
        k = int(k)
        at = self._index.get(k)
        if self._stopped or at is None or at < self._pos:
            return self._renderer.frame(k)
        while True:
            j, item = self._take()
            if isinstance(item, BaseException):
                self.close()  # the later frames render here
                self._stopped = True
                if j == k:
                    raise item
                return self._renderer.frame(k)
            if j == k:
                return item

    def close(self) -> None:
        """Stop the children (they may be blocked on a full queue)."""
        started = [p for p in self._procs if p.pid is not None]
        for p in started:
            if p.is_alive():
                p.terminate()
        for p in started:
            p.join(timeout=5.0)
        for q in self._queues:
            q.close()
            q.cancel_join_thread()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
