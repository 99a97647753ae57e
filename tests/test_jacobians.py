"""Every analytic Jacobian of the package against central finite differences (issue 13).

One parametrized test: each case builds a seeded random configuration, its analytic Jacobian
and the central difference (f(x + h e_j) - f(x - h e_j)) / 2h of the function it claims to
differentiate, perturbed the way the code perturbs it:

- pose Jacobians of the vision package: the left perturbation in camera axes [dt, dw],
  R_c_t <- exp([dw]x) R_c_t, t_c <- t_c + dt (docs/conventions.md);
- the filter: its error state [a_ref dROE, a_p, d_omega(, inertia)] folded in by
  `navigation.mekf._apply_error` (right attitude perturbation in target axes);
- the orbit maps the filter is built on: the ROE -> RTN matrix against the exact relative state
  and the ROE transition matrices against the propagations they linearise.

Tolerances are relative to the largest entry of the finite-difference Jacobian: 1e-6 where
the analytic Jacobian is exact (differences of order h^2 ~ 1e-12 plus round-off ~ eps / h), and
looser where the code's matrix is only a discretisation of the derivative of its own map (the
augmented Euler transition matrix: a product of mid-step linearisations).

Also checked by finite differences elsewhere, not Jacobians of one function: the adaptive
noise's covariance sensitivities carried through whole filter steps
(`tests/test_inertia.py::test_noise_sensitivities_equal_finite_differences_of_the_covariance`).
"""

from __future__ import annotations

import numpy as np
import pytest

from spacepose import rotations as rot
from spacepose.camera import (
    Camera,
    line_pose_jacobian,
    load_camera,
    pose_jacobian,
    project_ideal,
    projection_jacobian,
)
from spacepose.lines import LineMeasurements, line_normals_from_pixels
from spacepose.models import load_wireframe
from spacepose.navigation import (
    FilterConfig,
    ServicerGeometry,
    attitude_stm_and_noise,
    initialize_state,
    predict,
    predicted_pose,
)
from spacepose.navigation.dynamics import (
    euler_parameter_jacobian,
    euler_rate_derivative,
    euler_rate_jacobian,
    gravity_gradient_attitude_jacobian,
    propagate_attitude_euler,
)
from spacepose.navigation.inertia import (
    apply_inertia_error,
    inertia_partials,
    inertia_tensor,
    moment_ratios,
    params_from_inertia,
)
from spacepose.navigation.initiation import PoseFix, _line_residuals, _trajectory
from spacepose.navigation.measurement import predict_normals
from spacepose.navigation.mekf import (
    FilterState,
    _apply_error,
    measurement_jacobian,
    pose_covariance_camera,
)
from spacepose.orbits import (
    MU_EARTH,
    KeplerianElements,
    elements_from_roe,
    propagate_mean_elements_j2,
    relative_rtn,
    roe_from_elements,
    roe_to_rtn_matrix,
    stm_j2,
    stm_keplerian,
)
from spacepose.vision.model_lines import _perp_sigma, model_lines

CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.3, 0.2)
R_C_RTN = np.array([[0.0, 0, -1], [1.0, 0, 0], [0, -1.0, 0]])
J_GENERAL = np.array([[1.3, 0.05, -0.02], [0.05, 1.5, 0.03], [-0.02, 0.03, 2.0]])
SKEWED_K = np.array([[2300.0, 1.5, 371.0], [0.0, 2400.0, 295.0], [0.0, 0.0, 1.0]])


def central(f, n: int, h) -> np.ndarray:
    """Central-difference Jacobian (m, n) of f: R^n -> R^m (any output shape, flattened) at 0."""
    h = np.broadcast_to(np.asarray(h, dtype=float), (n,))
    cols = []
    for j in range(n):
        e = np.zeros(n)
        e[j] = h[j]
        cols.append((np.ravel(f(e)) - np.ravel(f(-e))) / (2.0 * h[j]))
    return np.column_stack(cols)


def random_pose(rng, depth=(4.0, 12.0)):
    """R_c_t, t_c of a target in front of the camera."""
    R = rot.dcm_from_quat(rot.random_quaternion(rng))
    t = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(*depth)]
    return R, t


