"""Attitude truth: the servicer's RTN-following commanded attitude and torque-free rigid bodies.

Conventions (docs/conventions.md): scalar-first Hamilton quaternions, ``q_a_b`` maps b-frame
components into a (``x_a = R_a_b x_b``); body rates are inertial angular velocities expressed in
body axes, so ``dq_i_b/dt = 0.5 q_i_b * [0, w_b]``. Relative angular velocity of T with respect
to S in target axes: ``omega_t = w_t - R_t_s w_s`` (``dq_s_t/dt = 0.5 q_s_t * [0, omega_t]``).

- :func:`rtn_following_attitude`: a servicer whose body axes are fixed in its RTN frame
  (camera boresight along a fixed RTN direction). Its inertial angular velocity is the RTN frame
  rate ``w_rtn = [|r| a_N / |h|, 0, |h| / r^2]`` (RTN components; ``a_N`` the out-of-plane
  acceleration, which turns the orbit plane about R).
- :func:`propagate_torque_free`: Euler's rotation equations ``J dw/dt = -w x J w + tau`` (any
  symmetric positive-definite J, body axes) with quaternion kinematics, integrated by scipy's
  DOP853 at rtol = atol = 1e-12 (momentum and energy conserved to ~1e-12 relative over an orbit
  when torque-free). With ``r_i`` the body's position is given and the gravity-gradient torque
  :func:`gravity_gradient_torque` acts (Hughes, Spacecraft Attitude Dynamics, section 8.2).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from spacepose.errors import InputError, as_array
from spacepose.rotations import dcm_from_quat, quat_conj, quat_from_dcm, quat_multiply

__all__ = [
    "angular_momentum_inertial",
    "gravity_gradient_torque",
    "kinetic_energy",
    "make_sign_continuous",
    "propagate_torque_free",
    "relative_attitude",
    "rtn_frame",
    "rtn_following_attitude",
]


def make_sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs of a quaternion time series (N, 4) so consecutive samples have q_k . q_k-1 >= 0
    (same rotations; continuous for interpolation). The first sample keeps q0 >= 0."""
    q = np.array(q, dtype=float)
    if len(q) == 0:
        return q
    if q[0, 0] < 0:
        q[0] = -q[0]
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def rtn_frame(r_i, v_i, a_i=None) -> tuple[np.ndarray, np.ndarray]:
    """RTN frames and rates of a batch of inertial states.

    r_i, v_i (N, 3) [m, m/s]; a_i (N, 3) [m/s^2] the total acceleration (only its component
    along N is used; None neglects the frame's radial rate). Returns ``R_rtn_i`` (N, 3, 3), rows
    R, T, N in inertial axes, and ``w_rtn`` (N, 3), the inertial angular velocity of the RTN
    frame in RTN components ``[|r| a_N / |h|, 0, |h| / r^2]`` [rad/s].
    """
    r = as_array(r_i, (None, 3), "r_i")
    v = as_array(v_i, (len(r), 3), "v_i")
    rn = np.linalg.norm(r, axis=1)
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=1)
    if np.any(hn <= 1e-12 * rn * np.linalg.norm(v, axis=1)):
        raise InputError("r_i and v_i are parallel at some step: RTN frame undefined")
    e_r = r / rn[:, None]
    e_n = h / hn[:, None]
    e_t = np.cross(e_n, e_r)
    R = np.stack([e_r, e_t, e_n], axis=1)
    w = np.zeros_like(r)
    w[:, 2] = hn / rn**2
    if a_i is not None:
        a = as_array(a_i, (len(r), 3), "a_i")
        w[:, 0] = rn * np.einsum("ij,ij->i", a, e_n) / hn
    return R, w


