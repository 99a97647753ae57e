"""Synthetic camera images of the target: Sun-lit spacecraft, Earth background, ground truth.

    from spacepose.render import render, EarthView
    res = render(mesh, camera, q_c_t, t_c, sun_c, earth=EarthView.looking(r_i, -r_i))
    res.image   # (H, W) uint8, what the camera records (sensor noise, blur, distortion)
    res.mask    # (H, W) bool, target silhouette (pixel covered >= 50 %)
    res.depth   # (H, W) float32 camera z of the target (m), inf elsewhere (the Earth too)

Pipeline: the target is rendered by a backend ("gl": moderngl on EGL, "numpy": pure numpy
z-buffer; "auto" tries GL and falls back) on an undistorted pinhole canvas, remapped through the
camera's lens distortion (exact per-pixel inverse map) when it has any; the Earth is ray-traced
for the real (distorted) rays of the output pixels by the same backend (`gl_earth`: a fragment
shader on the GL context; `earth`: numpy); the two are composited with the target's antialiased
coverage (the target always in front), and the sensor model (`sensor.apply_sensor`) turns
radiance into 8 bits.
Frames and pixel conventions: docs/conventions.md; Sun units and materials: `scene`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError, as_array
from . import gl_backend, gl_earth, numpy_backend
from .earth import EARTH_RADIUS_M, EarthView, bluemarble_available, look_rotation, render_earth
from .scene import (
    Lighting,
    Material,
    RenderSettings,
    SensorModel,
    check_pose,
    default_materials,
    make_canvas,
    pose_rotation,
    prepare_mesh,
    unit_vector,
)
from .sensor import apply_sensor

BACKENDS = ("auto", "gl", "numpy")


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered frame (all arrays (H, W) of the camera image).

    image uint8; mask bool target silhouette; depth float32 target depth z (m, inf where no
    target); backend "gl" or "numpy"; radiance float32 scene radiance before the sensor (Sun
    units, without exposure); alpha float32 target coverage in [0, 1]; earth_mask bool pixels
    whose centre ray hits the Earth (None without Earth); timings_s per stage.
    """

    image: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    backend: str
    radiance: np.ndarray
    alpha: np.ndarray
    earth_mask: np.ndarray | None
    timings_s: dict


def gl_available() -> bool:
    """True when the OpenGL (EGL) backend works in this process."""
    return gl_backend.available()


def _pick_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "gl" if gl_backend.available() else "numpy"
    if backend == "gl" and not gl_backend.available():
        raise InputError(
            f"backend='gl' requested but {gl_backend.unavailable_reason()}; "
            "use backend='auto' or 'numpy'"
        )
    return backend


def render(
    mesh,
    camera: Camera,
    q_c_t,
    t_c,
    sun_c,
    earth: EarthView | None = None,
    settings: RenderSettings = RenderSettings(),
    backend: str = "auto",
    rng: np.random.Generator | int | None = None,
) -> RenderResult:
    """Render the target `mesh` (spacepose.models.Mesh or any object with vertices, triangles,
    materials) at pose (q_c_t, t_c) (x_c = R_c_t x_t + t_c, metres) seen by `camera`, lit by the
    Sun from direction `sun_c` (camera frame, normalised here), optionally in front of the Earth.

    rng: seed or Generator of the sensor noise (same seed -> identical image). Raises InputError
    for a pose behind the camera, an empty mesh, a zero or non-finite Sun direction, an unknown
    backend, or backend="gl" where no EGL context can be made.
    """
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a spacepose Camera, got {type(camera).__name__}")
    if not isinstance(settings, RenderSettings):
        raise InputError("settings must be a RenderSettings")
    if earth is not None and not isinstance(earth, EarthView):
        raise InputError(f"earth must be an EarthView or None, got {type(earth).__name__}")
    sun = unit_vector(sun_c, "sun_c")
    R_c_t = pose_rotation(q_c_t)
    t = as_array(t_c, (3,), "t_c")
    names, _ = settings.material_table()
    pm = prepare_mesh(mesh, names)
    check_pose(pm, R_c_t, t)
    which = _pick_backend(backend)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    timings = {}
    t0 = time.perf_counter()
    sun_i = 1.0
    earth_c, fill = None, 0.0
    if earth is not None:
        centre = R_c_t @ pm.centre + t
        if earth.occults_sun(centre, sun):
            sun_i = 0.0
        to_earth = earth.earth_centre_c - centre
        dist = float(np.linalg.norm(to_earth))
        earth_c = to_earth / dist
        lit_fraction = 0.5 * (1.0 - float(earth_c @ sun))
        fill = settings.earth_fill * lit_fraction * min(1.0, (earth.radius_m / dist) ** 2)
    lighting = Lighting(
        sun_c=sun, sun=sun_i, ambient=settings.ambient, earth_c=earth_c, earth_fill=fill
    )
    canvas = make_canvas(camera, settings.distortion_margin_px)
    mod = gl_backend if which == "gl" else numpy_backend
    rad_t, alpha, depth = mod.render_target(pm, canvas, R_c_t, t, lighting, settings)
    t1 = time.perf_counter()
    timings["target"] = t1 - t0
    if canvas.map_x is not None:
        mx, my = canvas.map_x, canvas.map_y
        rad_t = cv2.remap(rad_t, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        alpha = cv2.remap(alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        finite = np.isfinite(depth)
        dz = cv2.remap(np.where(finite, depth, 0.0).astype(np.float32), mx, my, cv2.INTER_NEAREST)
        ok = cv2.remap(finite.astype(np.uint8), mx, my, cv2.INTER_NEAREST) > 0
        depth = np.where(ok, dz, np.inf).astype(np.float32)
    mask = alpha >= 0.5
    t2 = time.perf_counter()
    timings["distortion"] = t2 - t1
    radiance = rad_t
    earth_mask = None
    if earth is not None:
        draw_earth = (
            gl_earth.render_earth if which == "gl" and gl_earth.available() else render_earth
        )
        e_rad, e_cov = draw_earth(earth, camera, sun, settings.earth_resolution)
        radiance = rad_t + (1.0 - alpha) * e_rad
        earth_mask = e_cov >= 0.5
    t3 = time.perf_counter()
    timings["earth"] = t3 - t2
    image = apply_sensor(radiance, settings.exposure, settings.sensor, gen)
    timings["sensor"] = time.perf_counter() - t3
    return RenderResult(
        image=image,
        mask=mask,
        depth=depth,
        backend=which,
        radiance=radiance.astype(np.float32),
        alpha=alpha,
        earth_mask=earth_mask,
        timings_s=timings,
    )


from .labels import make_dataset, render_pose_to_files  # noqa: E402  (labels imports render)

__all__ = [
    "BACKENDS",
    "EARTH_RADIUS_M",
    "EarthView",
    "Lighting",
    "Material",
    "RenderResult",
    "RenderSettings",
    "SensorModel",
    "apply_sensor",
    "bluemarble_available",
    "default_materials",
    "gl_available",
    "look_rotation",
    "make_dataset",
    "render",
    "render_earth",
    "render_pose_to_files",
]
