"""A rendered test set that looks more like real images than the clean renderer: the domain gap
of flight and lightbox photographs in a controlled, labelled form.

    from spacepose.render.realism import Realism, make_realistic_dataset
    make_realistic_dataset(200, "data/real_black", load_camera("prisma"), earth_fraction=0.0)

On top of the physically based frame of `render.render` (Sun-lit target with self-shadowing,
Earth behind it, lens distortion), each image draws at random:

- the Sun from anywhere: a Sun behind the target is moved to the camera's side with probability
  `p_front` only, so (1 + p_front) / 2 of the images are front-lit and the rest back-lit or
  grazing (large unlit, shadowed parts; the outline against a dark sky vanishes);
- multi-layer-insulation (MLI) texture on the body: a crinkled, multiplicative pattern of
  wrinkles and specular patches (edges the wireframe does not have, inside the target);
- small parts the wireframe lacks: cables (curved thin lines leaving the body) and bolts
  (small bright or dark dots on it);
- exposure from under- to over-exposed, and CCD blooming: charge above full well spills along
  the columns and glows around saturated areas;
- sensor: Gaussian optical blur, photon and read noise of random strength.

Deterministic for a seed. Labels as `labels.make_dataset` (same JSON, plus a "realism" record of
what was drawn).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError
from . import RenderSettings, render
from .labels import (
    SPEED_CONVENTION,
    _load_mesh,
    draw_pose_in_view,
    earth_behind,
    make_label,
    random_sun,
)
from .scene import SensorModel
from .sensor import apply_sensor

__all__ = ["Realism", "make_realistic_dataset", "realistic_image"]


@dataclass(frozen=True)
class Realism:
    """Ranges the realistic frames are drawn from (uniform unless said otherwise).

    p_front: probability that a Sun behind the target is moved to the camera's side (35 % of
    the images back-lit at 0.3); exposure: multiplies the
    renderer's exposure; psf_sigma_px / read_noise_e: sensor blur and read noise (at the
    752x580 reference diagonal for the blur); mli_strength: amplitude of the MLI texture;
    n_cables / n_bolts: counts of small parts; bloom: fraction of the excess charge that spills
    along the columns (0 = no blooming).
    """

    p_front: float = 0.3
    exposure: tuple[float, float] = (0.45, 1.5)
    psf_sigma_px: tuple[float, float] = (0.4, 1.4)
    read_noise_e: tuple[float, float] = (20.0, 90.0)
    mli_strength: tuple[float, float] = (0.1, 0.45)
    n_cables: tuple[int, int] = (0, 4)
    n_bolts: tuple[int, int] = (0, 12)
    bloom: float = 0.6

    def __post_init__(self):
        if not 0.0 <= self.p_front <= 1.0:
            raise InputError(f"Realism.p_front must be in [0, 1], got {self.p_front}")
        for name in ("exposure", "psf_sigma_px", "read_noise_e", "mli_strength"):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi and np.isfinite(hi)):
                raise InputError(f"Realism.{name} must be 0 <= min <= max, got {(lo, hi)}")


def _smooth_noise(shape, cell_px: float, rng) -> np.ndarray:
    h, w = shape
    gh, gw = max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def _mli_texture(shape, scale: float, strength: float, rng) -> np.ndarray:
    """Multiplicative MLI pattern (mean ~1): ridged wrinkles at two scales plus broad patches."""
    ridges = 1.0 - np.abs(_smooth_noise(shape, 6.0 * scale, rng))
    ridges2 = 1.0 - np.abs(_smooth_noise(shape, 15.0 * scale, rng))
    patches = _smooth_noise(shape, 40.0 * scale, rng)
    tex = 0.45 * ridges**4 + 0.35 * ridges2**3 + 0.2 * patches
    tex = (tex - tex.mean()) / max(float(tex.std()), 1e-6)
    return (1.0 + strength * np.clip(tex, -2.5, 2.5)).astype(np.float32)


def _small_parts(rad: np.ndarray, mask: np.ndarray, scale: float, realism: Realism, rng):
    """Cables and bolts drawn into the radiance (in place)."""
    ys, xs = np.nonzero(mask)
    if len(xs) < 20:
        return {"cables": 0, "bolts": 0}
    level = float(np.percentile(rad[mask], 90)) if mask.any() else 1.0
    level = max(level, 0.05)
    diag = float(np.hypot(xs.max() - xs.min(), ys.max() - ys.min()))
    nc = int(rng.integers(realism.n_cables[0], realism.n_cables[1] + 1))
    nb = int(rng.integers(realism.n_bolts[0], realism.n_bolts[1] + 1))
    sh = 3
    for _ in range(nc):
        k = int(rng.integers(len(xs)))
        p = np.array([xs[k], ys[k]], float)
        ang = rng.uniform(0, 2 * np.pi)
        length = rng.uniform(0.15, 0.5) * diag
        n_seg = 12
        pts = [p.copy()]
        for _ in range(n_seg):
            ang += rng.normal(0.0, 0.25)
            p = p + (length / n_seg) * np.array([np.cos(ang), np.sin(ang)])
            pts.append(p.copy())
        width = max(1, int(round(rng.uniform(1.0, 2.5) * scale)))
        val = float(level * rng.uniform(0.05, 1.2))
        poly = np.rint(np.array(pts) * (1 << sh)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(rad, [poly], False, val, width, cv2.LINE_AA, shift=sh)
    for _ in range(nb):
        k = int(rng.integers(len(xs)))
        r = max(1, int(round(rng.uniform(0.8, 2.5) * scale)))
        val = float(level * (rng.uniform(1.0, 2.0) if rng.random() < 0.5 else rng.uniform(0, 0.2)))
        cv2.circle(rad, (int(xs[k]), int(ys[k])), r, val, -1, cv2.LINE_AA)
    return {"cables": nc, "bolts": nb}


def _bloom(rad_e: np.ndarray, fraction: float, scale: float) -> np.ndarray:
    """CCD blooming of exposure-scaled radiance (1 = full well): the excess charge spills along
    the columns (exponential decay over ~20 px) and glows around saturated areas."""
    excess = np.maximum(rad_e - 1.0, 0.0).astype(np.float32)
    if fraction <= 0 or not excess.any():
        return rad_e
    L = max(3, int(20 * scale))
    k = np.exp(-np.abs(np.arange(-L, L + 1)) / (0.4 * L)).astype(np.float32)
    k /= k.sum()
    spill = cv2.filter2D(excess, -1, k.reshape(-1, 1), borderType=cv2.BORDER_CONSTANT)
    s = 2.0 * scale
    glow = cv2.GaussianBlur(excess, (0, 0), sigmaX=s, sigmaY=s)
    return rad_e + fraction * (3.0 * spill + 0.5 * glow)


def realistic_image(res, camera: Camera, settings: RenderSettings, realism: Realism, rng):
    """(uint8 image, record) of a rendered frame `res` (render.RenderResult) with MLI texture,
    small parts, random exposure with blooming and a random sensor (see the module docstring)."""
    scale = float(np.hypot(camera.width, camera.height)) / float(np.hypot(752.0, 580.0))
    rad = np.array(res.radiance, np.float32)
    alpha = np.asarray(res.alpha, np.float32)
    strength = float(rng.uniform(*realism.mli_strength))
    tex = _mli_texture(rad.shape, scale, strength, rng)
    rad = rad * (1.0 + alpha * (tex - 1.0))
    parts = _small_parts(rad, np.asarray(res.mask, bool), scale, realism, rng)
    exposure = settings.exposure * float(rng.uniform(*realism.exposure))
    rad_e = _bloom(rad * exposure, realism.bloom, scale)
    base = settings.sensor or SensorModel()
    sensor = replace(
        base,
        psf_sigma_px=float(rng.uniform(*realism.psf_sigma_px)) * scale,
        read_noise_e=float(rng.uniform(*realism.read_noise_e)),
    )
    img = apply_sensor(rad_e, 1.0, sensor, rng)
    record = {
        "mli_strength": strength,
        "exposure": exposure,
        "psf_sigma_px": sensor.psf_sigma_px,
        "read_noise_e": sensor.read_noise_e,
        **parts,
    }
    return img, record


def make_realistic_dataset(
    n: int,
    out_dir,
    camera: Camera,
    mesh_name="tango-speed",
    ranges_m=(3.0, 30.0),
    earth_fraction: float = 0.5,
    seed: int = 0,
    realism: Realism = Realism(),
    settings: RenderSettings = RenderSettings(),
    backend: str = "auto",
    progress: Callable[[int, int], None] | None = None,
    margin_px: float = 8.0,
) -> dict:
    """Render `n` realistic labelled images (img_00000.png + .json, labels.json) into `out_dir`
    (poses and Earth as `labels.make_dataset`, Sun and image effects from `realism`)."""
    if int(n) < 0:
        raise InputError(f"n must be >= 0, got {n}")
    if not 0.0 <= earth_fraction <= 1.0:
        raise InputError(f"earth_fraction must be in [0, 1], got {earth_fraction}")
    lo, hi = (float(x) for x in ranges_m)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = str(mesh_name) if isinstance(mesh_name, str) else getattr(mesh_name, "name", "mesh")
    mesh = _load_mesh(mesh_name)
    rng = np.random.default_rng(seed)
    labels = []
    for i in range(int(n)):
        q, t = draw_pose_in_view(mesh, camera, (lo, hi), rng, margin_px)
        sun = random_sun(rng, p_front=realism.p_front)
        earth = earth_behind(t, sun, rng) if rng.random() < earth_fraction else None
        frame_rng = np.random.default_rng([seed, i])
        res = render(mesh, camera, q, t, sun, earth, settings, backend, frame_rng)
        img, record = realistic_image(res, camera, settings, realism, frame_rng)
        name = f"img_{i:05d}.png"
        lab = make_label(res, camera, q, t, sun, earth, model, name)
        lab["realism"] = record
        lab["sun_front"] = bool(np.asarray(sun)[2] < 0)
        if not cv2.imwrite(str(out / name), img):
            raise InputError(f"cannot write {out / name}")
        (out / name).with_suffix(".json").write_text(json.dumps(lab, indent=1))
        labels.append(lab)
        if progress is not None:
            progress(i + 1, int(n))
    index = {
        "convention": SPEED_CONVENTION,
        "camera": camera.to_dict(),
        "model": model,
        "seed": seed,
        "realism": asdict(realism),
        "images": labels,
    }
    (out / "labels.json").write_text(json.dumps(index, indent=1))
    return index