def rtn_following_attitude(r_i, v_i, a_i, R_rtn_s) -> tuple[np.ndarray, np.ndarray]:
    """Attitude of a body whose axes are fixed in RTN (``R_rtn_s`` (3, 3), body -> RTN).

    Returns ``q_i_s`` (N, 4) (sign-continuous) and the inertial body rate ``w_s`` (N, 3)
    [rad/s] in body axes (``R_s_rtn w_rtn``). See :func:`rtn_frame` for the inputs.
    """
    R_rtn_s = as_array(R_rtn_s, (3, 3), "R_rtn_s")
    if not np.allclose(R_rtn_s.T @ R_rtn_s, np.eye(3), atol=1e-10) or np.linalg.det(R_rtn_s) < 0:
        raise InputError("R_rtn_s must be a proper rotation matrix")
    R_rtn_i, w_rtn = rtn_frame(r_i, v_i, a_i)
    R_i_s = np.swapaxes(R_rtn_i, 1, 2) @ R_rtn_s
    q_i_s = make_sign_continuous(quat_from_dcm(R_i_s))
    w_s = w_rtn @ R_rtn_s  # row-wise R_s_rtn w_rtn
    return q_i_s, w_s


def _check_inertia(inertia) -> np.ndarray:
    J = as_array(inertia, (3, 3), "inertia")
    if not np.allclose(J, J.T, rtol=1e-12, atol=0.0):
        raise InputError("inertia must be symmetric")
    if np.linalg.eigvalsh(J)[0] <= 0.0:
        raise InputError("inertia must be positive definite")
    return J


def gravity_gradient_torque(r_b, inertia, mu: float) -> np.ndarray:
    """Gravity-gradient torque (3,) or (N, 3) [N m] on a body at ``r_b`` [m] from the Earth's
    centre, in body axes: ``tau = 3 mu / |r|^5 (r x J r)`` (Hughes 2004, Eq. 8.2.14; first order
    in body size / |r|)."""
    J = _check_inertia(inertia)
    r = np.asarray(r_b, dtype=float)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    return 3.0 * mu / rn**5 * np.cross(r, r @ J.T)


def _position_interpolator(t: np.ndarray, r: np.ndarray):
    """r(t) between samples: a cubic Hermite arc through the neighbouring samples with finite-
    difference slopes (the torque is first order in r, so mm-level accuracy is ample)."""
    v = np.gradient(r, t, axis=0)

    def position(t_):
        k = min(max(int(np.searchsorted(t, t_)) - 1, 0), len(t) - 2)
        h = t[k + 1] - t[k]
        s = (t_ - t[k]) / h
        h00, h10 = (1 + 2 * s) * (1 - s) ** 2, s * (1 - s) ** 2
        h01, h11 = s * s * (3 - 2 * s), s * s * (s - 1)
        return h00 * r[k] + h10 * h * v[k] + h01 * r[k + 1] + h11 * h * v[k + 1]

    return position


