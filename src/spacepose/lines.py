"""Image lines as measurements: measured line normals (Sharma & D'Amico Eq. 25-27) and noise.

Measured normal from image end-points: n = (m1 x m2)/|m1 x m2| with m = K^-1 [u, v, 1] after
undistortion (Eq. 25-27). Its covariance from end-point pixel noise is rank 2 (n is a unit vector);
`line_normals_from_pixels` returns its two principal directions and variances so that the filter
updates with decorrelated scalars.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from .camera import Camera
from .errors import InputError
from .rotations import cross


@dataclass(frozen=True)
class LineMeasurements:
    """K associated line measurements at one time.

    model_p1_t, model_p2_t: (K,3) model segment end-points in the target frame (m).
    normals_c: (K,3) measured unit normals in the camera frame.
    basis_c: (K,2,3) principal directions of each normal's noise (orthogonal to the normal).
    variances: (K,2) noise variances along basis_c.
    length_px: (K,) detected segment length in the image (px).
    edge_index: (K,) model edge indices (-1 if unknown).
    """

    model_p1_t: np.ndarray
    model_p2_t: np.ndarray
    normals_c: np.ndarray
    basis_c: np.ndarray
    variances: np.ndarray
    length_px: np.ndarray
    edge_index: np.ndarray

    def __len__(self) -> int:
        return len(self.normals_c)

    def subset(self, keep) -> LineMeasurements:
        """The measurements selected by `keep` (a (K,) mask or index array)."""
        return replace(self, **{f.name: getattr(self, f.name)[keep] for f in fields(self)})


def line_normals_from_pixels(
    uv1, uv2, camera: Camera, sigma_px: float, model_p1_t=None, model_p2_t=None, edge_index=None
) -> LineMeasurements:
    """Measured normals (Eq. 27) and their rank-2 noise from image end-points (N,2) in pixels.

    End-point noise is isotropic Gaussian of `sigma_px`; its effect is propagated with
    dm/duv = K^-1[:, :2] (distortion Jacobian neglected: it is close to identity near the
    centre and the filter only needs the noise geometry).
    """
    uv1 = np.asarray(uv1, dtype=float).reshape(-1, 2)
    uv2 = np.asarray(uv2, dtype=float).reshape(-1, 2)
    if uv1.shape != uv2.shape:
        raise InputError("uv1 and uv2 must have the same shape (K, 2)")
    if not (np.all(np.isfinite(uv1)) and np.all(np.isfinite(uv2))):
        raise InputError("line end-points contain non-finite values")
    if not np.isfinite(sigma_px) or sigma_px <= 0:
        raise InputError(f"pixel noise sigma must be > 0, got {sigma_px}")
    k = len(uv1)
    m1 = np.column_stack([camera.normalized(uv1), np.ones(k)])
    m2 = np.column_stack([camera.normalized(uv2), np.ones(k)])
    n, dn_dm1, dn_dm2, cn = cross_normal(m1, m2)
    length = np.linalg.norm(uv2 - uv1, axis=1)
    ok = cn > 1e-12
    # dm/duv = Kinv[:, :2]
    Kinv2 = camera.K_inv[:, :2]
    J1 = dn_dm1 @ Kinv2
    J2 = dn_dm2 @ Kinv2
    R = sigma_px**2 * (J1 @ np.swapaxes(J1, 1, 2) + J2 @ np.swapaxes(J2, 1, 2))
    w, V = np.linalg.eigh(R)
    basis = np.swapaxes(V[:, :, 1:], 1, 2)  # the two non-null directions (largest eigenvalues)
    var = np.where(ok[:, None], np.maximum(w[:, 1:], 1e-30), np.inf)
    z = np.zeros((k, 3))
    return LineMeasurements(
        model_p1_t=z if model_p1_t is None else np.asarray(model_p1_t, float).reshape(-1, 3),
        model_p2_t=z if model_p2_t is None else np.asarray(model_p2_t, float).reshape(-1, 3),
        normals_c=n,
        basis_c=basis,
        variances=var,
        length_px=length,
        edge_index=np.full(k, -1) if edge_index is None else np.asarray(edge_index, int),
    )


def cross_normal(a: np.ndarray, b: np.ndarray, tiny: float = 1e-12):
    """Unit normal n = c/|c| of c = a x b for rows a, b (K,3), its Jacobians dn/da, dn/db
    (K,3,3) and |c| (K,): with Pi = (I - n n^T)/|c|, dn/da = -Pi [b x], dn/db = Pi [a x]
    (Sharma & D'Amico Eq. 28-29). Rows with |c| <= tiny get n = 0 and Pi = I."""
    c = cross(a, b)
    cn = np.linalg.norm(c, axis=1)
    ok = cn > tiny
    safe = np.where(ok, cn, 1.0)
    n = np.where(ok[:, None], c / safe[:, None], 0.0)
    Pi = (np.eye(3)[None] - n[:, :, None] * n[:, None, :]) / safe[:, None, None]
    return n, -Pi @ _skew_batch(b), Pi @ _skew_batch(a), cn


def _skew_batch(v: np.ndarray) -> np.ndarray:
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S
