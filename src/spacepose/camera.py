"""Pinhole camera with OpenCV distortion (k1, k2, p1, p2, k3): project, undistort, back-project.

Pixel convention (docs/conventions.md): u right, v down, OpenCV origin. Presets:
- `prisma`: PRISMA Mango close-range camera (Sharma & D'Amico, Results): 752 x 580 px,
  f = 20.187 mm, pixel pitch 8.6 x 8.3 um, principal point at the image centre, no distortion.
- `speedplus`: the SPEED+ dataset camera (Park et al. 2022): 1920 x 1200 px with distortion.

Ideal-pinhole projection and its Jacobians (the one copy the vision code uses), with the pose
perturbation of docs/conventions.md ("Pose perturbations and Jacobians"): a LEFT perturbation in
camera axes, R_c_t <- exp([dw]x) R_c_t, t_c <- t_c + dt, error vector [dt (m), dw (rad)].
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .errors import ConfigError, InputError, as_array
from .rotations import cross
from .validation import check_camera_dict, check_pixel_count

_PRESETS: dict[str, dict] = {
    "prisma": {
        "name": "prisma",
        "width": 752,
        "height": 580,
        "focal_length_m": 20.187e-3,
        "pixel_pitch_m": [8.6e-6, 8.3e-6],
        "dist_opencv_k1_k2_p1_p2_k3": [0.0, 0.0, 0.0, 0.0, 0.0],
    },
    # Copied from the SPEED+ dataset's camera.json (Park, Maertens, Lecuyer, Izzo, D'Amico 2022).
    "speedplus": {
        "name": "speedplus",
        "width": 1920,
        "height": 1200,
        "K": [
            [2988.5795163815555, 0.0, 960.0],
            [0.0, 2988.3401159176124, 600.0],
            [0.0, 0.0, 1.0],
        ],
        "dist_opencv_k1_k2_p1_p2_k3": [
            -0.22383016606510672,
            0.51409797089106379,
            -0.00066499611998340662,
            -0.00021404771667484594,
            -0.13124227429077406,
        ],
        "pixel_pitch_m": 5.86e-6,
    },
}

_I3 = np.eye(3)
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


@dataclass(frozen=True, eq=False)
class Camera:
    """Pinhole camera: intrinsics K (px), OpenCV distortion (k1, k2, p1, p2, k3), image size."""

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    name: str = "camera"

    def __post_init__(self):
        K = as_array(self.K, (3, 3), "camera.K")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0 or K[1, 0] or K[2, 0] or K[2, 1]:
            raise InputError(
                "camera.K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0"
            )
        dist = as_array(self.dist, (5,), "camera.dist")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", check_pixel_count(self.width, "camera.width"))
        object.__setattr__(self, "height", check_pixel_count(self.height, "camera.height"))
        object.__setattr__(self, "K_inv", np.linalg.inv(K))

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_focal_length(
        cls,
        focal_length_m,
        pixel_pitch_m,
        width,
        height,
        principal_point=None,
        dist=None,
        name="camera",
    ) -> Camera:
        """Build K from a focal length and pixel pitch (scalar or (px, py)); principal point at
        the image centre (width/2, height/2) unless given."""
        pitch = np.broadcast_to(np.asarray(pixel_pitch_m, dtype=float), (2,))
        if focal_length_m <= 0 or np.any(pitch <= 0):
            raise InputError("focal_length_m and pixel_pitch_m must be > 0")
        cx, cy = (width / 2.0, height / 2.0) if principal_point is None else principal_point
        K = np.array(
            [[focal_length_m / pitch[0], 0, cx], [0, focal_length_m / pitch[1], cy], [0, 0, 1.0]]
        )
        return cls(
            K=K, width=width, height=height, dist=np.zeros(5) if dist is None else dist, name=name
        )

    @classmethod
    def from_dict(cls, d: dict, source: str = "camera") -> Camera:
        """From a dict with `width`, `height` and either `K` or `focal_length_m` + `pixel_pitch_m`
        (+ optional `principal_point_px`, `dist_opencv_k1_k2_p1_p2_k3` or `dist`)."""
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: camera must be a table/object, got {type(d).__name__}")
        for key in ("width", "height"):
            if key not in d:
                raise ConfigError(f"{source}: camera is missing the field '{key}'")
        try:
            check_camera_dict(d, source)
        except InputError as exc:
            raise ConfigError(str(exc)) from None
        dist = d.get("dist_opencv_k1_k2_p1_p2_k3", d.get("dist", [0.0] * 5))
        name = str(d.get("name", source))
        try:
            if "K" in d:
                return cls(
                    K=np.asarray(d["K"], float),
                    width=d["width"],
                    height=d["height"],
                    dist=np.asarray(dist, float),
                    name=name,
                )
            if "focal_length_m" in d and "pixel_pitch_m" in d:
                return cls.from_focal_length(
                    d["focal_length_m"],
                    d["pixel_pitch_m"],
                    d["width"],
                    d["height"],
                    d.get("principal_point_px"),
                    np.asarray(dist, float),
                    name,
                )
        except (InputError, TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: {exc}") from exc
        raise ConfigError(
            f"{source}: camera is missing the field 'K' (or 'focal_length_m' and 'pixel_pitch_m')"
        )

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "dist_opencv_k1_k2_p1_p2_k3": self.dist.tolist(),
        }

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    # ---- geometry -----------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def image_diagonal_px(self) -> float:
        return float(np.hypot(self.width, self.height))

    def project(self, points_c) -> np.ndarray:
        """Pixel coordinates (N,2) of camera-frame points (N,3) with z > 0 (distortion applied).

        Implements OpenCV's model: x' = x/z, y' = y/z, radial (k1,k2,k3) and tangential (p1,p2).
        """
        p = np.asarray(points_c, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"points must have shape (N, 3), got {p.shape}")
        if np.any(p[:, 2] <= 0):
            raise InputError("cannot project points at or behind the camera (z <= 0)")
        x = p[:, 0] / p[:, 2]
        y = p[:, 1] / p[:, 2]
        if self.has_distortion:
            x, y = self._distort(x, y)
        u = self.K[0, 0] * x + self.K[0, 1] * y + self.K[0, 2]
        v = self.K[1, 1] * y + self.K[1, 2]
        return np.stack([u, v], axis=1)

    def _distort(self, x, y):
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def normalized(self, uv) -> np.ndarray:
        """Undistorted normalised image coordinates (N,2) (x/z, y/z) of pixels (N,2)."""
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise InputError(f"pixels must have shape (N, 2), got {uv.shape}")
        if not self.has_distortion:
            h = np.column_stack([uv, np.ones(len(uv))]) @ self.K_inv.T
            return h[:, :2]
        if len(uv) == 0:
            return np.zeros((0, 2))
        out = cv2.undistortPoints(
            uv.reshape(-1, 1, 2), self.K, self.dist, R=_I3, P=_I3, criteria=_UNDISTORT_CRITERIA
        )
        return out.reshape(-1, 2)

    def undistort_pixels(self, uv) -> np.ndarray:
        """Ideal (distortion-free) pixel coordinates of measured pixels (N,2)."""
        xy = self.normalized(uv)
        return np.column_stack([xy, np.ones(len(xy))]) @ self.K.T[:, :2]

    def backproject(self, uv) -> np.ndarray:
        """Unit rays (N,3) in the camera frame through pixels (N,2) (Eq. 25-26 with distortion)."""
        xy = self.normalized(uv)
        rays = np.column_stack([xy, np.ones(len(xy))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of pixels inside the image (with `margin` px kept free at the border)."""
        uv = np.asarray(uv, dtype=float)
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] <= self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] <= self.height - 0.5 - margin)
        )

    def scaled(self, factor: float) -> Camera:
        """The same camera with the image resampled by `factor` (e.g. 0.5 halves the size)."""
        S = np.diag([factor, factor, 1.0])
        K = S @ self.K
        K[0, 2] = (self.K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * factor - 0.5
        return Camera(
            K=K,
            width=round(self.width * factor),
            height=round(self.height * factor),
            dist=self.dist,
            name=f"{self.name}@{factor:g}",
        )


# ---- ideal pinhole and its Jacobians ------------------------------------------------------------
def _intrinsics(K) -> np.ndarray:
    return K.K if isinstance(K, Camera) else np.asarray(K, dtype=float)


def project_ideal(K, X_c) -> np.ndarray:
    """Ideal-pinhole pixels (..., 2) of camera points X_c (..., 3) (no distortion, no checks: the
    hot loops' projection; depths are floored at 1e-9 m). K: (3,3) intrinsics or a Camera."""
    K = _intrinsics(K)
    fx, sk, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    x, y = X_c[..., 0], X_c[..., 1]
    z = np.maximum(X_c[..., 2], 1e-9)
    out = np.empty(X_c.shape[:-1] + (2,))
    out[..., 0] = fx * x / z
    if sk != 0.0:
        out[..., 0] += sk * y / z
    out[..., 0] += cx
    out[..., 1] = fy * y / z + cy
    return out


def projection_jacobian(K, X_c) -> np.ndarray:
    """d(uv)/d(X_c) (..., 2, 3) of the ideal pinhole u = (fx x + s y)/z + cx, v = fy y/z + cy
    (Hartley & Zisserman 2004, Sec. 6.1) at camera points X_c (..., 3). K: (3,3) or a Camera."""
    K = _intrinsics(K)
    x, y, iz = X_c[..., 0], X_c[..., 1], 1.0 / X_c[..., 2]
    J = np.zeros(X_c.shape[:-1] + (2, 3))
    J[..., 0, 0] = K[0, 0] * iz
    J[..., 0, 1] = K[0, 1] * iz
    J[..., 0, 2] = -(K[0, 0] * x + K[0, 1] * y) * iz * iz
    J[..., 1, 1] = K[1, 1] * iz
    J[..., 1, 2] = -K[1, 1] * y * iz * iz
    return J


def pose_jacobian(X_c, t_c) -> np.ndarray:
    """d(X_c)/d[dt, dw] (..., 3, 6) = [I, -[(X_c - t_c) x]] of camera points X_c = R_c_t X_t + t_c
    (..., 3) under the left camera-axes perturbation R_c_t <- exp([dw]x) R_c_t, t_c <- t_c + dt:
    dX_c = dt + dw x (R_c_t X_t). t_c (3,) is the pose's translation (the lever arm's origin)."""
    X_c = np.asarray(X_c, dtype=float)
    lx, ly, lz = np.moveaxis(X_c - np.asarray(t_c, dtype=float), -1, 0)
    J = np.zeros(X_c.shape[:-1] + (3, 6))
    J[..., 0, 0] = J[..., 1, 1] = J[..., 2, 2] = 1.0
    J[..., 0, 4], J[..., 0, 5] = lz, -ly
    J[..., 1, 3], J[..., 1, 5] = -lz, lx
    J[..., 2, 3], J[..., 2, 4] = ly, -lx
    return J


def line_pose_jacobian(K, X_c, t_c, normals) -> np.ndarray:
    """(N, 6) pose Jacobian d(n^T uv)/d[dt, dw] of the image displacement of camera points X_c
    (N, 3) along image directions `normals` (N, 2): n^T projection_jacobian pose_jacobian, the
    row of a point-to-line residual r = n^T (uv - a) (pose initialisation, dense refinement,
    tracking gates)."""
    g = np.einsum("ki,kij->kj", normals, projection_jacobian(K, X_c))  # n^T d(uv)/dX_c
    # g^T pose_jacobian = [g, -g^T [l x]] = [g, l x g] with the lever arm l = X_c - t_c
    return np.concatenate([g, cross(X_c - t_c, g)], axis=1)


def camera_presets() -> list[str]:
    """Names of the bundled camera presets."""
    return sorted(_PRESETS)


def load_camera(name_or_path) -> Camera:
    """A preset by name (`prisma`, `speedplus`), a JSON file path, or a dict."""
    if isinstance(name_or_path, Camera):
        return name_or_path
    if isinstance(name_or_path, dict):
        return Camera.from_dict(name_or_path)
    key = str(name_or_path)
    if key in _PRESETS:
        return Camera.from_dict(_PRESETS[key], source=key)
    path = Path(key)
    if path.suffix.lower() != ".json" and not path.exists():
        raise ConfigError(f"unknown camera '{key}': use one of {camera_presets()} or a JSON file")
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"camera file not found: {path}") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"camera file {path} is not readable JSON: {exc}") from exc
    return Camera.from_dict(data, source=str(path))
