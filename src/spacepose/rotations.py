"""Rotations: scalar-first Hamilton quaternions, DCMs, rotation vectors, MRPs, Euler-angle errors.

Conventions (docs/conventions.md): `q_a_b` maps b-frame components into the a frame,
`x_a = q_a_b * x_b * conj(q_a_b) = R_a_b x_b`, and `q_a_c = q_a_b * q_b_c`.
All functions accept a single quaternion `(4,)` or a batch `(N, 4)` where noted.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError, as_array

_EPS_NORM = 1e-12


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v x] of a 3-vector: skew(a) @ b == cross(a, b)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays (a faster np.cross for small batches)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _quat(q, name: str = "quaternion") -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,) or q.ndim > 2:
        raise InputError(f"{name} must have shape (4,) or (N, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"{name} contains non-finite values")
    return q


def quat_normalize(q, name: str = "quaternion") -> np.ndarray:
    """Unit quaternion(s) q/|q|; InputError for a zero-norm or non-finite quaternion."""
    q = _quat(q, name)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < _EPS_NORM):
        raise InputError(f"{name} has zero norm and cannot be normalised")
    return q / n


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product p * q (scalar first); broadcasts over leading batch axes."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    p0, p1, p2, p3 = np.moveaxis(p, -1, 0)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
            p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
            p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
            p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
        ],
        axis=-1,
    )


def quat_conj(q) -> np.ndarray:
    """Conjugate = inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


