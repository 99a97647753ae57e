"""Track initiation: the filter's first state from a short batch of pose fixes.

Why: the paper starts its MEKF from one pose with a 1 m/s a-priori velocity error at 3.75 m
range. The first update then sees the target up to 1.7 m from where it is predicted, and for
~5 % of noise seeds the filter never recovers. A tracker in flight does not trust its dynamics
before it has seen the target move: it fits a trajectory to the first few pose fixes and starts
the filter from that fit and its covariance (track initiation, e.g. Bar-Shalom, Li &
Kirubarajan 2001, section 3.7 "two-point differencing" generalised to a batch least squares).

Here:

- `initiate`: a batch maximum a-posteriori fit of the 12-D error state at the first fix
  (ROE, attitude, rate; `navigation.mekf` conventions) to N pose fixes, through the filter's
  own prediction (`predict`, so the fit and the filter share one dynamics model), by damped
  Gauss-Newton with finite-difference sensitivities. The fitted state and covariance are then
  propagated to the last fix with `predict` (which adds the process noise), ready for the MEKF.
  A chi-square test of the fit's residuals says whether the fixes belong to one trajectory.

Pose fixes use the filter's pose convention: [t_c (m), rotation about camera axes (rad)] with a
left perturbation R_c_t <- exp([dw]x) R_c_t (`mekf.pose_covariance_camera`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2 as chi2_dist

from ..camera import pose_jacobian
from ..errors import InputError
from ..rotations import (
    dcm_from_quat,
    quat_multiply,
    right_jacobian_inv,
    rotvec_from_quat,
)
from .inertia import InertiaPrior
from .measurement import LineMeasurements, predict_normals
from .mekf import (
    N_ERR,
    FilterConfig,
    FilterState,
    ServicerGeometry,
    _apply_error,
    initialize_state,
    pose_jacobian_camera,
    predict,
    predicted_pose,
    transition,
)

__all__ = [
    "Initiation",
    "InitiationConfig",
    "PoseFix",
    "initiate",
]


@dataclass(frozen=True)
class PoseFix:
    """One epoch's pose of the target in the camera with its (6,6) covariance over
    [t_c (m), rotation about camera axes (rad)] (left perturbation), and the servicer geometry
    at that time."""

    t: float
    q_c_t: np.ndarray
    t_c: np.ndarray
    cov: np.ndarray
    geom: ServicerGeometry


@dataclass(frozen=True)
class LineFix:
    """One epoch's associated lines (the filter's measurements) and the servicer geometry: a
    batch over line epochs fits the trajectory to the lines themselves, for when one epoch's
    lines are too few to fix a pose (the paper's 4 lines with 5 px noise leave the range of a
    single-epoch pose with a 1-sigma of metres at 3.75 m)."""

    t: float
    meas: LineMeasurements
    geom: ServicerGeometry


@dataclass(frozen=True)
class InitiationConfig:
    """n_fixes: pose fixes per batch (>= 3: two give the velocity, the third checks it).
    max_step_s: longest single prediction between fixes. confidence: of the chi-square test of
    the batch residuals. sigma_vel_m_s, sigma_omega_deg_s: 1-sigma of the
    weak prior on the relative velocity and rate when no a-priori state is given."""

    n_fixes: int = 5
    max_step_s: float = 1.0
    confidence: float = 0.999
    sigma_vel_m_s: float = 10.0
    sigma_omega_deg_s: float = 10.0
    iterations: int = 15

    def __post_init__(self):
        if not (isinstance(self.n_fixes, int) and self.n_fixes >= 3):
            raise InputError(f"initiation n_fixes must be an integer >= 3, got {self.n_fixes!r}")
        for name in ("max_step_s", "sigma_vel_m_s", "sigma_omega_deg_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"initiation {name} must be > 0, got {v!r}")
        if not 0.5 <= self.confidence < 1.0:
            raise InputError(f"initiation confidence must be in [0.5, 1), got {self.confidence!r}")


@dataclass(frozen=True)
class Initiation:
    """Outcome of `initiate`: the state at the last fix (None when not ok), whether the fixes
    fit one trajectory (chi2 of the batch residuals against its `dof`), and why not."""

    state: FilterState | None
    ok: bool
    chi2: float
    dof: int
    reason: str | None = None


# ---------------------------------------------------------------------------------------------
def _line_residuals(R, t, meas: LineMeasurements, want_jacobian: bool = True):
    """Whitened residuals r (2K,) of the line normals at pose (R, t) and dr/d[dt, dw] (2K, 6)
    (left perturbation in camera axes: dP/d dt = I, dP/d dw = -[(P - t) x])."""
    N, dN1, dN2, P1, P2, _ = predict_normals(R, t, meas.model_p1_t, meas.model_p2_t)
    n = meas.normals_c
    s = np.where(np.einsum("ki,ki->k", n, N) >= 0, 1.0, -1.0)
    w = 1.0 / np.sqrt(meas.variances)  # (K, 2)
    r = np.einsum("kji,ki->kj", meas.basis_c, s[:, None] * n - N) * w
    if not want_jacobian:
        return r.ravel(), None
    dP1, dP2 = pose_jacobian(P1, t), pose_jacobian(P2, t)  # (K, 3, 6) each
    dN = dN1 @ dP1 + dN2 @ dP2  # (K, 3, 6)
    J = -np.einsum("kji,kil->kjl", meas.basis_c, dN) * w[:, :, None]
    return r.ravel(), J.reshape(-1, 6)


def levenberg_marquardt(evaluate, retract, p0, iterations: int, lam_max: float = 1e8):
    """Minimise |r(p)|^2 by Levenberg-Marquardt (Marquardt 1963; scaling by diag(J^T J)).
    evaluate(p, jac) -> (r, J or None); retract(p, dx) -> p (a vector sum or a manifold step).
    Returns (p, cost, J at p) or None when the normal equations are singular at the start."""
    p = p0
    r, J = evaluate(p, True)
    cost = float(r @ r)
    lam = 1e-6
    for _ in range(iterations):
        A = J.T @ J
        try:
            dx = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-300), J.T @ r)
        except np.linalg.LinAlgError:
            break
        p_new = retract(p, dx)
        r_new, _ = evaluate(p_new, False)
        c_new = float(r_new @ r_new)
        if np.isfinite(c_new) and c_new <= cost:
            small = cost - c_new < 1e-10 * max(cost, 1.0)
            p, cost = p_new, c_new
            r, J = evaluate(p, True)
            lam = max(lam / 10, 1e-12)
            if small:
                break
        else:
            lam *= 10
            if lam > lam_max:
                break
    return p, cost, J


# ---------------------------------------------------------------------------------------------
def _propagate(state: FilterState, geom: ServicerGeometry, t_end: float, cfg, max_step: float):
    """`predict` from state.t to t_end in equal steps of at most max_step, holding geom."""
    dt = t_end - state.t
    if dt < -1e-9:
        raise InputError("pose fixes must be in time order")
    n = max(1, int(np.ceil(dt / max_step - 1e-9)))
    for _ in range(n):
        state = predict(state, geom, dt / n, cfg)
    return state


def _fix_residual(state: FilterState, fix, W_sqrt, jac: bool = False):
    """Whitened residual of one fix (PoseFix: 6; LineFix: 2 per line) and (jac) its Jacobian
    w.r.t. the pose [t_c, rotation about camera axes] (left perturbation)."""
    if isinstance(fix, LineFix):
        q, t = predicted_pose(state, fix.geom)
        return _line_residuals(dcm_from_quat(q), t, fix.meas, want_jacobian=jac)
    r = _pose_residual(state, fix)
    if not jac:
        return W_sqrt @ r, None
    # d(t_fix - t)/dt = -I; R <- exp(dw) R: log(R_fix R^T exp(-dw)) = r_w - J_r^-1(r_w) dw
    D = -np.eye(6)
    D[3:, 3:] = -right_jacobian_inv(r[3:])
    return W_sqrt @ r, W_sqrt @ D


def _pose_residual(state: FilterState, fix: PoseFix) -> np.ndarray:
    """[t_fix - t_pred, log(R_fix R_pred^T)] (camera axes, left)."""
    q, t = predicted_pose(state, fix.geom)
    dq = quat_multiply(fix.q_c_t, np.array([q[0], -q[1], -q[2], -q[3]]))
    return np.concatenate([fix.t_c - t, rotvec_from_quat(dq)])


def _apply12(state: FilterState, x: np.ndarray) -> FilterState:
    """The MEKF reset with the 12 pose-and-rate errors x (inertia states untouched)."""
    full = np.zeros(state.n_err)
    full[:N_ERR] = x
    return _apply_error(state, full)


def _trajectory(ref: FilterState, x: np.ndarray, fixes, W_sqrt, cfg, max_step, jac: bool):
    """Whitened residuals (M,) of the fixes along the trajectory from ref (+) x at the first
    fix, and (jac) their Jacobian (M, 12) w.r.t. x: the residual's pose Jacobian times the
    error state's pose map (`mekf.pose_jacobian_camera`) times the chained error transition
    Phi(t_i, t_0) of `mekf.transition`."""
    s = _apply12(ref, x) if np.any(x) else ref
    Phi = np.eye(N_ERR)
    res, jacs = [], []
    for i, fix in enumerate(fixes):
        if i > 0:
            dt = fix.t - s.t
            n = max(1, int(np.ceil(dt / max_step - 1e-9)))
            for _ in range(n):
                s, F, _q = transition(s, fixes[i - 1].geom, dt / n, cfg)
                Phi = F[:N_ERR, :N_ERR] @ Phi
        r, D = _fix_residual(s, fix, W_sqrt[i], jac)
        res.append(r)
        if jac:
            jacs.append(D @ pose_jacobian_camera(s, fix.geom)[:, :N_ERR] @ Phi)
    return np.concatenate(res), (np.vstack(jacs) if jac else None)


def _reference_state(fix0: PoseFix, prior, cfg: FilterConfig, config, inertia_prior):
    """Reference state at the first fix and its prior covariance over the 12 states: the
    a-priori state propagated there (when given), else the first fix with zero relative
    velocity and rate and a weak prior on them."""
    if prior is not None:
        ref = _propagate(prior, fix0.geom, fix0.t, cfg, config.max_step_s)
        return ref, ref.P[:N_ERR, :N_ERR]
    ref = initialize_state(
        fix0.t,
        fix0.q_c_t,
        fix0.t_c,
        fix0.geom,
        sigma_pos_c=np.sqrt(np.clip(np.diag(fix0.cov)[:3], 1e-12, None)) * 10,
        sigma_att_c=np.sqrt(np.clip(np.diag(fix0.cov)[3:], 1e-12, None)) * 10,
        sigma_vel_c=[config.sigma_vel_m_s] * 3,
        sigma_omega_c=np.deg2rad([config.sigma_omega_deg_s] * 3),
        rate_model=cfg.rate_model,
        inertia_prior=inertia_prior,
    )
    return ref, ref.P[:N_ERR, :N_ERR]


def _at_rest(ref: FilterState, geom: ServicerGeometry, prior=None, prior_geom=None):
    """Error x taking ref to a target at rest relative to the servicer (zero relative velocity
    and rate) where pose initialization saw it: the prior's position at its own time (with
    `prior_geom`) held in RTN, else ref's, with ref's attitude. A slow target is nearer this
    than a prior with a large velocity error (the 1 m/s of Table 3 moves the prior's position a
    metre a second). None when that position is not in front of the camera."""
    q, t = predicted_pose(ref, geom)
    if prior is not None and prior_geom is not None:
        _, t_p = predicted_pose(prior, prior_geom)
        rho = prior_geom.R_c_rtn.T @ (t_p + prior_geom.R_c_s @ prior_geom.r_cam_s)
        t = geom.R_c_rtn @ rho - geom.R_c_s @ geom.r_cam_s
    if not t[2] > 0:
        return None
    rest = initialize_state(ref.t, q, t, geom, rate_model=ref.rate_model)
    x = np.zeros(N_ERR)
    x[:6] = (rest.roe - ref.roe) * ref.a_ref
    x[6:9] = 0.0
    x[9:] = rest.omega_t - ref.omega_t
    return x


def _fit(ref, P0, fixes, W_sqrt, cfg, ini: InitiationConfig, x_start):
    """Levenberg-Marquardt on the MAP cost |L0 x|^2 + |r(x)|^2 from x_start (L0^T L0 =
    P0^-1). Returns (x, cost, J at x) with J the Jacobian of the stacked residuals."""
    w, V = np.linalg.eigh(0.5 * (P0 + P0.T))  # L0 = D^-1/2 V^T: robust when P0 spans 1e12
    L0 = (V / np.sqrt(np.maximum(w, 1e-300 + 1e-15 * w.max()))).T

    def evaluate(x, jac):
        r, J = _trajectory(ref, x, fixes, W_sqrt, cfg, ini.max_step_s, jac)
        return np.concatenate([L0 @ x, r]), (np.vstack([L0, J]) if jac else None)

    return levenberg_marquardt(
        evaluate, lambda x, dx: x + dx, np.asarray(x_start, float), ini.iterations
    )


def initiate(
    fixes: Sequence[PoseFix | LineFix],
    config: FilterConfig,
    prior: FilterState | None = None,
    inertia_prior: InertiaPrior | None = None,
    initiation: InitiationConfig | None = None,
    prior_geom: ServicerGeometry | None = None,
) -> Initiation:
    """Fit one trajectory to the fixes and return the filter state at the last fix.

    MAP cost over the error x (12,) at the first fix relative to a reference state:
    x^T P0^-1 x + sum_i |r_i(x)|^2, r_i the whitened residual of fix i (a PoseFix's pose, a
    LineFix's line normals) on the trajectory predicted from ref (+) x by the filter's own
    dynamics (`predict`). `prior` (an a-priori FilterState, e.g. from pose initialization with
    the paper's Table 3 errors) gives ref and P0; without it ref is the first fix (a PoseFix) at
    rest with a weak prior (`InitiationConfig`). Levenberg-Marquardt with central-difference
    sensitivities, over a window grown one fix at a time (each fit starts from the last, so the
    1 m/s a-priori velocity error of Table 3 never has to be absorbed over the whole window at
    once), from three starts (the prior; the target at rest where pose initialization saw it,
    with the prior's rate; the same without rate: `_at_rest`, with `prior_geom` the servicer
    geometry at the prior's time), the lowest cost kept. The
    posterior covariance (J^T J)^-1 at the first fix is carried to the last fix by `predict`,
    which adds the process noise. The inertia states (if any) keep the prior's, uncorrelated.
    ok = the residual chi-square (its dof = the number of scalar residuals) within its
    `confidence` bound.
    """
    ini = initiation or InitiationConfig()
    fixes = list(fixes)
    if len(fixes) < 2 or (prior is None and len(fixes) < 3):
        return Initiation(None, False, float("nan"), 0, f"{len(fixes)} fixes (too few)")
    ts = np.array([f.t for f in fixes])
    if np.any(np.diff(ts) <= 0):
        raise InputError("fixes must be in strictly increasing time order")
    if prior is None and not isinstance(fixes[0], PoseFix):
        raise InputError("initiation from line fixes needs an a-priori state (prior)")
    if prior is None and inertia_prior is None and config.estimates_inertia:
        raise InputError("initiation with filter.estimate_inertia needs an inertia_prior")
    W_sqrt = []
    for f in fixes:
        if isinstance(f, LineFix):
            W_sqrt.append(None)
            continue
        try:
            W_sqrt.append(np.linalg.cholesky(np.linalg.inv(0.5 * (f.cov + f.cov.T))).T)
        except np.linalg.LinAlgError:
            raise InputError(
                f"pose fix at t = {f.t:g} s: covariance not positive definite"
            ) from None
    ref, P0 = _reference_state(fixes[0], prior, config, ini, inertia_prior)
    best = None
    starts = [np.zeros(N_ERR)]
    rest = _at_rest(ref, fixes[0].geom, prior, prior_geom)
    if rest is not None:
        starts += [np.r_[rest[:9], np.zeros(3)], rest]  # at rest with the prior's rate; at rest
    for x_start in starts:
        x = x_start
        for m in range(1, len(fixes) + 1):
            x, cost, J = _fit(ref, P0, fixes[:m], W_sqrt[:m], config, ini, x)
        if best is None or cost < best[1]:
            best = (x, cost, J)
    x, cost, J = best
    dof = int(J.shape[0] - N_ERR)  # scalar residuals (the prior's 12 balance the 12 unknowns)
    try:
        P_post = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return Initiation(None, False, cost, dof, "the fit's normal matrix is singular")
    bound = float(chi2_dist.ppf(ini.confidence, dof))
    if not np.isfinite(cost) or cost > bound:
        return Initiation(
            None,
            False,
            cost,
            dof,
            f"fixes inconsistent with one trajectory: chi2 {cost:.1f} > {bound:.1f} ({dof} dof)",
        )
    P = ref.P.copy()
    P[:N_ERR, :N_ERR] = 0.5 * (P_post + P_post.T)
    P[:N_ERR, N_ERR:] = 0.0
    P[N_ERR:, :N_ERR] = 0.0
    s = replace(_apply12(ref, x), P=P)
    for i in range(1, len(fixes)):
        s = _propagate(s, fixes[i - 1].geom, fixes[i].t, config, ini.max_step_s)
    return Initiation(s, True, cost, dof)