def perturbed(R, t, d):
    """The pose after the vision perturbation d = [dt, dw] (left, camera axes)."""
    return rot.rot_exp(d[3:]) @ R, t + d[:3]


# ---- the cases: each returns (analytic (m, n), finite differences (m, n), rtol) --------------
def case_camera_projection(rng):
    X = np.column_stack([rng.uniform(-1, 1, (8, 2)), rng.uniform(2.0, 10.0, 8)])
    J = projection_jacobian(SKEWED_K, X)  # (8, 2, 3): point k depends on X_k only
    num = central(lambda d: project_ideal(SKEWED_K, X + d), 3, 1e-6)
    return J.reshape(-1, 3), num, 1e-6


def case_camera_pose(rng):
    R, t = random_pose(rng)
    X_t = rng.uniform(-1, 1, (8, 3))

    def f(d):
        Rp, tp = perturbed(R, t, d)
        return X_t @ Rp.T + tp

    J = pose_jacobian(X_t @ R.T + t, t)
    return J.reshape(-1, 6), central(f, 6, 1e-6), 1e-6


def case_camera_line_pose(rng):
    """The point-to-line residual r = n^T (uv - a) of pose_init._refine and
    verify.refine_dense (both build their Gauss-Newton rows with camera.line_pose_jacobian)."""
    R, t = random_pose(rng)
    X_t = rng.uniform(-1, 1, (10, 3))
    ang = rng.uniform(0, 2 * np.pi, 10)
    n = np.column_stack([np.cos(ang), np.sin(ang)])
    a = project_ideal(SKEWED_K, X_t @ R.T + t) + rng.normal(0, 3.0, (10, 2))

    def r(d):
        Rp, tp = perturbed(R, t, d)
        return np.sum(n * (project_ideal(SKEWED_K, X_t @ Rp.T + tp) - a), axis=1)

    J = line_pose_jacobian(SKEWED_K, X_t @ R.T + t, t, n)
    return J, central(r, 6, 1e-6), 1e-6


def case_tracking_perp_sigma(rng):
    """model_lines._perp_sigma's row Jacobians (the gates' predicted uncertainty)."""
    cam = load_camera("prisma")
    R, t = random_pose(rng)
    X_t = rng.uniform(-1, 1, (10, 3))
    ang = rng.uniform(0, 2 * np.pi, 10)
    n = np.column_stack([np.cos(ang), np.sin(ang)])
    _, J = _perp_sigma(X_t @ R.T + t, t, n, cam, None)

    def f(d):
        Rp, tp = perturbed(R, t, d)
        return np.sum(n * cam.project(X_t @ Rp.T + tp), axis=1)

    return J, central(f, 6, 1e-6), 1e-6


def _ray_line_point(cam: Camera, uv, A, B):
    """The point of the 3-D line A-B (camera frame) seen at pixel uv (least squares)."""
    m = np.r_[cam.normalized(uv[None])[0], 1.0]
    lam_s = np.linalg.lstsq(np.column_stack([m, A - B]), A, rcond=None)[0]
    return A + lam_s[1] * (B - A)


def case_tracking_model_lines(rng):
    """ModelLines.J1 / J2: perpendicular image motion of the visible end-points."""
    cam, model = load_camera("prisma"), load_wireframe("tango")
    R = rot.dcm_from_quat(rot.random_quaternion(rng))
    t = np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(7.0, 10.0)]
    ml = model_lines(model, cam, R, t)
    assert len(ml) >= 4
    d_img = ml.uv2 - ml.uv1
    d_img /= np.linalg.norm(d_img, axis=1, keepdims=True)
    n = np.column_stack([-d_img[:, 1], d_img[:, 0]])
    ends = []
    for uv, J in ((ml.uv1, ml.J1), (ml.uv2, ml.J2)):
        A, B = ml.p1_t @ R.T + t, ml.p2_t @ R.T + t
        X_c = np.array([_ray_line_point(cam, uv[k], A[k], B[k]) for k in range(len(ml))])
        np.testing.assert_allclose(cam.project(X_c), uv, atol=1e-6)  # the visible end itself
        X_t = (X_c - t) @ R

        def f(d, X_t=X_t, uv=uv):
            Rp, tp = perturbed(R, t, d)
            return np.sum(n * (cam.project(X_t @ Rp.T + tp) - uv), axis=1)

        ends.append((J, central(f, 6, 1e-6)))
    return np.vstack([e[0] for e in ends]), np.vstack([e[1] for e in ends]), 1e-6