def propagate_torque_free(
    q0_i_b,
    w0_b,
    inertia,
    t_s,
    *,
    rtol: float = 1e-12,
    atol: float = 1e-12,
    r_i=None,
    mu: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid-body attitude at the times ``t_s`` (N,) [s] (t_s[0] is the initial time).

    q0_i_b (4,) initial attitude (normalised here), w0_b (3,) [rad/s] inertial rate in body axes,
    inertia (3, 3) [kg m^2] in body axes. Integrates ``J dw/dt = -w x J w + tau`` and
    ``dq/dt = 0.5 q * [0, w]`` with DOP853 (scipy), output at ``t_s`` from its dense output.
    ``tau = 0`` (torque-free) unless ``r_i`` (N, 3) [m], the body's inertial position at
    ``t_s``, and ``mu`` [m^3/s^2] are given: then the gravity-gradient torque acts, with the
    position interpolated by a cubic spline between the samples.
    Returns ``q_i_b`` (N, 4), unit, sign-continuous, and ``w_b`` (N, 3) [rad/s].
    """
    q0 = as_array(q0_i_b, (4,), "q0_i_b")
    nq = np.linalg.norm(q0)
    if nq < 1e-12:
        raise InputError("q0_i_b has zero norm")
    w0 = as_array(w0_b, (3,), "w0_b")
    J = _check_inertia(inertia)
    t = as_array(t_s, (None,), "t_s")
    if len(t) < 1 or np.any(np.diff(t) <= 0.0):
        raise InputError("t_s must be a non-empty, strictly increasing array of times")
    if len(t) == 1:
        return (q0 / nq)[None, :], w0[None, :]
    J_inv = np.linalg.inv(J)
    position = None
    if r_i is not None:
        if mu is None or not np.isfinite(mu) or mu <= 0:
            raise InputError("the gravity-gradient torque needs mu > 0")
        position = _position_interpolator(t, as_array(r_i, (len(t), 3), "r_i"))
        k_gg = 3.0 * float(mu)

    def rhs(t_, y):
        q0_, q1, q2, q3, wx, wy, wz = y
        hx, hy, hz = J @ y[4:]
        # w x J w written out (np.cross is slow on 3-vectors)
        g = np.array([wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx])
        if position is not None:
            # tau = 3 mu / r^5 (r_b x J r_b), r_b = R_b_i r_i = q* r q; g holds w x J w - tau
            rx, ry, rz = position(t_)
            # v' = v + 2 q0 (v x u) + 2 u x (v x u) with u = -q_vec (conjugate rotation)
            cx, cy, cz = ry * q3 - rz * q2, rz * q1 - rx * q3, rx * q2 - ry * q1  # r x (-u)
            bx = rx + 2.0 * (q0_ * cx + (-q2 * cz + q3 * cy))
            by = ry + 2.0 * (q0_ * cy + (-q3 * cx + q1 * cz))
            bz = rz + 2.0 * (q0_ * cz + (-q1 * cy + q2 * cx))
            r_b = np.array([bx, by, bz])
            jx, jy, jz = J @ r_b
            k = k_gg / (bx * bx + by * by + bz * bz) ** 2.5
            g = g - k * np.array([by * jz - bz * jy, bz * jx - bx * jz, bx * jy - by * jx])
        dw = J_inv @ g
        # 0.5 q * [0, w] (Hamilton, scalar first), then J dw/dt = -w x J w
        return np.array(
            [
                0.5 * (-q1 * wx - q2 * wy - q3 * wz),
                0.5 * (q0_ * wx + q2 * wz - q3 * wy),
                0.5 * (q0_ * wy - q1 * wz + q3 * wx),
                0.5 * (q0_ * wz + q1 * wy - q2 * wx),
                -dw[0],
                -dw[1],
                -dw[2],
            ]
        )

    sol = solve_ivp(
        rhs,
        (t[0], t[-1]),
        np.concatenate([q0 / nq, w0]),
        method="DOP853",
        t_eval=t,
        rtol=rtol,
        atol=atol,
    )
    if not sol.success:  # pragma: no cover - smooth ODE
        raise InputError(f"torque-free attitude integration failed: {sol.message}")
    q = sol.y[:4].T
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return make_sign_continuous(q), np.ascontiguousarray(sol.y[4:].T)


def relative_attitude(q_i_s, w_s, q_i_t, w_t) -> tuple[np.ndarray, np.ndarray]:
    """``q_s_t = conj(q_i_s) q_i_t`` (N, 4) (sign-continuous) and the relative angular velocity
    of T with respect to S in target axes ``omega_t = w_t - R_t_s w_s`` (N, 3) [rad/s]."""
    q_s_t = make_sign_continuous(quat_multiply(quat_conj(q_i_s), q_i_t))
    R_s_t = dcm_from_quat(q_s_t)
    omega_t = np.asarray(w_t, float) - np.einsum("nji,nj->ni", R_s_t, np.asarray(w_s, float))
    return q_s_t, omega_t


def angular_momentum_inertial(q_i_b, w_b, inertia) -> np.ndarray:
    """Angular momentum ``R_i_b J w_b`` (N, 3) [kg m^2/s] in inertial axes."""
    J = _check_inertia(inertia)
    return np.einsum("nij,nj->ni", dcm_from_quat(q_i_b), np.asarray(w_b, float) @ J.T)


def kinetic_energy(w_b, inertia) -> np.ndarray:
    """Rotational kinetic energy ``0.5 w^T J w`` (N,) [J]."""
    J = _check_inertia(inertia)
    w = np.asarray(w_b, float)
    return 0.5 * np.einsum("ni,ij,nj->n", w, J, w)
