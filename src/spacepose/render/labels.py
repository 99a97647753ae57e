"""Ground-truth labels and synthetic data sets (PNG + JSON per image, one labels.json index).

SPEED/SPEED+ label convention (checked numerically against the SPEED+ sample labels and images in
../shared/data/speedplus: the Tango keypoints projected with it land on the spacecraft): the
document's `dcm(q)` is

    d00 = 2q0^2-1+2q1^2   d01 = 2(q1q2+q0q3)   d02 = 2(q1q3-q0q2)
    d10 = 2(q1q2-q0q3)    d11 = 2q0^2-1+2q2^2   d12 = 2(q2q3+q0q1)
    d20 = 2(q1q3+q0q2)    d21 = 2(q2q3-q0q1)    d22 = 2q0^2-1+2q3^2

which is the TRANSPOSE of the active Hamilton DCM `rotations.dcm_from_quat(q)`, and a body point
maps as x_c = dcm(q)^T X + r. Hence R_c_t = dcm(q)^T = dcm_from_quat(q): the SPEED quaternion
`q_vbs2tango_true` is numerically our `q_c_t` (scalar first), and `r_Vo2To_vbs_true` is `t_c`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError, as_array
from ..rotations import dcm_from_quat, random_quaternion
from . import RenderResult, RenderSettings, render
from .earth import EARTH_RADIUS_M, EarthView, bluemarble_available
from .scene import make_canvas, unit_vector

SPEED_CONVENTION = (
    "q_c_t: scalar-first Hamilton quaternion with x_c = R_c_t x_t + t_c (docs/conventions.md). "
    "SPEED/SPEED+ fields: q_vbs2tango_true = q_c_t (their dcm(q) is R_c_t^T) and "
    "r_Vo2To_vbs_true = t_c_m (metres, camera axes)."
)


def speed_dcm(q) -> np.ndarray:
    """The SPEED document's dcm(q) (= R_c_t^T for q = q_vbs2tango_true)."""
    q0, q1, q2, q3 = as_array(q, (4,), "q")
    return np.array(
        [
            [2 * q0**2 - 1 + 2 * q1**2, 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
            [2 * (q1 * q2 - q0 * q3), 2 * q0**2 - 1 + 2 * q2**2, 2 * (q2 * q3 + q0 * q1)],
            [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), 2 * q0**2 - 1 + 2 * q3**2],
        ]
    )


def speed_label(q_c_t, t_c) -> dict:
    """{"q_vbs2tango_true", "r_Vo2To_vbs_true"} of a pose (q_c_t, t_c)."""
    q = as_array(q_c_t, (4,), "q_c_t")
    return {
        "q_vbs2tango_true": (q / np.linalg.norm(q)).tolist(),
        "r_Vo2To_vbs_true": as_array(t_c, (3,), "t_c").tolist(),
    }


def pose_from_speed_label(q_vbs2tango, r_vo2to) -> tuple[np.ndarray, np.ndarray]:
    """(q_c_t, t_c) of a SPEED/SPEED+ label."""
    q = as_array(q_vbs2tango, (4,), "q_vbs2tango_true")
    if np.linalg.norm(q) < 1e-9:
        raise InputError(f"q_vbs2tango_true has zero norm: {q_vbs2tango!r}")
    return q / np.linalg.norm(q), as_array(r_vo2to, (3,), "r_Vo2To_vbs_true")


def _check_writable(path: Path) -> None:
    if path.suffix.lower() != ".png":
        raise InputError(f"output image must be a .png file, got {path}")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise InputError(f"cannot write {path}: directory {parent} does not exist")
    if not parent.is_dir():
        raise InputError(f"cannot write {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK):
        raise InputError(f"cannot write {path}: directory {parent} is not writable")
    for p in (path, path.with_suffix(".json")):
        if p.exists() and (p.is_dir() or not os.access(p, os.W_OK)):
            raise InputError(f"cannot write {p}: it exists and is not a writable file")


def _load_mesh(mesh):
    if isinstance(mesh, str | os.PathLike):
        from ..models import load_mesh

        return load_mesh(str(mesh))
    return mesh


def make_label(
    result: RenderResult,
    camera: Camera,
    q_c_t,
    t_c,
    sun_c,
    earth: EarthView | None,
    model: str,
    image_name: str | None = None,
) -> dict:
    """The JSON label of a rendered frame (pose, camera, Sun, Earth, SPEED fields, bbox)."""
    q = as_array(q_c_t, (4,), "q_c_t")
    q = q / np.linalg.norm(q)
    t = as_array(t_c, (3,), "t_c")
    ys, xs = np.nonzero(result.mask)
    bbox = [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())] if len(xs) else None
    lab = {
        "image": image_name,
        "q_c_t": q.tolist(),
        "t_c_m": t.tolist(),
        "camera": camera.to_dict(),
        "sun_c": unit_vector(sun_c, "sun_c").tolist(),
        "earth": earth is not None,
        "model": model,
        **speed_label(q, t),
        "bbox_px": bbox,
        "mask_px": int(result.mask.sum()),
        "backend": result.backend,
    }
    if earth is not None:
        lab["earth_view"] = earth.to_dict()
    return lab