def case_measurement_normals(rng):
    """dN/dP1, dN/dP2 of the modelled line normal N = P1 x P2 / |P1 x P2| (Eq. 24)."""
    R, t = random_pose(rng)
    p1, p2 = rng.uniform(-0.5, 0.5, (6, 3)), rng.uniform(-0.5, 0.5, (6, 3))
    _, dN1, dN2, P1, P2, _ = predict_normals(R, t, p1, p2)

    def normal(Q1, Q2):
        c = np.cross(Q1, Q2)
        return c / np.linalg.norm(c, axis=1, keepdims=True)

    n1 = central(lambda d: normal(P1 + d, P2), 3, 1e-6)
    n2 = central(lambda d: normal(P1, P2 + d), 3, 1e-6)
    return np.vstack([dN1.reshape(-1, 3), dN2.reshape(-1, 3)]), np.vstack([n1, n2]), 1e-6


def case_lines_pixel_noise(rng):
    """line_normals_from_pixels' dn/duv (end-point noise -> normal noise), through the
    covariance it builds: sigma^2 (J1 J1^T + J2 J2^T) against the same from differences."""
    cam = load_camera("prisma")
    uv1 = rng.uniform([50, 50], [700, 530], (5, 2))
    uv2 = rng.uniform([50, 50], [700, 530], (5, 2))
    meas = line_normals_from_pixels(uv1, uv2, cam, 1.0)
    R = np.einsum("kai,ka,kaj->kij", meas.basis_c, meas.variances, meas.basis_c)

    def n_of(a, b):
        return line_normals_from_pixels(a, b, cam, 1.0).normals_c

    # line k depends on its own end-points only: one shift of all of them gives every block
    J1 = central(lambda d: n_of(uv1 + d, uv2), 2, 1e-4).reshape(-1, 3, 2)
    J2 = central(lambda d: n_of(uv1, uv2 + d), 2, 1e-4).reshape(-1, 3, 2)
    num = J1 @ np.swapaxes(J1, 1, 2) + J2 @ np.swapaxes(J2, 1, 2)
    return R.reshape(-1, 9), num.reshape(-1, 9), 1e-6


def _filter_state(rng, mounted: bool = False):
    """A filter state; `mounted`: the camera rotated on the servicer (R_c_s) and off its centre
    of mass (r_cam_s), so the pose and its Jacobian carry the mounting."""
    mount = {}
    if mounted:
        R_c_s = rot.rot_exp(np.deg2rad([25.0, -40.0, 70.0]))
        mount = dict(R_c_s=R_c_s, r_cam_s=np.array([0.35, -0.6, 0.9]))
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN, **mount)
    state = initialize_state(
        0.0,
        rot.random_quaternion(rng),
        np.array([0.2, -0.1, 9.5]),
        geom,
        v_c=[0.001, -0.002, 0.0005],
        omega_c=np.deg2rad([3.0, 0.5, -1.0]),
    )
    return state, geom


def case_mekf_measurement(rng, mounted: bool = False):
    """measurement_jacobian dN/dx_err w.r.t. the 12-D error state folded in by _apply_error
    (that the predicted pose places a mounted camera physically is
    tests/test_noise_models.py::test_predicted_pose_places_the_camera_physically)."""
    state, geom = _filter_state(rng, mounted)
    p1, p2 = rng.uniform(-0.4, 0.4, (6, 3)), rng.uniform(-0.4, 0.4, (6, 3))
    N, H, _ = measurement_jacobian(state, geom, p1, p2)

    def normals(x):
        q_c_t, t_c = predicted_pose(_apply_error(state, x), geom)
        return predict_normals(rot.dcm_from_quat(q_c_t), t_c, p1, p2)[0]

    np.testing.assert_allclose(N, normals(np.zeros(state.n_err)), atol=1e-12)
    np.testing.assert_allclose(np.einsum("ki,kij->kj", N, H), 0, atol=1e-9)  # N stays unit

    steps = np.r_[np.full(6, 1e-4), np.full(6, 1e-6)]
    return H.reshape(-1, state.n_err), central(normals, state.n_err, steps), 1e-6


