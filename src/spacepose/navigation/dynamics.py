"""Time update of the filter: ROE and attitude state transition and discrete process noise.

Error state (12,): [a_ref * dROE (m), a_p (rad), d_omega (rad/s)] with a body-frame attitude error
(q_true = q_ref * dq(a_p)). Reference quaternion propagated with the estimated, constant omega.

Attitude error dynamics (derived, see docs/navigation.md; the paper's Eq. 16 as printed has a wrong
sign and a 1/2 factor that belongs to a fixed-reference variant):
    d/dt [a_p; dw] = F [a_p; dw],  F = [[-[w x], I], [0, 0]],
    Phi_att = expm(F tau),  Q_att = int_0^tau expm(F s) G q G^T expm(F s)^T ds  (G = [0; I])
in closed form (Rodrigues) plus Gauss-Legendre quadrature (`attitude_stm_and_noise`).

Beyond the paper, `attitude_dynamics = "euler"`: the target's inertial rate follows Euler's
torque-free equations I dw/dt = -w x I w (principal axes) instead of staying constant, and
F22 = J(w) = I^-1 ([I w x] - [w x] I) (`propagate_attitude_euler`); optionally with the
gravity-gradient torque 3 mu / r^3 r x I r, which adds F21 = d(dw/dt)/da_p.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from ..orbits import KeplerianElements, roe_to_rtn_matrix, stm_j2, stm_keplerian
from ..rotations import dcm_from_quat, quat_integrate, quat_multiply, skew


def _rodrigues_terms(w2: float, s: np.ndarray):
    """Coefficients (c1, c2, c3) with exp(-W s) = I - c1 W + c2 W^2 and
    int_0^s exp(-W u) du = s I - c2 W + c3 W^2 for W = [w x], |w|^2 = w2 (series near 0)."""
    if w2 * np.max(s) ** 2 < 1e-6:
        c1 = s - w2 * s**3 / 6.0
        c2 = s**2 / 2.0 - w2 * s**4 / 24.0
        c3 = s**3 / 6.0 - w2 * s**5 / 120.0
    else:
        wn = np.sqrt(w2)
        th = wn * s
        c1 = np.sin(th) / wn
        c2 = (1.0 - np.cos(th)) / w2
        c3 = (s - np.sin(th) / wn) / w2
    return c1, c2, c3


def attitude_stm_and_noise(omega: np.ndarray, dt: float, alpha_psd: float):
    """(Phi_att (6,6), Q_att (6,6)) for a constant rate `omega` (rad/s, body axes) over `dt` s and
    white angular acceleration of power spectral density `alpha_psd` (rad^2/s^3).

    Closed form (Rodrigues): Phi11 = exp(-[w x] dt), Phi12 = int_0^dt exp(-[w x] s) ds,
    Phi22 = I. Q = q int_0^dt [Phi12(s); I][Phi12(s); I]^T ds by Gauss-Legendre quadrature of the
    closed-form Phi12(s) (exact to round-off for |w| dt up to several rad; equal to Van Loan's
    expm form, tested against quadrature). No matrix exponential: the 12x12 expm was the hot
    spot of the filter and suffered badly from multi-threaded BLAS.
    """
    w = np.asarray(omega, dtype=float)
    W = skew(w)
    W2 = W @ W
    w2 = float(w @ w)
    c1, c2, c3 = _rodrigues_terms(w2, np.array([dt]))
    eye = np.eye(3)
    Phi = np.zeros((6, 6))
    Phi[:3, :3] = eye - c1[0] * W + c2[0] * W2
    Phi[:3, 3:] = dt * eye - c2[0] * W + c3[0] * W2
    Phi[3:, 3:] = eye
    n_nodes = 8 + 2 * int(np.ceil(np.sqrt(w2) * dt))
    x, wq = _gauss_legendre(n_nodes)
    s = 0.5 * dt * (x + 1.0)
    _, d2, d3 = _rodrigues_terms(w2, s)
    Phi12 = s[:, None, None] * eye - d2[:, None, None] * W + d3[:, None, None] * W2
    wts = 0.5 * dt * wq
    Q = np.zeros((6, 6))
    Q[:3, :3] = alpha_psd * np.einsum("n,nij,nkj->ik", wts, Phi12, Phi12)
    Q[:3, 3:] = alpha_psd * np.einsum("n,nij->ij", wts, Phi12)
    Q[3:, :3] = Q[:3, 3:].T
    Q[3:, 3:] = alpha_psd * dt * eye
    return Phi, 0.5 * (Q + Q.T)


_GL_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _gauss_legendre(n: int):
    if n not in _GL_CACHE:
        _GL_CACHE[n] = np.polynomial.legendre.leggauss(n)
    return _GL_CACHE[n]


def roe_stm(chief: KeplerianElements, dt: float, dynamics: str) -> np.ndarray:
    """ROE state transition (6,6): Keplerian (paper Eq. 7) or J2 (Koenig et al. 2017)."""
    if dynamics == "keplerian":
        return stm_keplerian(chief, dt)
    if dynamics == "j2":
        return stm_j2(chief, dt)
    raise ValueError(f"unknown dynamics {dynamics!r}")


def impulse_map(chief: KeplerianElements, M: np.ndarray | None = None) -> np.ndarray:
    """Gamma (6,3): dROE (dimensionless) per unit RTN velocity increment (m/s), from the exact
    first-order ROE<->RTN map: dROE = M^-1 [0; dv] (M may be given when already computed)."""
    M = roe_to_rtn_matrix(chief) if M is None else M
    return np.linalg.solve(M, np.vstack([np.zeros((3, 3)), np.eye(3)]))


def impulse_maps(chief: KeplerianElements, dt: float, a_ref: float, M=None):
    """(Gamma(t), Gamma(t + dt)) scaled by a_ref (6, 3): the impulse map at both ends of a step
    (the chief propagated by dt for the second), shared by `translational_noise` and
    `mekf.empirical_accel_map`. `M`: the ROE map at t if known."""
    G0 = a_ref * impulse_map(chief, M)
    return G0, (a_ref * impulse_map(chief.propagate(dt)) if dt else G0)


def translational_noise(
    chief: KeplerianElements,
    Phi_roe: np.ndarray,
    dt: float,
    accel_psd: float,
    a_ref: float,
    M: np.ndarray | None = None,
    G01=None,
) -> np.ndarray:
    """Discrete process noise (6,6) of a_ref*dROE for white RTN acceleration of PSD `accel_psd`
    (m^2/s^3) over the step [t, t + dt] from the chief's elements at t: the trapezoidal rule
    of Q = int_t^{t+dt} Phi(t+dt, s) Gamma(s) q Gamma(s)^T Phi(t+dt, s)^T ds,
    (Phi Gamma(t) q Gamma(t)^T Phi^T + Gamma(t+dt) q Gamma(t+dt)^T) dt / 2, with the impulse map
    at both ends (Gamma(t+dt) from the chief propagated by dt: a Gamma frozen at t was 2 % off
    after 10 s and 11 % after 60 s, tests/test_noise_models.py). `M`: the map at t if known;
    `G01`: the two maps (`impulse_maps`) if already computed."""
    G0, G1 = G01 if G01 is not None else impulse_maps(chief, dt, a_ref, M)
    Q = 0.5 * accel_psd * dt * (Phi_roe @ G0 @ G0.T @ Phi_roe.T + G1 @ G1.T)
    return 0.5 * (Q + Q.T)


_AU_M = 1.495978707e11


def empirical_accel_sigma(chief: KeplerianElements, config) -> float:
    """1-sigma (m/s^2 per RTN axis) of the empirical differential acceleration at the chief
    (FilterConfig.empirical_accel): floor + 0.5 rho v^2 dB, rho the Harris-Priester density
    (brahe; Montenbruck & Gill 3.5.2) with the diurnal bulge's apex over the chief (the larger
    of the Sun 30 deg either side of it: the upper envelope of the model, 2-10x its night-side
    value, so no epoch is needed), v the chief's speed, dB the differential ballistic
    coefficient `empirical_accel_ballistic_m2_kg`. 0 drag above 1000 km (the model's range)."""
    import brahe

    r, v = chief.to_cartesian()
    u = r / np.linalg.norm(r)
    rho = 0.0
    for ang in (np.deg2rad(30.0), -np.deg2rad(30.0)):
        c, s = np.cos(ang), np.sin(ang)
        sun = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2]]) * _AU_M
        rho = max(rho, float(brahe.density_harris_priester(r, sun)))
    drag = 0.5 * rho * float(v @ v) * config.empirical_accel_ballistic_m2_kg
    return float(config.empirical_accel_floor_m_s2 + drag)