def render_pose_to_files(
    out_png,
    mesh,
    camera: Camera,
    q_c_t,
    t_c,
    sun_c,
    earth: EarthView | None = None,
    settings: RenderSettings = RenderSettings(),
    backend: str = "auto",
    rng=None,
    model: str | None = None,
) -> tuple[RenderResult, dict]:
    """Render one frame and write `out_png` plus its label `out_png` with suffix .json.

    mesh: a Mesh or a model name/path for spacepose.models.load_mesh. The label holds q_c_t,
    t_c_m, camera (Camera.to_dict), sun_c, earth (bool, plus earth_view), model, the SPEED fields
    q_vbs2tango_true / r_Vo2To_vbs_true (see the module docstring), bbox_px and mask_px.
    Raises InputError for an unwritable output path (checked before rendering).
    """
    path = Path(out_png)
    _check_writable(path)
    name = model or (str(mesh) if isinstance(mesh, str) else getattr(mesh, "name", "mesh"))
    mesh = _load_mesh(mesh)
    res = render(mesh, camera, q_c_t, t_c, sun_c, earth, settings, backend, rng)
    lab = make_label(res, camera, q_c_t, t_c, sun_c, earth, name, path.name)
    try:
        ok = cv2.imwrite(str(path), res.image)
        if not ok:
            raise OSError("cv2.imwrite returned False")
        path.with_suffix(".json").write_text(json.dumps(lab, indent=1))
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc}") from exc
    return res, lab


# --------------------------------------------------------------------------------------------
# Random poses and scenes
# --------------------------------------------------------------------------------------------
def sample_pose_in_view(
    mesh,
    camera: Camera,
    range_m: float,
    rng: np.random.Generator,
    margin_px: float = 8.0,
    tries: int = 60,
) -> tuple[np.ndarray, np.ndarray] | None:
    """A uniform random attitude and a position at distance `range_m` (target origin) along a
    random pixel's ray such that every vertex projects inside the image with `margin_px`
    (distortion included). None if no such position was found in `tries`."""
    V = np.asarray(mesh.vertices, float)
    q = random_quaternion(rng)
    R = dcm_from_quat(q)
    Vr = V @ R.T
    for _ in range(tries):
        uv = np.array(
            [[rng.uniform(0, camera.width - 1), rng.uniform(0, camera.height - 1)]], float
        )
        ray = camera.backproject(uv)[0]
        t = ray * range_m
        P = Vr + t
        if np.any(P[:, 2] <= 0.05):
            continue
        if np.all(camera.in_image(camera.project(P), margin=margin_px)):
            return q, t
    return None


def draw_pose_in_view(mesh, camera: Camera, ranges_m, rng, margin_px: float = 8.0):
    """(q_c_t, t_c) of `sample_pose_in_view` at a range uniform in `ranges_m`, redrawn (up to
    200 times) until the whole target fits in the image; InputError if it never does."""
    lo, hi = ranges_m
    for _ in range(200):
        pose = sample_pose_in_view(mesh, camera, rng.uniform(lo, hi), rng, margin_px)
        if pose is not None:
            return pose
    raise InputError(
        f"the target does not fit in the {camera.width}x{camera.height} image at ranges "
        f"{tuple(ranges_m)} m; increase the ranges"
    )


def random_sun(rng: np.random.Generator, p_front: float = 0.8) -> np.ndarray:
    """Uniform random Sun direction; with probability p_front it is flipped to the camera's side
    (sun_c z < 0), so that the side of the target that faces the camera is mostly lit."""
    s = rng.normal(size=3)
    s /= np.linalg.norm(s)
    if rng.random() < p_front and s[2] > 0:
        s[2] = -s[2]
    return s