def case_mekf_measurement_scale(rng):
    """measurement_jacobian with the update's range-scale error s (FilterConfig.
    line_scale_sigma): the lines modelled at (1 + s) t_c, dN/d[x_err, s] at s = 0.003."""
    state, geom = _filter_state(rng, True)
    p1, p2 = rng.uniform(-0.4, 0.4, (6, 3)), rng.uniform(-0.4, 0.4, (6, 3))
    s0, n = 0.003, state.n_err
    N, H, _ = measurement_jacobian(state, geom, p1, p2, scale=s0)

    def normals(xa):
        q_c_t, t_c = predicted_pose(_apply_error(state, xa[:n]), geom)
        return predict_normals(rot.dcm_from_quat(q_c_t), (1 + s0 + xa[n]) * t_c, p1, p2)[0]

    np.testing.assert_allclose(N, normals(np.zeros(n + 1)), atol=1e-12)
    steps = np.r_[np.full(6, 1e-4), np.full(6, 1e-6), 1e-6]
    return H.reshape(-1, n + 1), central(normals, n + 1, steps), 1e-6


def case_mekf_predict_covariance(rng):
    """predict's covariance P+ = F P F^T with F the central-difference Jacobian of predict's own
    state propagation (12-D error, correlations included; no STM code), each entry relative to
    sqrt(P_ii P_jj)."""
    geom = ServicerGeometry(chief=CHIEF, R_c_rtn=R_C_RTN, omega_s=np.deg2rad([0.0, 0.0, 0.063]))
    cfg = FilterConfig(
        accel_noise_m_s2=0.0,
        alpha_noise_rad_s2=0.0,
        dynamics="keplerian",
        rate_model="inertial",
        attitude_dynamics="constant_rate",
    )
    roe = np.array([0.0, -10.0, 0.0, 0.2, 0.3, 0.0]) / CHIEF.a
    scale = np.r_[[0.01, 1.0, 0.05, 0.05, 0.02, 0.02], np.deg2rad([1, 1, 1, 0.1, 0.1, 0.1])]
    A = rng.normal(size=(12, 12))
    C = A @ A.T + 12 * np.eye(12)
    d = np.sqrt(np.diag(C))
    P0 = C / np.outer(d, d) * np.outer(scale, scale)  # sizeable correlations
    st = FilterState(
        0.0, roe, rot.random_quaternion(rng), np.deg2rad([3.0, -1.0, 2.0]), P0, CHIEF.a, "inertial"
    )
    ref = predict(st, geom, 5.0, cfg)

    def err(x):
        other = predict(_apply_error(st, x), geom, 5.0, cfg)
        a = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(ref.q_s_t), other.q_s_t))
        return np.r_[ref.a_ref * (other.roe - ref.roe), a, other.omega_t - ref.omega_t]

    F = central(err, 12, np.r_[np.full(6, 1e-3), np.full(6, 1e-6)])
    P_num = F @ st.P @ F.T
    s = np.sqrt(np.diag(P_num))
    assert np.max(np.abs(P_num[:6, 6:]) / np.outer(s[:6], s[6:])) > 0.1  # cross terms matter
    return ref.P / np.outer(s, s), P_num / np.outer(s, s), 1e-5


def case_attitude_stm(rng):
    """attitude_stm_and_noise's Phi of [a_p, d_omega] for a constant rate (exact kinematics:
    q(dt) = q(0) exp(w dt / 2))."""
    w = np.deg2rad(rng.uniform(-5, 5, 3))
    dt = 10.0
    q0 = rot.random_quaternion(rng)
    q1 = rot.quat_integrate(q0, w, dt)
    Phi, _ = attitude_stm_and_noise(w, dt, 0.0)

    def f(x):
        q = rot.quat_integrate(rot.quat_multiply(q0, rot.quat_from_mrp(x[:3])), w + x[3:], dt)
        return np.r_[rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q1), q)), x[3:]]

    return Phi, central(f, 6, 1e-6), 1e-6