def propagate_state(roe, q_s_t, omega_t, chief: KeplerianElements, dt: float, dynamics: str):
    """Propagate the full state (ROE, q_s_t, omega_t) by `dt` seconds; returns (roe, q, Phi_roe)."""
    Phi_roe = roe_stm(chief, dt, dynamics)
    return Phi_roe @ roe, quat_integrate(q_s_t, omega_t, dt), Phi_roe


# ---------------------------------------------------------------------------------------------
def _tensor(inertia) -> np.ndarray:
    J = np.asarray(inertia, dtype=float)
    return np.diag(J) if J.shape == (3,) else J


def euler_rate_derivative(omega: np.ndarray, inertia: np.ndarray, gg=None) -> np.ndarray:
    """Euler's equations dw/dt = J^-1 (-w x J w + k r x J r) (rad/s^2); ``inertia`` the tensor
    (3, 3) in body axes or its 3 principal moments (body = principal axes). ``gg = (k, r)``
    adds the gravity-gradient torque of a point-mass Earth, k = 3 mu / |r|^3 and r the unit
    vector from the Earth's centre in body axes (Hughes, Spacecraft Attitude Dynamics, 8.2);
    it depends on the inertia only up to scale, like the torque-free part. None: torque-free."""
    J = _tensor(inertia)
    rhs = -np.cross(omega, J @ omega)
    if gg is not None:
        k, r = gg
        rhs = rhs + k * np.cross(r, J @ r)
    return np.linalg.solve(J, rhs)