def earth_behind(
    t_c, sun_c, rng: np.random.Generator, altitude_m: float = 700e3, tries: int = 100
) -> EarthView | None:
    """An EarthView with the servicer at `altitude_m` whose line of sight to the target at t_c
    ends on the Earth disc (the target seen against the Earth), with a random position, roll and
    Earth rotation, and the target not in eclipse; prefers a sunlit Earth under the target.
    None if no such geometry was found (e.g. a Sun direction that eclipses every choice)."""
    t = as_array(t_c, (3,), "t_c")
    los_c = t / np.linalg.norm(t)
    s_c = unit_vector(sun_c, "sun_c")
    r = EARTH_RADIUS_M + altitude_m
    rho = np.arcsin(EARTH_RADIUS_M / r)
    best = None
    for k in range(tries):
        r_hat = rng.normal(size=3)
        r_hat /= np.linalg.norm(r_hat)
        nadir = -r_hat
        # line of sight within the disc, uniform over its solid angle (up to 97 % of the radius)
        cmin = np.cos(0.97 * rho)
        cb = 1.0 - rng.random() * (1.0 - cmin)
        beta = np.arccos(cb)
        a = np.cross(nadir, rng.normal(size=3))
        a /= np.linalg.norm(a)
        los_i = np.cos(beta) * nadir + np.sin(beta) * a
        # R_c_i maps los_i onto los_c, with a random roll about it
        Fi = _frame(los_i)
        Fc = _frame(los_c)
        g = rng.uniform(0, 2 * np.pi)
        Rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1.0]])
        R_c_i = Fc.T @ Rz @ Fi
        view = EarthView(
            r_i=r * r_hat,
            R_c_i=R_c_i,
            gmst_rad=float(rng.uniform(0, 2 * np.pi)),
            cloud_cover=float(rng.uniform(0.25, 0.7)),
            seed=int(rng.integers(0, 4)),
        )
        if view.occults_sun(t, s_c):
            continue
        # ground point under the target: is it sunlit?
        o = view.r_i
        d = R_c_i.T @ los_c
        b = float(o @ d)
        disc = b * b - (o @ o - EARTH_RADIUS_M**2)
        p = o + (-b - np.sqrt(max(disc, 0.0))) * d
        mu0 = float(p @ (R_c_i.T @ s_c)) / EARTH_RADIUS_M
        if mu0 > 0.15:
            return view
        if best is None and k > tries // 2:
            best = view
    return best


def _frame(z) -> np.ndarray:
    """Rows x, y, z of an orthonormal frame whose third axis is z."""
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def make_dataset(
    n: int,
    out_dir,
    camera: Camera,
    mesh_name="tango-speed",
    ranges_m=(3.0, 30.0),
    earth_fraction: float = 0.5,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    settings: RenderSettings = RenderSettings(),
    backend: str = "auto",
    altitude_m: float = 700e3,
    margin_px: float = 8.0,
) -> dict:
    """Render `n` labelled images into `out_dir`: img_00000.png + img_00000.json each and a
    labels.json index ({"convention", "camera", "model", "seed", "images": [label, ...]}).

    Attitudes uniform; ranges uniform in `ranges_m` (a range at which the target cannot fit in
    the image at that attitude is redrawn, so very short ranges are under-represented for a
    target larger than the field of view); positions along the ray of a random pixel with the
    whole target inside the image (`margin_px`); Sun directions uniform, flipped to the camera's
    side 80 % of the time; a fraction `earth_fraction` of the images sees the target against the
    Earth from `altitude_m` (see `earth_behind`). Deterministic for a given seed. `progress(i, n)`
    is called after each image. Returns the index dict.
    """
    if int(n) < 0:
        raise InputError(f"n must be >= 0, got {n}")
    lo, hi = (float(x) for x in ranges_m)
    if not (0 < lo <= hi) or not np.isfinite(hi):
        raise InputError(f"ranges_m must be 0 < min <= max, got {ranges_m}")
    if not 0.0 <= earth_fraction <= 1.0:
        raise InputError(f"earth_fraction must be in [0, 1], got {earth_fraction}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output directory {out}: {exc}") from exc
    if not os.access(out, os.W_OK):
        raise InputError(f"output directory {out} is not writable")
    model = str(mesh_name) if isinstance(mesh_name, str) else getattr(mesh_name, "name", "mesh")
    mesh = _load_mesh(mesh_name)
    make_canvas(camera, settings.distortion_margin_px)  # precompute once
    rng = np.random.default_rng(seed)
    labels = []
    for i in range(int(n)):
        q, t = draw_pose_in_view(mesh, camera, (lo, hi), rng, margin_px)
        sun = random_sun(rng)
        earth = None
        if rng.random() < earth_fraction:
            earth = earth_behind(t, sun, rng, altitude_m)
        name = f"img_{i:05d}.png"
        _, lab = render_pose_to_files(
            out / name,
            mesh,
            camera,
            q,
            t,
            sun,
            earth,
            settings,
            backend,
            rng=np.random.default_rng([seed, i]),
            model=model,
        )
        labels.append(lab)
        if progress is not None:
            progress(i + 1, int(n))
    index = {
        "convention": SPEED_CONVENTION,
        "camera": camera.to_dict(),
        "model": model,
        "seed": seed,
        "earth_texture": "bluemarble" if bluemarble_available() else "procedural",
        "images": labels,
    }
    (out / "labels.json").write_text(json.dumps(index, indent=1))
    return index


def load_labels(path) -> list[dict]:
    """The image labels of a labels.json written by make_dataset (with q_c_t, t_c_m arrays)."""
    data = json.loads(Path(path).read_text())
    out = []
    for lab in data["images"]:
        lab = dict(lab)
        lab["q_c_t"] = np.asarray(lab["q_c_t"], float)
        lab["t_c_m"] = np.asarray(lab["t_c_m"], float)
        out.append(lab)
    return out