def case_euler_rate(rng):
    """euler_rate_jacobian d(dw/dt)/dw of the torque-free Euler equations (full tensor)."""
    w = np.deg2rad(rng.uniform(-10, 10, 3))
    J = euler_rate_jacobian(w, J_GENERAL)
    return J, central(lambda d: euler_rate_derivative(w + d, J_GENERAL), 3, 1e-6), 1e-6


def case_euler_parameters(rng):
    """euler_parameter_jacobian d(dw/dt)/dp (F_p) for the 5 inertia states."""
    l, q = params_from_inertia(J_GENERAL)
    w = np.deg2rad(rng.uniform(-10, 10, 3))
    Fp = euler_parameter_jacobian(w, inertia_tensor(l, q), inertia_partials(l, q))

    def f(p):
        return euler_rate_derivative(w, inertia_tensor(*apply_inertia_error(l, q, p)))

    return Fp, central(f, 5, 1e-6), 1e-6


def _gg(rng):
    """A gravity-gradient input (3 mu / r^3 at 700 km, a random unit radial)."""
    r = rng.normal(size=3)
    return 3.0 * MU_EARTH / 7.078e6**3, r / np.linalg.norm(r)


def case_gravity_gradient_attitude(rng):
    """gravity_gradient_attitude_jacobian: d(dw/dt)/da_p, the radial turning with the body."""
    k, r = _gg(rng)
    w = np.deg2rad(rng.uniform(-10, 10, 3))
    G = gravity_gradient_attitude_jacobian(J_GENERAL, (k, r))

    def f(a):  # R_true = R_ref exp([a x]): the body-axes radial is exp(-[a x]) r
        return euler_rate_derivative(
            w, J_GENERAL, (k, rot.dcm_from_quat(rot.quat_from_rotvec(a)).T @ r)
        )

    return G, central(f, 3, 1e-5), 1e-6


def case_euler_parameters_gravity_gradient(rng):
    """euler_parameter_jacobian F_p with the gravity-gradient torque."""
    l, q = params_from_inertia(J_GENERAL)
    w = np.deg2rad(rng.uniform(-3, 3, 3))
    gg = _gg(rng)
    Fp = euler_parameter_jacobian(w, inertia_tensor(l, q), inertia_partials(l, q), gg)

    def f(p):
        return euler_rate_derivative(w, inertia_tensor(*apply_inertia_error(l, q, p)), gg)

    return Fp, central(f, 5, 1e-6), 1e-6


def case_euler_augmented_stm_gravity_gradient(rng):
    """The augmented Phi with the gravity-gradient torque over 20 s (its attitude columns now
    carry G = d(dw/dt)/da_p): against central differences of the RK4 propagation."""
    l, qtp = params_from_inertia(J_GENERAL)
    q0, w0 = rot.random_quaternion(rng), np.deg2rad(rng.uniform(-0.3, 0.3, 3))
    k, r_s = _gg(rng)
    gg_s = (1e3 * k, r_s)  # 1000x the torque, so that its columns are not lost in the rounding
    dt = 20.0
    q1, w1, Phi = propagate_attitude_euler(
        q0, w0, inertia_tensor(l, qtp), dt, dJ=inertia_partials(l, qtp), gg_s=gg_s
    )
    _, _, Phi0 = propagate_attitude_euler(
        q0, w0, inertia_tensor(l, qtp), dt, dJ=inertia_partials(l, qtp)
    )
    assert np.abs(Phi[3:6, :3] - Phi0[3:6, :3]).max() > 1e-3 * np.abs(Phi[3:6, :3]).max()

    def f(x):
        q = rot.quat_multiply(q0, rot.quat_from_mrp(x[:3]))
        ll, qq = apply_inertia_error(l, qtp, x[6:])
        qf, wf, _ = propagate_attitude_euler(q, w0 + x[3:6], inertia_tensor(ll, qq), dt, gg_s=gg_s)
        a = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q1), qf))
        return np.r_[a, wf - w1, x[6:]]

    return Phi, central(f, 11, 1e-6), 2e-4