quat_inverse = quat_conj


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vector(s) v (…,3) by q: returns R(q) v."""
    return np.einsum("...ij,...j->...i", dcm_from_quat(q), v)


def dcm_from_quat(q) -> np.ndarray:
    """R_a_b from q_a_b (unit, scalar first), shape (3,3) or (N,3,3).

    R = (q0^2 - |v|^2) I + 2 v v^T + 2 q0 [v x]  (Shuster 1993, active Hamilton form).
    """
    q = np.asarray(q, dtype=float)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    R[..., 0, 1] = 2 * (q1 * q2 - q0 * q3)
    R[..., 0, 2] = 2 * (q1 * q3 + q0 * q2)
    R[..., 1, 0] = 2 * (q1 * q2 + q0 * q3)
    R[..., 1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    R[..., 1, 2] = 2 * (q2 * q3 - q0 * q1)
    R[..., 2, 0] = 2 * (q1 * q3 - q0 * q2)
    R[..., 2, 1] = 2 * (q2 * q3 + q0 * q1)
    R[..., 2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    return R


def quat_from_dcm(R) -> np.ndarray:
    """q_a_b from R_a_b (Shepperd's method, numerically stable), q0 >= 0."""
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise InputError(f"DCM must have shape (3,3) or (N,3,3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError("DCM contains non-finite values")
    batch = R.reshape(-1, 3, 3)
    tr = np.trace(batch, axis1=1, axis2=2)
    diag = np.stack([tr, batch[:, 0, 0], batch[:, 1, 1], batch[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    q = np.empty((batch.shape[0], 4))
    for case in range(4):
        m = k == case
        if not np.any(m):
            continue
        r = batch[m]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack(
                [
                    0.25 * s,
                    (r[:, 2, 1] - r[:, 1, 2]) / s,
                    (r[:, 0, 2] - r[:, 2, 0]) / s,
                    (r[:, 1, 0] - r[:, 0, 1]) / s,
                ],
                axis=1,
            )
        elif case == 1:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])
            q[m] = np.stack(
                [
                    (r[:, 2, 1] - r[:, 1, 2]) / s,
                    0.25 * s,
                    (r[:, 0, 1] + r[:, 1, 0]) / s,
                    (r[:, 0, 2] + r[:, 2, 0]) / s,
                ],
                axis=1,
            )
        elif case == 2:
            s = 2.0 * np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2])
            q[m] = np.stack(
                [
                    (r[:, 0, 2] - r[:, 2, 0]) / s,
                    (r[:, 0, 1] + r[:, 1, 0]) / s,
                    0.25 * s,
                    (r[:, 1, 2] + r[:, 2, 1]) / s,
                ],
                axis=1,
            )
        else:
            s = 2.0 * np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1])
            q[m] = np.stack(
                [
                    (r[:, 1, 0] - r[:, 0, 1]) / s,
                    (r[:, 0, 2] + r[:, 2, 0]) / s,
                    (r[:, 1, 2] + r[:, 2, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(R.shape[:-2] + (4,))


def quat_from_rotvec(phi) -> np.ndarray:
    """Quaternion of the rotation vector phi (axis * angle, rad); (3,) or (N,3)."""
    phi = np.asarray(phi, dtype=float)
    ang = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * ang
    # sin(x/2)/x with its series near 0
    k = np.where(ang > 1e-8, np.sin(half) / np.where(ang > 1e-8, ang, 1.0), 0.5 - ang**2 / 48.0)
    return np.concatenate([np.cos(half), k * phi], axis=-1)


def rotvec_from_quat(q) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of q."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-12, ang / np.where(s > 1e-12, s, 1.0), 2.0 / np.maximum(q[..., :1], 1e-300))
    return k * v


def right_jacobian_inv(phi) -> np.ndarray:
    """Inverse right Jacobian of SO(3) at the rotation vector phi (3,): log(exp(phi) exp(d)) =
    phi + J_r^-1(phi) d + O(d^2) (Sola, Deray & Atchuthan 2018, Eq. 144):
    J_r^-1 = I + [phi x]/2 + (1/theta^2 - (1 + cos theta)/(2 theta sin theta)) [phi x]^2."""
    phi = np.asarray(phi, dtype=float)
    th = float(np.linalg.norm(phi))
    S = skew(phi)
    if th < 1e-6:
        c = 1.0 / 12.0 + th**2 / 720.0
    else:
        c = 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * S + c * (S @ S)


def rot_exp(w) -> np.ndarray:
    """Exponential map of so(3): R = exp([w x]) (3,3), or (..., 3, 3) for rotation vectors w
    (..., 3) (rad). Rodrigues' formula R = I + A [w x] + B [w x]^2 = cos(a) I + A [w x] + B w w^T
    with a = |w|, A = sin(a)/a, B = (1 - cos(a))/a^2 = 2 sin^2(a/2)/a^2 (cancellation-free,
    exact at 0 through np.sinc; Shuster 1993, "A survey of attitude representations")."""
    w = np.asarray(w, dtype=float)
    a2 = np.sum(w * w, axis=-1)
    a = np.sqrt(a2)
    A = np.sinc(a / np.pi)
    B = 0.5 * np.sinc(a / (2.0 * np.pi)) ** 2
    Aw = A[..., None] * w
    R = B[..., None, None] * (w[..., :, None] * w[..., None, :])
    c = 1.0 - B * a2  # cos(a)
    x, y, z = Aw[..., 0], Aw[..., 1], Aw[..., 2]
    R[..., 0, 0] += c
    R[..., 1, 1] += c
    R[..., 2, 2] += c
    R[..., 0, 1] -= z
    R[..., 1, 0] += z
    R[..., 0, 2] += y
    R[..., 2, 0] -= y
    R[..., 1, 2] -= x
    R[..., 2, 1] += x
    return R


def rot_log(R) -> np.ndarray:
    """Logarithm map of SO(3): the rotation vector w (..., 3), |w| in [0, pi], with
    exp([w x]) = R (..., 3, 3); through Shepperd's quaternion (`quat_from_dcm`), robust near 0
    and near pi, where the trace formula w = a / (2 sin a) vee(R - R^T) loses its precision."""
    return rotvec_from_quat(quat_from_dcm(R))


def rotation_angle(q) -> np.ndarray:
    """Rotation angle in [0, pi] of q (rad)."""
    q = np.asarray(q, dtype=float)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def mrp_from_quat(q) -> np.ndarray:
    """Error vector a_p = 4 q_vec / (1 + q0) (Tweddle & Saenz-Otero 2015; paper Eq. 11).

    The sign of q is chosen with q0 >= 0 so that |a_p| <= 4 and a_p ~ rotation vector (rad).
    """
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    return 4.0 * q[..., 1:] / (1.0 + q[..., :1])


def quat_from_mrp(a) -> np.ndarray:
    """Inverse of `mrp_from_quat`: dq = [(16 - |a|^2), 8 a] / (16 + |a|^2)."""
    a = np.asarray(a, dtype=float)
    n2 = np.sum(a * a, axis=-1, keepdims=True)
    return np.concatenate([(16.0 - n2), 8.0 * a], axis=-1) / (16.0 + n2)


def quat_integrate(q, omega, dt: float) -> np.ndarray:
    """Propagate q_a_b at constant rate omega (b axes): q(t+dt) = q * exp(omega dt / 2)."""
    return quat_multiply(q, quat_from_rotvec(np.asarray(omega, dtype=float) * dt))


def euler_xyz_from_dcm(R) -> np.ndarray:
    """Angles (alpha, beta, gamma) with R = R3(gamma) R2(beta) R1(alpha), rotations about the
    fixed axes 1, 2, 3 (active, extrinsic x-y-z). Shape (3,) or (N,3)."""
    R = np.asarray(R, dtype=float)
    alpha = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    beta = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    gamma = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([alpha, beta, gamma], axis=-1)


def attitude_error_euler(q_est, q_true) -> np.ndarray:
    """Paper's E_R (Eq. 31-32): Euler angles (rad) of R_diff = R_est R_true^T about C1, C2, C3."""
    R_diff = dcm_from_quat(q_est) @ np.swapaxes(dcm_from_quat(q_true), -1, -2)
    return euler_xyz_from_dcm(R_diff)


def random_quaternion(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Uniformly distributed unit quaternion(s) (Shoemake 1992), q0 >= 0."""
    shape = (4,) if n is None else (n, 4)
    q = rng.normal(size=shape)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def check_unit_quaternion(q, name: str = "quaternion", tol: float = 1e-6) -> np.ndarray:
    """Return q as a (4,) array after checking it is finite and of unit norm (within tol)."""
    q = as_array(q, (4,), name)
    n = np.linalg.norm(q)
    if abs(n - 1.0) > tol:
        raise InputError(f"{name} must have unit norm, got |q| = {n:.6g}")
    return q