def euler_rate_jacobian(omega: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """d(dw/dt)/dw = J^-1 ([J w x] - [w x] J) (3,3) (the torque does not depend on w)."""
    J = _tensor(inertia)
    return np.linalg.solve(J, skew(J @ omega) - skew(omega) @ J)


def gravity_gradient_attitude_jacobian(inertia: np.ndarray, gg) -> np.ndarray:
    """d(dw/dt)/da (3, 3) of the gravity-gradient term for the body-frame attitude error a
    (R_true = R_ref (I + [a x]), so the body-axes radial r becomes r + r x a):
    k J^-1 ([r x] J - [(J r) x]) [r x]."""
    J = _tensor(inertia)
    k, r = gg
    return k * np.linalg.solve(J, (skew(r) @ J - skew(J @ r)) @ skew(r))


def euler_parameter_jacobian(
    omega: np.ndarray, inertia: np.ndarray, dJ: np.ndarray, gg=None
) -> np.ndarray:
    """d(dw/dt)/dp (3, m) for inertia partials dJ (m, 3, 3) = dJ/dp: differentiating
    J f = -w x J w + k r x J r, column i = -J^-1 (dJ_i f + w x dJ_i w - k r x dJ_i r)."""
    J = _tensor(inertia)
    f = euler_rate_derivative(omega, J, gg)
    cols = np.einsum("mij,j->mi", dJ, f) + np.cross(omega, np.einsum("mij,j->mi", dJ, omega))
    if gg is not None:
        k, r = gg
        cols = cols - k * np.cross(r, np.einsum("mij,j->mi", dJ, r))
    return -np.linalg.solve(J, cols.T)


def propagate_attitude_euler(
    q_s_t,
    omega_t,
    inertia,
    dt: float,
    max_step_s: float = 1.0,
    dJ: np.ndarray | None = None,
    gg_s=None,
):
    """(q, omega, Phi) after `dt` s of rotation under Euler's equations.

    ``inertia``: the tensor (3, 3) in target axes (or 3 principal moments, target = principal
    axes); ``dJ`` (m, 3, 3): partials of the tensor w.r.t. m estimated parameters, which adds
    their m columns/rows to Phi ((6 + m) square, parameters constant). ``gg_s = (k, r_s)``: the
    gravity-gradient torque (`euler_rate_derivative`), r_s the unit radial in the axes q_s_t
    maps into, held fixed over dt (it turns at the orbit rate, ~1e-3 rad/s); None:
    torque-free. The rate and attitude by RK4 in sub-steps of at most `max_step_s`;
    Phi = prod expm(F h) with F = [[-[w x], I, 0], [G(q), J(w), F_p], [0, 0, 0]] at the
    sub-step's mid rate and attitude, J(w) = J^-1([J w x] - [w x] J), F_p =
    euler_parameter_jacobian, G = gravity_gradient_attitude_jacobian (0 when torque-free).
    """
    J = _tensor(inertia)
    m = 0 if dJ is None else len(dJ)
    n = max(1, math.ceil(dt / max_step_s - 1e-9))
    h = dt / n
    q = np.asarray(q_s_t, dtype=float)
    w = np.asarray(omega_t, dtype=float)
    Phi = np.eye(6 + m)
    F = np.zeros((6 + m, 6 + m))
    F[:3, 3:6] = np.eye(3)
    k, r_s = (None, None) if gg_s is None else (float(gg_s[0]), np.asarray(gg_s[1], float))

    def gg_body(q_):
        return None if k is None else (k, dcm_from_quat(q_ / np.linalg.norm(q_)).T @ r_s)

    def rhs(q_, w_):
        qd = 0.5 * quat_multiply(q_, np.r_[0.0, w_])
        return qd, euler_rate_derivative(w_, J, gg_body(q_))

    for _ in range(n):
        # classical RK4 on (q, w) jointly (fourth order in the attitude too), then normalise
        a1, b1 = rhs(q, w)
        a2, b2 = rhs(q + 0.5 * h * a1, w + 0.5 * h * b1)
        a3, b3 = rhs(q + 0.5 * h * a2, w + 0.5 * h * b2)
        a4, b4 = rhs(q + h * a3, w + h * b3)
        q_new = q + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        w_new = w + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        w_mid = 0.5 * (w + w_new)
        gg_mid = gg_body(q + 0.5 * h * a2)
        F[:3, :3] = -skew(w_mid)
        F[3:6, 3:6] = euler_rate_jacobian(w_mid, J)
        if gg_mid is not None:
            F[3:6, :3] = gravity_gradient_attitude_jacobian(J, gg_mid)
        if m:
            F[3:6, 6:] = euler_parameter_jacobian(w_mid, J, dJ, gg_mid)
        Phi = expm(F * h) @ Phi
        q, w = q_new / np.linalg.norm(q_new), w_new
    return q, w, Phi