def case_euler_augmented_stm(rng):
    """propagate_attitude_euler's augmented Phi (11 x 11) of [a_p, d_omega, dl, theta] over 5 s
    of a general tumble. Phi is the product of mid-step linearisations (F with J(w) and F_p),
    not the exact derivative of the RK4 map: agreement to 2e-4 of its largest entry."""
    l, qtp = params_from_inertia(J_GENERAL)
    q0, w0 = rot.random_quaternion(rng), np.deg2rad(rng.uniform(-3, 3, 3))
    dt = 5.0
    q1, w1, Phi = propagate_attitude_euler(
        q0, w0, inertia_tensor(l, qtp), dt, dJ=inertia_partials(l, qtp)
    )

    def f(x):
        q = rot.quat_multiply(q0, rot.quat_from_mrp(x[:3]))
        ll, qq = apply_inertia_error(l, qtp, x[6:])
        qf, wf, _ = propagate_attitude_euler(q, w0 + x[3:6], inertia_tensor(ll, qq), dt)
        a = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(q1), qf))
        return np.r_[a, wf - w1, x[6:]]

    num = central(f, 11, 1e-6)
    # the inertia columns (F_p's contribution) are not negligible and right to 1e-3 of their own
    assert np.abs(Phi[:6, 6:]).max() > 1e-3
    assert np.abs(num[:6, 6:] - Phi[:6, 6:]).max() < 1e-3 * np.abs(Phi[:6, 6:]).max()
    np.testing.assert_array_equal(Phi[6:], np.eye(11)[6:])
    return Phi, num, 2e-4


def case_inertia_partials(rng):
    """inertia_partials dJ/dp (5, 3, 3) under apply_inertia_error (left axis error)."""
    A = rng.normal(size=(3, 3)) * 0.05
    l, q = params_from_inertia(J_GENERAL + A @ A.T)
    dJ = inertia_partials(l, q)
    num = central(lambda p: inertia_tensor(*apply_inertia_error(l, q, p)), 5, 1e-6)
    return dJ.reshape(5, 9).T, num, 1e-6


def case_moment_ratios(rng):
    """moment_ratios' Jacobian d(J1/J3, J2/J3)/dl."""
    l = rng.uniform(-1.0, 1.0, 2)
    _, D = moment_ratios(l)
    return D, central(lambda d: moment_ratios(l + d)[0], 2, 1e-6), 1e-6


# chiefs of several eccentricities (perigee above the Earth), e = 0 included for the ROE map
ORBITS = ((7078.1e3, 0.0, 1.7), (7078.1e3, 0.001, np.deg2rad(98.2)), (8000e3, 0.1, 1.0),
          (26600e3, 0.5, np.deg2rad(63.4)))  # fmt: skip


def _chiefs(rng, min_e: float = 0.0):
    return [
        KeplerianElements(a, e, i, np.deg2rad(189.9), 0.7, rng.uniform(0, 2 * np.pi))
        for a, e, i in ORBITS
        if e >= min_e
    ]


def case_roe_to_rtn_matrix(rng):
    """roe_to_rtn_matrix (the filter's position map) against the exact RTN state of the deputy
    the ROE define (elements, Cartesian states, relative_rtn), each row relative to its largest
    entry (positions in m, velocities in m/s)."""
    rows = []
    for c in _chiefs(rng):

        def rtn(d, c=c):
            rc, vc = c.to_cartesian()
            return np.concatenate(relative_rtn(rc, vc, *elements_from_roe(c, d).to_cartesian()))

        J = roe_to_rtn_matrix(c)
        scale = np.abs(J).max(axis=1, keepdims=True)
        rows.append((J / scale, central(rtn, 6, 1e-6) / scale))
    return np.vstack([r[0] for r in rows]), np.vstack([r[1] for r in rows]), 1e-6


def _roe_stm_case(rng, stm, propagate, dt: float):
    rows = []
    for c in _chiefs(rng, min_e=0.001):

        def roe_at_dt(d, c=c):
            return roe_from_elements(propagate(c, dt), propagate(elements_from_roe(c, d), dt))

        rows.append((stm(c, dt), central(roe_at_dt, 6, 1e-7)))
    return np.vstack([r[0] for r in rows]), np.vstack([r[1] for r in rows])


def case_stm_keplerian(rng):
    """stm_keplerian (paper Eq. 7) as the Jacobian of the two-body ROE propagation over 3 h."""
    a, n = _roe_stm_case(rng, stm_keplerian, lambda el, dt: el.propagate(dt), 3 * 3600.0)
    return a, n, 1e-6


def case_stm_j2(rng):
    """stm_j2 (Koenig et al. 2017) as the Jacobian of the mean-element J2 propagation, 3 h."""
    a, n = _roe_stm_case(rng, stm_j2, propagate_mean_elements_j2, 3 * 3600.0)
    return a, n, 1e-6


def case_initiation_line_residuals(rng):
    """initiation._line_residuals: whitened line-normal residuals w.r.t. the pose [dt, dw]."""
    R, t = random_pose(rng, (3.0, 6.0))
    p1, p2 = rng.uniform(-0.4, 0.4, (6, 3)), rng.uniform(-0.4, 0.4, (6, 3))
    N = predict_normals(R, t, p1, p2)[0]
    basis = np.stack([np.linalg.svd(n[None])[2][1:] for n in N])  # two directions _|_ n
    meas = LineMeasurements(
        p1, p2, N, basis, np.full((6, 2), 1e-6), np.full(6, 100.0), np.arange(6)
    )

    def f(d):
        Rp, tp = perturbed(R, t, d)
        return _line_residuals(Rp, tp, meas, want_jacobian=False)[0]

    return _line_residuals(R, t, meas)[1], central(f, 6, 1e-7), 1e-6


def case_initiation_trajectory(rng):
    """initiation._trajectory: the batch fit's residuals of pose fixes 0-9 s along the
    filter's own dynamics w.r.t. the 12-D error at the first fix (pose Jacobian with SO(3)'s
    J_r^-1 x pose map x chained transition) (a mutation dropping J_r^-1 fails it at 1e-2)."""
    state, geom = _filter_state(rng)
    cfg = FilterConfig(rate_model="inertial", attitude_dynamics="constant_rate")
    fixes = []
    s = state
    for k in range(4):
        if k:
            s = predict(s, geom, 3.0, cfg)
        q, t = predicted_pose(s, geom)
        d = rng.normal(0.0, [0.01] * 3 + [0.05] * 3)  # fixes off the trajectory
        q = rot.quat_multiply(rot.quat_from_rotvec(d[3:]), q)
        fixes.append(PoseFix(s.t, q, t + d[:3], np.eye(6) * 1e-4, geom))
    W = [np.eye(6) * 100.0] * 4
    # at the linearisation point (the fit relinearises there: its Jacobian is in the local
    # error coordinates of the current estimate, as the MEKF's)
    J = _trajectory(state, np.zeros(12), fixes, W, cfg, 1.0, True)[1]
    num = central(
        lambda x: _trajectory(state, x, fixes, W, cfg, 1.0, False)[0],
        12,
        np.r_[np.full(6, 1e-4), np.full(3, 1e-6), np.full(3, 1e-7)],
    )
    return J, num, 1e-5


def case_right_jacobian_inv(rng):
    """rotations.right_jacobian_inv: log(exp(phi) exp(d)) = phi + J_r^-1(phi) d."""
    phi = rng.normal(size=3)
    phi *= rng.uniform(0.1, 2.8) / np.linalg.norm(phi)
    num = central(
        lambda d: rot.rotvec_from_quat(
            rot.quat_multiply(rot.quat_from_rotvec(phi), rot.quat_from_rotvec(d))
        ),
        3,
        1e-6,
    )
    return rot.right_jacobian_inv(phi), num, 1e-6


def case_symmetric_pose(rng):
    """hypotheses.symmetric_pose: the symmetric pose of a perturbed pose is the symmetric pose
    perturbed by J d (the rivals' fix covariance of the parallel filters)."""
    from spacepose.navigation.hypotheses import symmetric_pose

    R = rot.dcm_from_quat(rot.random_quaternion(rng))
    t = np.r_[rng.normal(0, 0.3, 2), rng.uniform(3, 10)]
    A = np.diag([-1.0, -1.0, 1.0])
    c = rng.normal(0, 0.2, 3)
    R0, t0, J = symmetric_pose(R, t, A, c)

    def f(d):
        Rs, ts, _ = symmetric_pose(*perturbed(R, t, d), A, c)
        return np.r_[ts - t0, rot.rot_log(Rs @ R0.T)]

    return J, central(f, 6, 1e-6), 1e-6


CASES = {
    "camera.projection_jacobian": case_camera_projection,
    "camera.pose_jacobian": case_camera_pose,
    "camera.line_pose_jacobian (pose_init._refine, verify.refine_dense)": case_camera_line_pose,
    "model_lines._perp_sigma": case_tracking_perp_sigma,
    "model_lines.model_lines J1/J2": case_tracking_model_lines,
    "measurement.predict_normals dN/dP": case_measurement_normals,
    "lines.line_normals_from_pixels dn/duv": case_lines_pixel_noise,
    "mekf.measurement_jacobian": case_mekf_measurement,
    "mekf.measurement_jacobian (mounted camera)": lambda rng: case_mekf_measurement(rng, True),
    "mekf.measurement_jacobian (range-scale column)": case_mekf_measurement_scale,
    "mekf.predict covariance (F P F^T)": case_mekf_predict_covariance,
    "orbits.roe_to_rtn_matrix": case_roe_to_rtn_matrix,
    "orbits.stm_keplerian": case_stm_keplerian,
    "orbits.stm_j2": case_stm_j2,
    "dynamics.attitude_stm_and_noise Phi": case_attitude_stm,
    "dynamics.euler_rate_jacobian": case_euler_rate,
    "dynamics.euler_parameter_jacobian F_p": case_euler_parameters,
    "dynamics.propagate_attitude_euler augmented Phi": case_euler_augmented_stm,
    "dynamics.gravity_gradient_attitude_jacobian": case_gravity_gradient_attitude,
    "dynamics.euler_parameter_jacobian F_p (gravity gradient)": (
        case_euler_parameters_gravity_gradient
    ),
    "dynamics.propagate_attitude_euler augmented Phi (gravity gradient)": (
        case_euler_augmented_stm_gravity_gradient
    ),
    "inertia.inertia_partials": case_inertia_partials,
    "inertia.moment_ratios": case_moment_ratios,
    "initiation._line_residuals": case_initiation_line_residuals,
    "initiation._trajectory (batch fit)": case_initiation_trajectory,
    "rotations.right_jacobian_inv": case_right_jacobian_inv,
    "hypotheses.symmetric_pose J": case_symmetric_pose,
}


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", list(CASES))
def test_analytic_jacobian_equals_central_differences(name, seed):
    rng = np.random.default_rng([13, seed])
    analytic, numeric, rtol = CASES[name](rng)
    assert analytic.shape == numeric.shape
    scale = np.abs(numeric).max()
    assert scale > 0
    err = np.abs(analytic - numeric).max() / scale
    assert err < rtol, f"{name}: max error {err:.2e} of the largest entry (tolerance {rtol:g})"


def test_pose_perturbation_is_the_filters_camera_axes_convention():
    """The vision [dt, dw] is the order and axes of navigation.mekf.pose_covariance_camera: the
    filter's right perturbation a_p (target axes) is the left one dw = R_c_t a_p, and the
    camera-axes covariance's attitude block is R_c_t P_aa R_c_t^T (docs/conventions.md)."""
    rng = np.random.default_rng(13)
    state, geom = _filter_state(rng)
    q_c_t, _ = predicted_pose(state, geom)
    R = rot.dcm_from_quat(q_c_t)
    a_p = rng.normal(0, 1e-2, 3)
    np.testing.assert_allclose(rot.rot_exp(R @ a_p) @ R, R @ rot.rot_exp(a_p), atol=1e-15)
    P6 = pose_covariance_camera(state, geom)
    np.testing.assert_allclose(P6[3:, 3:], R @ state.P[6:9, 6:9] @ R.T, rtol=1e-12)
