"""Multiplicative EKF on [ROE, q_s_t, omega_t] with a 12-state error [a*dROE, a_p, d_omega].

Pure functions `predict` / `update_lines` / `initialize_state` (filterpy style) and a thin
stateful `NavigationFilter`. References: Sharma & D'Amico (Eq. 10-29), Lefferts, Markley &
Shuster 1982 (MEKF), Tweddle & Saenz-Otero 2015 (a_p), Bucy & Joseph (Joseph form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from ..errors import InputError, as_array, check_fields
from ..orbits import MU_EARTH, KeplerianElements, roe_to_rtn_matrix
from ..rotations import (
    dcm_from_quat,
    quat_from_dcm,
    quat_from_mrp,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
)
from ..validation import (
    check_geometry,
    check_inertia_tensor,
    check_initial_pose,
    check_int,
    check_lines,
    check_predict,
    check_state,
)
from .adaptive import (
    AdaptiveNoise,
    adapt_after_update,
    new_adaptive_noise,
    propagate_sensitivities,
)
from .dynamics import (
    attitude_stm_and_noise,
    empirical_accel_sigma,
    impulse_maps,
    propagate_attitude_euler,
    propagate_state,
    translational_noise,
)
from .inertia import (
    N_INERTIA,
    InertiaPrior,
    apply_inertia_error,
    inertia_partials,
    inertia_tensor,
)
from .measurement import LineMeasurements, predict_normals

N_ERR = 12  # without the inertia states (N_ERR + N_INERTIA with them)
REJECT_REASONS = ("short", "degenerate", "gated", "invalid")
RATE_MODELS = ("inertial", "relative")
ATTITUDE_DYNAMICS = ("constant_rate", "euler")


@dataclass(frozen=True)
class FilterConfig:
    """Filter tuning. Noise densities are square roots of PSDs (continuous white noise).

    accel_noise_m_s2: translational white acceleration in RTN, m/s^2/sqrt(Hz): covers the
        unmodelled differential drag/SRP/geopotential (Keplerian or J2 dynamics).
    alpha_noise_euler_rad_s2: the same while the Euler model runs (it leaves only unmodelled
        torques and the inertia still being learnt; the adaptive scale inflates it as needed).
    alpha_noise_rad_s2: white angular acceleration, rad/s^2/sqrt(Hz): covers the variation of the
        relative angular velocity of a torque-free tumbling target (constant-omega model).
    gate_sigma: innovation gate on each scalar (|nu| / sqrt(S) above it -> rejected).
    min_length_px: lines shorter in the image are rejected (degenerate normals).
    min_sin_angle: sine of the angle between the rays to the two end-points below which a
        segment is treated as aligned with the line of sight (degenerate).
    dynamics: "keplerian" (paper Eq. 7) or "j2" (Koenig et al. 2017).
    iterations: measurement-update iterations (1 = EKF as in the paper, > 1 = iterated EKF).
    rate_model: "inertial" (default: the target's inertial rate is held constant and the
        servicer's known rate is taken out) or "relative" (the paper: the relative rate is held
        constant). Used by `initialize_state` callers; the state carries it.
    attitude_dynamics: "constant_rate" (the paper) or "euler" (beyond it: the inertial rate
        follows Euler's torque-free equations with `inertia_kg_m2`; needs rate_model
        "inertial"). Worth it when the filter must coast (eclipse, outages) on a target whose
        inertia is known, e.g. from its CAD model; only the ratios of the moments matter.
    inertia_kg_m2: the target's inertia for "euler" when it is NOT estimated: 3 principal
        moments (T = principal axes) or the 3x3 tensor in T axes (any scale).
    estimate_inertia: with "euler", estimate the inertia up to scale (5 states: two log
        second-moment ratios and the principal axes, `navigation.inertia`); the prior is given
        to `initialize_state(inertia_prior=...)`. The state then has 17 error components.
    inertia_walk: random-walk density of the 5 inertia states (1/sqrt(s)): keeps them
        adaptable (default 3e-3: 18 % of a ratio per hour). It stands for what a first-order
        EKF over-counts while it learns the inertia from a prior tens of percent and degrees
        off (docs/navigation.md, "Over-confident inertia"): on 24 random tumbles of random
        inertia (products included) 3e-4 left 5 runs failed and 10 with the attitude inside
        3-sigma less than 90 % of the last 1000 s; 3e-3 left 1 failed and 3 below 90 %.
    adaptive_noise: scale the translational and rotational process noise by factors estimated
        on line from the innovations (`navigation.adaptive`, recursive maximum likelihood),
        within [adapt_min, adapt_max] of the nominal densities above, with memory adapt_time_s.
    fading_probability: a fading-memory test before each line update (0 = off): when the
        innovations of the lines that pass the gates at the prior are too large for the
        predicted covariance (nu^T S^-1 nu above the chi-square quantile of this probability,
        S = H P H^T + R over all their scalars), the prior covariance of the pose, rate and ROE
        is scaled by the factor lambda > 1 that makes nu^T (lambda H P H^T + R)^-1 nu equal its
        expectation (the number of scalars): the adaptive fading factor of Xia, Rao, Ying &
        Shen 1994 ("Adaptive fading Kalman filter with an application", Automatica 30(8)) with
        the chi-square detection of Ozbek & Efe 2004, over all but the worst line
        (`fading_factor`). It reacts in one epoch where the recursive noise adaptation needs
        minutes. `fading_max` caps lambda per epoch (the
        inflation reaches the directions the lines do not see, the velocity, too: uncapped, one
        epoch of a stand-in initiation's cm/s velocity error gave lambda 1000 and a 0.6 m
        position sigma, and the track was declared lost; large innovations that persist still
        compound, epoch after epoch).
    inertia_excitation_deg: with estimated inertia, Euler's equations are used (and the
        inertia states updated) only while the tumble excites them: the angle between the
        estimated rate and angular momentum (body axes) rises above this (and the rate is known
        to 5 % of its size); it falls back below 60 % of it for the constant inertial-rate
        model, exact for a spin about a principal axis, while the inertia states are held as
        "consider" states (Schmidt-Kalman: value and variance kept). Without it an EKF on a
        near-pure spin, where the ratios are unobservable, invents information about them from
        its own linearisation (measured on roe3: ratios 70 % off with 3 % sigma, and a worse
        attitude than the constant-rate model). 0 = always Euler.
    line_scale_sigma: 1-sigma (a fraction of the range) of an error common to all the lines of
        one update: the image as if the target were at (1 + s) times its range, s ~ N(0,
        sigma^2), estimated with the pose in that update and then marginalised (equivalent to
        a line noise correlated across the lines of a frame through the range; `_scale_prior`).
        Real edge detection has such errors and they drift slowly (measured in the image loop:
        the one-frame range at the true pose wanders by 0.1-0.3 % of the range over ~10 s);
        taken as independent frame to frame, sigma is their white-equivalent level
        (`navigation.image_loop_params.ImageLoopParams.line_bias_*`). 0 (simulated lines,
        whose noise is white) = off.
    empirical_accel: estimate an empirical differential acceleration of the target w.r.t.
        the servicer (3 states, RTN, m/s^2) as a first-order Gauss-Markov process of
        correlation time `empirical_accel_time_s`: the reduced-dynamics approach of orbit
        determination (Wu, Yunck & Thornton 1991, J. Guid. Control Dyn. 14(1); Montenbruck &
        Gill, "Satellite Orbits", 8.1.3). It is what the Keplerian / J2 ROE model lacks:
        differential drag and SRP of two bodies with different ballistic coefficients. Its
        1-sigma follows the chief's altitude (`dynamics.empirical_accel_sigma`):
        `empirical_accel_floor_m_s2` + 0.5 rho v^2 `empirical_accel_ballistic_m2_kg`, rho the
        Harris-Priester density at the bulge's apex (an upper envelope, no epoch needed).
        Without it a white noise cannot follow a persistent acceleration and the range leaves
        its 3-sigma bounds at low altitude (measured at 322 km: 41 % of the last 1000 s inside
        3-sigma, 0.23 m rms; docs/navigation.md, "Empirical acceleration"). The three states
        are appended after the others when `predict` first sees a state without them.
    empirical_accel_time_s: correlation time of that acceleration (s).
    empirical_accel_floor_m_s2: its 1-sigma where there is no air (differential SRP: 1e-8
        m/s^2 is a 0.002 m^2/kg difference of Cr A/m at 4.6e-6 N/m^2).
    empirical_accel_ballistic_m2_kg: the differential ballistic coefficient |Cd A/m| (target
        minus servicer) the drag part is scaled with (Tango against the PRISMA-like servicer:
        0.0145).
    gravity_gradient: the Euler model includes the gravity-gradient torque of a point-mass
        Earth, 3 mu / r^3 r x J r at the chief's radius (`gravity_gradient_input`); it needs only
        the inertia's shape, which the filter has (docs/navigation.md, "Gravity-gradient
        torque"). The constant-rate fallback stays torque-free.
    """

    accel_noise_m_s2: float = 5e-6
    alpha_noise_rad_s2: float = 1e-4
    alpha_noise_euler_rad_s2: float = 3e-5
    gate_sigma: float = 5.0
    min_length_px: float = 15.0
    min_sin_angle: float = 2e-3
    dynamics: str = "keplerian"
    iterations: int = 10
    rate_model: str = "inertial"
    attitude_dynamics: str = "constant_rate"
    inertia_kg_m2: tuple | None = None
    estimate_inertia: bool = False
    inertia_walk: float = 3e-3
    adaptive_noise: bool = False
    adapt_time_s: float = 300.0
    adapt_min: float = 1.0
    adapt_max: float = 1e3
    inertia_excitation_deg: float = 2.0
    fading_probability: float = 0.0
    fading_max: float = 10.0
    line_scale_sigma: float = 0.0
    gravity_gradient: bool = False
    empirical_accel: bool = False
    empirical_accel_time_s: float = 1000.0
    empirical_accel_floor_m_s2: float = 1e-8
    empirical_accel_ballistic_m2_kg: float = 0.02

    def __post_init__(self):
        check_fields(
            self,
            (
                "accel_noise_m_s2",
                "alpha_noise_rad_s2",
                "alpha_noise_euler_rad_s2",
                "gate_sigma",
                "min_length_px",
                "min_sin_angle",
                "inertia_walk",
                "inertia_excitation_deg",
                "line_scale_sigma",
                "empirical_accel_floor_m_s2",
                "empirical_accel_ballistic_m2_kg",
            ),
            "filter",
        )
        check_fields(self, ("empirical_accel_time_s",), "filter", positive=True)
        check_fields(self, ("adapt_time_s", "adapt_min", "adapt_max"), "filter", positive=True)
        if self.adapt_min > 1.0 or self.adapt_max < 1.0:
            raise InputError(
                f"filter.adapt_min <= 1 <= filter.adapt_max needed, got {self.adapt_min}, "
                f"{self.adapt_max}"
            )
        check_fields(self, ("gate_sigma",), "filter", positive=True)
        check_fields(self, ("fading_probability", "fading_max"), "filter")
        if not 0.0 <= self.fading_probability < 1.0 or self.fading_max < 1.0:
            raise InputError(
                "filter.fading_probability must be in [0, 1) and filter.fading_max >= 1, got "
                f"{self.fading_probability}, {self.fading_max}"
            )
        object.__setattr__(
            self, "iterations", check_int(self.iterations, "filter.iterations", ge=1)
        )
        if self.rate_model not in RATE_MODELS:
            raise InputError(
                f"filter.rate_model must be one of {RATE_MODELS}, got {self.rate_model!r}"
            )
        if self.dynamics not in ("keplerian", "j2"):
            raise InputError(f"filter.dynamics must be 'keplerian' or 'j2', got {self.dynamics!r}")
        if self.attitude_dynamics not in ATTITUDE_DYNAMICS:
            raise InputError(
                f"filter.attitude_dynamics must be one of {ATTITUDE_DYNAMICS}, "
                f"got {self.attitude_dynamics!r}"
            )
        if self.attitude_dynamics == "euler":
            if self.rate_model != "inertial":
                raise InputError('filter.attitude_dynamics "euler" needs rate_model "inertial"')
            if self.inertia_kg_m2 is None and not self.estimate_inertia:
                raise InputError(
                    'filter.attitude_dynamics "euler" needs filter.inertia_kg_m2 or '
                    "estimate_inertia"
                )
        if self.inertia_kg_m2 is not None:
            object.__setattr__(
                self, "inertia_kg_m2", _checked_inertia(self.inertia_kg_m2, "filter.inertia_kg_m2")
            )

    @property
    def estimates_inertia(self) -> bool:
        """Whether the filter carries inertia states (the Euler model with estimate_inertia):
        a state started without a prior state then needs an InertiaPrior."""
        return self.attitude_dynamics == "euler" and self.estimate_inertia

    @property
    def inertia_tensor(self) -> np.ndarray | None:
        """The fixed inertia (3, 3) in T axes (None when not given)."""
        if self.inertia_kg_m2 is None:
            return None
        J = np.asarray(self.inertia_kg_m2, dtype=float)
        return np.diag(J) if J.shape == (3,) else J


def _checked_inertia(value, name: str) -> tuple:
    """3 principal moments or a 3x3 tensor, finite, symmetric, positive definite, triangle
    inequality; returned as (nested) tuples."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {value!r}") from exc
    if arr.shape not in ((3,), (3, 3)) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be 3 finite principal moments or a 3x3 tensor, got {value}")
    if arr.shape == (3,) and np.any(arr <= 0):
        raise InputError(f"{name} must be > 0, got {value}")
    check_inertia_tensor(np.diag(arr) if arr.shape == (3,) else arr, name)
    if arr.shape == (3,):
        return tuple(float(x) for x in arr)
    return tuple(tuple(float(x) for x in row) for row in arr)


@dataclass(frozen=True)
class ServicerGeometry:
    """What the servicer knows about itself at one time: its orbit (chief of the ROE, e.g. from
    GPS), its attitude with respect to RTN and the camera mounting.

    chief: servicer osculating Keplerian elements.
    R_c_rtn: (3,3) RTN -> camera. R_c_s: (3,3) servicer body -> camera.
    r_cam_s: (3,) camera centre in servicer body axes relative to the servicer CM (m).
    omega_s: (3,) servicer inertial angular velocity in servicer axes (rad/s, from its gyros or
        attitude control); used by the "inertial" rate model.
    """

    chief: KeplerianElements
    R_c_rtn: np.ndarray
    R_c_s: np.ndarray = field(default_factory=lambda: np.eye(3))
    r_cam_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    omega_s: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @cached_property
    def roe_map(self) -> np.ndarray:
        """M (6,6): [rho_rtn; rho_dot_rtn] = M roe at this time (computed once)."""
        return roe_to_rtn_matrix(self.chief)


@dataclass(frozen=True)
class FilterState:
    """Filter state at time t: roe (6,) dimensionless, q_s_t (4,), omega_t (3,) rad/s in target
    axes, P (12,12) covariance of [a_ref*dROE (m), a_p (rad), d_omega (rad/s)]; with the inertia
    estimated also inertia_l (2,) and q_t_p (4,) (`navigation.inertia`) and P (17, 17) with
    [dl (2), theta (3, rad)] appended; `adapt` the adaptive-noise state (or None);
    `accel_rtn` (3,) the empirical differential acceleration (m/s^2, RTN;
    FilterConfig.empirical_accel), its 3 error states last in P.

    rate_model "relative" (the paper): omega_t is the rate of T relative to S, held constant.
    rate_model "inertial": omega_t is T's inertial rate, held constant, and the servicer's own
    known rate (ServicerGeometry.omega_s) is taken out exactly, so a target spinning steadily in
    inertial space needs no process noise to follow the servicer's rotation (an RTN-pointing
    servicer turns at the orbit rate, which makes the relative rate of a tumbling target vary).
    """

    t: float
    roe: np.ndarray
    q_s_t: np.ndarray
    omega_t: np.ndarray
    P: np.ndarray
    a_ref: float
    rate_model: str = "relative"
    inertia_l: np.ndarray | None = None
    q_t_p: np.ndarray | None = None
    adapt: AdaptiveNoise | None = None
    euler_active: bool = False
    accel_rtn: np.ndarray | None = None

    @property
    def n_err(self) -> int:
        """Length of the error state: 12, 17 with the inertia states, 3 more with the empirical
        acceleration."""
        return self.P.shape[0]

    @property
    def inertia_slice(self) -> slice | None:
        """Where the inertia error states are in P (None without them)."""
        return None if self.inertia_l is None else slice(N_ERR, N_ERR + N_INERTIA)

    @property
    def accel_slice(self) -> slice | None:
        """Where the empirical-acceleration error states are in P (the last 3; None without)."""
        return None if self.accel_rtn is None else slice(self.n_err - 3, self.n_err)

    @property
    def inertia(self) -> np.ndarray | None:
        """The estimated inertia tensor (3, 3) in T axes up to scale (None if not estimated)."""
        if self.inertia_l is None:
            return None
        return inertia_tensor(self.inertia_l, self.q_t_p)


@dataclass
class UpdateStats:
    """Diagnostics of one measurement update (never printed by the library)."""

    used: int = 0
    rejected: dict = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    nis: list = field(default_factory=list)
    fading: float = 1.0  # the fading factor applied to the prior (FilterConfig.fading_*)
    # log of the predictive density of the lines (first, prior-linearised pass): the sum over
    # scalar updates of -(nu^2 / S + ln(2 pi S)) / 2 (the chain rule: the joint Gaussian
    # density of the accepted lines), each gated line at its gate, -(2 g^2 + ln det(2 pi S))/2
    log_likelihood: float = 0.0

    @property
    def n_rejected(self) -> int:
        return sum(self.rejected.values())


# ---------------------------------------------------------------------------------------------
def _position_map(geom: ServicerGeometry, a_ref: float):
    """(T_pos (3,6) mapping a_ref*dROE -> rho_rtn, full 6x6 map M for dimensionless ROE)."""
    M = geom.roe_map
    return M[:3] / a_ref, M


def predicted_pose(state: FilterState, geom: ServicerGeometry):
    """(q_c_t, t_c): the target's pose in the camera from the state (Eq. 20-23)."""
    rho = geom.roe_map[:3] @ state.roe
    t_c = geom.R_c_rtn @ rho - geom.R_c_s @ geom.r_cam_s
    R_c_t = geom.R_c_s @ dcm_from_quat(state.q_s_t)
    return quat_from_dcm(R_c_t), t_c


def pose_sigma_camera(state: FilterState, geom: ServicerGeometry):
    """1-sigma of the position (m, camera axes) and of the attitude (rad, about camera axes)."""
    T_pos, _ = _position_map(geom, state.a_ref)
    A = geom.R_c_rtn @ T_pos
    P_pos = A @ state.P[:6, :6] @ A.T
    R_c_t = geom.R_c_s @ dcm_from_quat(state.q_s_t)
    P_att = R_c_t @ state.P[6:9, 6:9] @ R_c_t.T
    return np.sqrt(np.clip(np.diag(P_pos), 0, None)), np.sqrt(np.clip(np.diag(P_att), 0, None))


def pose_jacobian_camera(state: FilterState, geom: ServicerGeometry) -> np.ndarray:
    """(6, n_err) map from the error state to [t_c (m), rotation about camera axes (rad)]
    (left perturbation R_c_t <- exp([dw]x) R_c_t): dt_c = R_c_rtn T_pos dROE, dw = R_c_t a_p."""
    T_pos, _ = _position_map(geom, state.a_ref)
    J = np.zeros((6, state.n_err))
    J[:3, :6] = geom.R_c_rtn @ T_pos
    J[3:, 6:9] = geom.R_c_s @ dcm_from_quat(state.q_s_t)
    return J


def pose_covariance_camera(state: FilterState, geom: ServicerGeometry) -> np.ndarray:
    """(6,6) covariance of [t_c (m), attitude error about camera axes (rad)]."""
    J = pose_jacobian_camera(state, geom)
    return J @ state.P @ J.T


def add_pose_offset_covariance(state: FilterState, geom: ServicerGeometry, Q_c) -> FilterState:
    """The state with the covariance Q_c (6, 6) of a pose offset [t_c (m), rotation about
    camera axes (rad)] added: the position offset at rest (dROE = a_ref M^-1 [R_rtn_c dt; 0],
    the relative velocity unchanged), the rotation as an attitude error (a_p = R_t_c dw), the
    rates untouched. pose_covariance_camera grows by exactly Q_c. For an error common to every
    fix of a batch (a symmetric rival's: the model's asymmetry), which the batch cannot
    average down."""
    Q_c = np.asarray(Q_c, float)
    G = np.zeros((state.n_err, 6))
    G[:6, :3] = state.a_ref * np.linalg.solve(geom.roe_map, np.eye(6))[:, :3] @ geom.R_c_rtn.T
    G[6:9, 3:] = (geom.R_c_s @ dcm_from_quat(state.q_s_t)).T
    return replace(state, P=state.P + G @ Q_c @ G.T)


def add_pose_rate_covariance(state: FilterState, geom: ServicerGeometry, Q_rate_c) -> FilterState:
    """The state with the covariance Q_rate_c (6, 6) of a pose *rate* offset [dt_c/dt (m/s),
    rotation rate about camera axes (rad/s)] added: the relative velocity (dROE = a_ref M^-1
    [0; R_rtn_c dv], the position unchanged at this time) and the target's rate (d_omega =
    R_t_c dw, the frame's own rotation neglected), the pose untouched: the companion of
    `add_pose_offset_covariance` for an error common to a batch's fixes that may drift over
    its span (a symmetric rival's asymmetry changes as the view turns)."""
    Q = np.asarray(Q_rate_c, float)
    G = np.zeros((state.n_err, 6))
    G[:6, :3] = state.a_ref * np.linalg.solve(geom.roe_map, np.eye(6))[:, 3:] @ geom.R_c_rtn.T
    G[9:12, 3:] = (geom.R_c_s @ dcm_from_quat(state.q_s_t)).T
    return replace(state, P=state.P + G @ Q @ G.T)


# ---------------------------------------------------------------------------------------------
def initialize_state(
    t: float,
    q_c_t,
    t_c,
    geom: ServicerGeometry,
    v_c=None,
    omega_c=None,
    sigma_pos_c=(0.1, 0.1, 0.1),
    sigma_att_c=np.deg2rad([1, 1, 10]),
    sigma_vel_c=(1.0, 1.0, 1.0),
    sigma_omega_c=np.deg2rad([0.6] * 3),
    rate_model: str = "inertial",
    inertia_prior: InertiaPrior | None = None,
) -> FilterState:
    """Filter state and covariance from a pose (q_c_t, t_c) plus velocity guesses.

    v_c: relative velocity of the target, RTN-frame derivative expressed in camera axes (m/s);
    omega_c: angular velocity of T wrt S expressed in camera axes (rad/s). Uncertainties are
    1-sigma per camera axis. ROE = M^-1 [rho; rho_dot] and P_roe = M^-1 P_rtn M^-T (exact
    first-order inverse, not the near-circular closed form). With rate_model "inertial" the
    state's rate is omega_rel + R_t_s omega_s (the servicer's rate from `geom`).
    `inertia_prior` adds the 5 inertia states with their prior (needed by
    FilterConfig.estimate_inertia; the adaptive-noise state is created by `predict`).
    """
    if rate_model not in RATE_MODELS:
        raise InputError(f"rate_model must be one of {RATE_MODELS}, got {rate_model!r}")
    check_initial_pose(t, t_c)
    check_geometry(geom)
    q_c_t = quat_normalize(as_array(q_c_t, (4,), "q_c_t"), "q_c_t")
    t_c = as_array(t_c, (3,), "t_c")
    v_c = np.zeros(3) if v_c is None else as_array(v_c, (3,), "v_c")
    omega_c = np.zeros(3) if omega_c is None else as_array(omega_c, (3,), "omega_c")
    sig = {
        k: as_array(v, (3,), k)
        for k, v in dict(
            sigma_pos_c=sigma_pos_c,
            sigma_att_c=sigma_att_c,
            sigma_vel_c=sigma_vel_c,
            sigma_omega_c=sigma_omega_c,
        ).items()
    }
    if any(np.any(v <= 0) for v in sig.values()):
        raise InputError("initial uncertainties must be > 0")
    R_rtn_c = geom.R_c_rtn.T
    rho = R_rtn_c @ (t_c + geom.R_c_s @ geom.r_cam_s)
    rho_dot = R_rtn_c @ v_c
    M = geom.roe_map
    roe = np.linalg.solve(M, np.concatenate([rho, rho_dot]))
    a_ref = geom.chief.a
    P_rtn = np.zeros((6, 6))
    P_rtn[:3, :3] = R_rtn_c @ np.diag(sig["sigma_pos_c"] ** 2) @ R_rtn_c.T
    P_rtn[3:, 3:] = R_rtn_c @ np.diag(sig["sigma_vel_c"] ** 2) @ R_rtn_c.T
    Minv = np.linalg.inv(M) * a_ref
    R_s_c = geom.R_c_s.T
    R_c_t = dcm_from_quat(q_c_t)
    q_s_t = quat_from_dcm(R_s_c @ R_c_t)
    R_t_c = R_c_t.T
    P = np.zeros((N_ERR, N_ERR))
    P[:6, :6] = Minv @ P_rtn @ Minv.T
    P[6:9, 6:9] = R_t_c @ np.diag(sig["sigma_att_c"] ** 2) @ R_t_c.T
    P[9:, 9:] = R_t_c @ np.diag(sig["sigma_omega_c"] ** 2) @ R_t_c.T
    omega_t = R_t_c @ omega_c
    if rate_model == "inertial":
        omega_t = omega_t + dcm_from_quat(q_s_t).T @ geom.omega_s
    l = q_t_p = None
    if inertia_prior is not None:
        l, q_t_p, P_in = inertia_prior.mean_and_covariance()
        P_full = np.zeros((N_ERR + N_INERTIA,) * 2)
        P_full[:N_ERR, :N_ERR] = P
        P_full[N_ERR:, N_ERR:] = P_in
        P = P_full
    return FilterState(
        t=float(t),
        roe=roe,
        q_s_t=q_s_t,
        omega_t=omega_t,
        P=0.5 * (P + P.T),
        a_ref=a_ref,
        rate_model=rate_model,
        inertia_l=l,
        q_t_p=q_t_p,
    )


def carry_inertia(new: FilterState, old: FilterState | None) -> FilterState:
    """`new` (a re-initialised state) keeping what `old` learnt of the target's inertia and of
    the process noise: a track reset does not change the body (its inertia states and their
    covariance block, the Euler flag and the adaptive-noise scales are copied), nor the
    differential acceleration (the empirical-acceleration states, copied the same way)."""
    if old is None:
        return new
    kw = {}
    if old.n_err > N_ERR:
        P = np.zeros((old.n_err, old.n_err))
        P[:N_ERR, :N_ERR] = new.P[:N_ERR, :N_ERR]
        P[N_ERR:, N_ERR:] = old.P[N_ERR:, N_ERR:]
        kw["P"] = P
    if old.inertia_l is not None:
        kw.update(inertia_l=old.inertia_l.copy(), q_t_p=old.q_t_p.copy())
        kw["euler_active"] = old.euler_active
    if old.accel_rtn is not None:
        kw["accel_rtn"] = old.accel_rtn.copy()
    if old.adapt is not None:
        a = old.adapt
        kw["adapt"] = AdaptiveNoise(a.log_scale.copy(), a.info.copy(), np.zeros_like(a.dP), a.t)
    return replace(new, **kw) if kw else new


def with_empirical_accel(state: FilterState, sigma_m_s2: float) -> FilterState:
    """`state` with the 3 empirical-acceleration states appended (mean 0, 1-sigma
    `sigma_m_s2` per RTN axis, uncorrelated); the adaptive-noise sensitivities are padded."""
    if state.accel_rtn is not None:
        return state
    n = state.n_err
    P = np.zeros((n + 3, n + 3))
    P[:n, :n] = state.P
    P[n:, n:] = np.eye(3) * float(sigma_m_s2) ** 2
    adapt = state.adapt
    if adapt is not None:
        dP = np.zeros((adapt.dP.shape[0], n + 3, n + 3))
        dP[:, :n, :n] = adapt.dP
        adapt = AdaptiveNoise(adapt.log_scale, adapt.info, dP, adapt.t)
    return replace(state, P=P, accel_rtn=np.zeros(3), adapt=adapt)


def relative_rate(state: FilterState, geom: ServicerGeometry) -> np.ndarray:
    """Angular velocity of T relative to S in target axes (rad/s), whatever the rate model."""
    if state.rate_model == "relative":
        return state.omega_t
    return state.omega_t - dcm_from_quat(state.q_s_t).T @ geom.omega_s


def predict(state: FilterState, geom, dt: float, config: FilterConfig) -> FilterState:
    """Time update over dt (s). `geom`: the ServicerGeometry at the start of the step (its chief
    and, for the inertial rate model, its angular velocity; a bare KeplerianElements means a
    servicer at rest in inertial space)."""
    if isinstance(geom, KeplerianElements):
        geom = ServicerGeometry(chief=geom, R_c_rtn=np.eye(3))
    dt = check_predict(state, geom, dt)  # finite inputs, bounded step (spacepose.validation)
    if dt == 0:
        return state
    if config.empirical_accel and state.accel_rtn is None:
        state = with_empirical_accel(state, empirical_accel_sigma(geom.chief, config))
    new, Phi, Q_units = transition(state, geom, dt, config)
    n = state.n_err
    lam = np.ones(2) if state.adapt is None else state.adapt.scale
    Q = lam[0] * Q_units[0] + lam[1] * Q_units[1]
    if state.inertia_slice is not None:
        si = state.inertia_slice
        Q[si, si] += np.eye(N_INERTIA) * (config.inertia_walk**2 * dt)
    P_new = Phi @ state.P @ Phi.T + Q
    adapt = state.adapt
    if adapt is None and config.adaptive_noise:
        adapt = new_adaptive_noise(n, state.t)
    if adapt is not None:
        adapt = propagate_sensitivities(adapt, Phi, Q_units)
    return replace(new, P=0.5 * (P_new + P_new.T), adapt=adapt)


def gravity_gradient_input(geom: ServicerGeometry) -> tuple[float, np.ndarray]:
    """(3 mu / r^3, the unit radial in servicer axes) at the chief, for the gravity-gradient
    torque of `dynamics.propagate_attitude_euler` (the target is metres from the chief: its
    own radius and radial differ by ~1e-6)."""
    r_s = geom.R_c_s.T @ geom.R_c_rtn[:, 0]
    return 3.0 * MU_EARTH / geom.chief.radius**3, r_s / np.linalg.norm(r_s)


def transition(state: FilterState, geom: ServicerGeometry, dt: float, config: FilterConfig):
    """The mean over dt and the error-state transition: (state with the propagated mean and the
    old P, Phi (n, n), the unit process noises Q_units (2, n, n) of the translational and
    rotational sources). No input checks (`predict` makes them); used alone by batch fits
    (`navigation.initiation`) that chain Phi instead of propagating covariances."""
    chief = geom.chief
    n = state.n_err
    euler_active = state.euler_active
    roe, q, Phi_roe = propagate_state(
        state.roe, state.q_s_t, state.omega_t, chief, dt, config.dynamics
    )
    omega = state.omega_t
    if config.attitude_dynamics == "euler":
        if state.rate_model != "inertial":
            raise InputError('attitude_dynamics "euler" needs a state with rate_model "inertial"')
        euler_active = _euler_active(state, config) if state.inertia_l is not None else True
    else:
        euler_active = False
    alpha = config.alpha_noise_euler_rad_s2 if euler_active else config.alpha_noise_rad_s2
    # the error dynamics F = [[-[w x], I], [0, 0]] hold with w = omega_t in both rate models
    # (inertial: -[w_rel x] a - [(R_t_s w_s) x] a = -[w_t x] a; docs/navigation.md)
    Phi6, Q_att = attitude_stm_and_noise(state.omega_t, dt, alpha**2)
    Phi_att = np.eye(n - 6)
    Phi_att[:6, :6] = Phi6
    if config.attitude_dynamics == "euler":
        # Q_att stays the constant-rate one (J(w) dt ~ 1e-3: a second-order change of Q)
        gg_s = gravity_gradient_input(geom) if config.gravity_gradient and euler_active else None
        if state.inertia_l is not None:
            if euler_active:
                J = inertia_tensor(state.inertia_l, state.q_t_p)
                dJ = inertia_partials(state.inertia_l, state.q_t_p)
                q, omega, Phi_att = propagate_attitude_euler(
                    state.q_s_t, state.omega_t, J, dt, dJ=dJ, gg_s=gg_s
                )
        elif config.estimate_inertia:
            raise InputError(
                "filter.estimate_inertia needs a state with inertia states "
                "(initialize_state(..., inertia_prior=...))"
            )
        else:
            q, omega, Phi_att[:6, :6] = propagate_attitude_euler(
                state.q_s_t, state.omega_t, config.inertia_tensor, dt, gg_s=gg_s
            )
    if state.rate_model == "inertial" and np.any(geom.omega_s):
        # q_s_t(t+dt) = exp(-w_s dt) * q_s_t * exp(w_t dt): the servicer turns under the target
        q = quat_multiply(quat_from_rotvec(-geom.omega_s * dt), q)
    accel = state.accel_rtn
    G01 = None if accel is None else impulse_maps(chief, dt, state.a_ref, M=geom.roe_map)
    Q_roe = translational_noise(
        chief, Phi_roe, dt, config.accel_noise_m_s2**2, state.a_ref, M=geom.roe_map, G01=G01
    )
    Phi = np.zeros((n, n))
    Phi[:6, :6] = Phi_roe
    n_att = (
        n if state.accel_rtn is None else state.accel_slice.start
    ) - 6  # attitude, rate, inertia
    Phi[6 : 6 + n_att, 6 : 6 + n_att] = Phi_att[:n_att, :n_att]
    Q_units = np.zeros((2, n, n))
    Q_units[0, :6, :6] = Q_roe
    Q_units[1, 6:12, 6:12] = Q_att
    if accel is not None:
        B, decay = empirical_accel_map(chief, Phi_roe, dt, state.a_ref, config, G01=G01)
        sa = state.accel_slice
        roe = roe + B @ accel / state.a_ref
        accel = decay * accel
        Phi[:6, sa] = B
        Phi[sa, sa] = decay * np.eye(3)
        sig = empirical_accel_sigma(chief, config)
        Q_units[0, sa, sa] = np.eye(3) * sig**2 * (1 - decay**2)
    new = replace(
        state,
        t=state.t + dt,
        roe=roe,
        q_s_t=quat_normalize(q),
        omega_t=omega,
        euler_active=euler_active,
        accel_rtn=accel,
    )
    return new, Phi, Q_units


def empirical_accel_map(
    chief, Phi_roe, dt: float, a_ref: float, config: FilterConfig, M=None, G01=None
):
    """(B (6, 3), decay): the change of a_ref*dROE over [t, t + dt] per unit RTN acceleration
    u(t) decaying as exp(-(s - t)/tau), B = int Phi(t+dt, s) Gamma(s) exp(-(s-t)/tau) ds by the
    trapezoidal rule (the impulse map Gamma at both ends, `dynamics.impulse_maps`, as
    `translational_noise`; `G01` if already computed), and decay = exp(-dt/tau). The
    acceleration's own noise within the step enters the ROE at third order in dt and is left
    out."""
    decay = float(np.exp(-dt / config.empirical_accel_time_s))
    G0, G1 = G01 if G01 is not None else impulse_maps(chief, dt, a_ref, M)
    return 0.5 * dt * (Phi_roe @ G0 + decay * G1), decay


def measurement_jacobian(state: FilterState, geom: ServicerGeometry, p1_t, p2_t, scale=None):
    """Modelled normals N (K,3), dN/dx_err (K,3,n_err), image-independent degeneracy
    sin(angle). With `scale` (a float s, FilterConfig.line_scale_sigma) the lines are modelled
    at the position (1 + s) t_c and dN/ds is appended as a last column (K,3,n_err+1)."""
    T_pos, _ = _position_map(geom, state.a_ref)
    R_c_t = geom.R_c_s @ dcm_from_quat(state.q_s_t)
    t_c = geom.R_c_rtn @ (geom.roe_map[:3] @ state.roe) - geom.R_c_s @ geom.r_cam_s
    t_lines = t_c if scale is None else (1.0 + float(scale)) * t_c
    N, dN1, dN2, _, _, sin_angle = predict_normals(R_c_t, t_lines, p1_t, p2_t)
    dP_droe = geom.R_c_rtn @ T_pos  # (3,6), the same for both end-points
    # body-frame (right) error: R_true = R_ref (I + [a x]) -> dP/da = -R_c_t [B x]
    dP1_da = -np.einsum("ij,kjl->kil", R_c_t, _skew_rows(p1_t))
    dP2_da = -np.einsum("ij,kjl->kil", R_c_t, _skew_rows(p2_t))
    n = state.n_err
    H = np.zeros((len(N), 3, n if scale is None else n + 1))
    H[:, :, :6] = (1.0 if scale is None else 1.0 + float(scale)) * (dN1 + dN2) @ dP_droe
    H[:, :, 6:9] = dN1 @ dP1_da + dN2 @ dP2_da
    if scale is not None:
        H[:, :, n] = (dN1 + dN2) @ t_c
    return N, H, sin_angle


def _skew_rows(v):
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def _apply_error(state: FilterState, x: np.ndarray) -> FilterState:
    """State with the error vector x folded in (the MEKF reset)."""
    q = quat_normalize(quat_multiply(state.q_s_t, quat_from_mrp(x[6:9])))
    extra = {}
    if state.inertia_l is not None:
        l, q_t_p = apply_inertia_error(state.inertia_l, state.q_t_p, x[state.inertia_slice])
        extra = dict(inertia_l=l, q_t_p=q_t_p)
    if state.accel_rtn is not None:
        extra["accel_rtn"] = state.accel_rtn + x[state.accel_slice]
    return replace(
        state,
        roe=state.roe + x[:6] / state.a_ref,
        q_s_t=q,
        omega_t=state.omega_t + x[9:N_ERR],
        **extra,
    )


def _gate_d2(S2: np.ndarray, nu: np.ndarray):
    """Squared Mahalanobis distance nu^T S2^-1 nu of 2-D innovations (..., 2) with covariances
    (..., 2, 2), in closed form; inf where S2 is not positive definite (the per-line gate of
    `_sequential_pass` and `fading_factor`)."""
    det = S2[..., 0, 0] * S2[..., 1, 1] - S2[..., 0, 1] * S2[..., 1, 0]
    q = (
        S2[..., 1, 1] * nu[..., 0] ** 2
        - 2 * S2[..., 0, 1] * nu[..., 0] * nu[..., 1]
        + S2[..., 0, 0] * nu[..., 1] ** 2
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(det > 0, q / np.where(det > 0, det, 1.0), np.inf)


def _sequential_pass(
    prior: FilterState,
    geom: ServicerGeometry,
    meas: LineMeasurements,
    config: FilterConfig,
    x_lin: np.ndarray,
    accept: np.ndarray | None,
    records: list | None = None,
):
    """One pass of sequential scalar updates from the prior, linearised at prior (+) x_lin.

    Measurement k, row j: z = e_kj . (s n_k - N_k(x_lin)) + h_kj x_lin  (IEKF form; with
    x_lin = 0 it is the plain EKF update). `accept` fixes which lines are used (None: decide
    here with the gates). `records` (a list) receives (h, K, S, nu) of every scalar update.
    With FilterConfig.line_scale_sigma the error x, x_lin and P carry the update's range-scale
    error as a last component (`_scale_prior`). Returns (x, P, accepted mask, stats).
    """
    n0 = prior.n_err
    lin = prior if not np.any(x_lin[:n0]) else _apply_error(prior, x_lin[:n0])
    P = _scale_prior(prior.P, config)
    n = len(P)
    scale = None if n == n0 else float(x_lin[n0])
    N, H, sin_angle = measurement_jacobian(lin, geom, meas.model_p1_t, meas.model_p2_t, scale)
    stats = UpdateStats()
    consider = _consider_states(prior, config)
    x = np.zeros(n)
    eye = np.eye(n)
    gate2 = config.gate_sigma**2
    finite = np.isfinite(meas.normals_c).all(axis=1) & np.isfinite(meas.variances).all(axis=1)
    signs = np.where(np.einsum("ki,ki->k", meas.normals_c, N) >= 0, 1.0, -1.0)
    used = np.zeros(len(meas), bool)
    for k in range(len(meas)):
        if accept is not None:
            if not accept[k]:
                continue
        elif not finite[k]:
            stats.rejected["invalid"] += 1
            continue
        elif meas.length_px[k] < config.min_length_px:
            stats.rejected["short"] += 1
            continue
        elif sin_angle[k] < config.min_sin_angle:
            stats.rejected["degenerate"] += 1
            continue
        hk = meas.basis_c[k] @ H[k]  # (2,12) decorrelated rows
        # sign-aligned residual, shifted to the prior for the iterated form
        zk = meas.basis_c[k] @ (signs[k] * meas.normals_c[k] - N[k]) + hk @ x_lin
        var = meas.variances[k]
        if accept is None:
            # gate on the 2-D innovation of this line (chi-square, 2 dof) before using it
            S2 = hk @ P @ hk.T + np.diag(var)
            d2 = _gate_d2(S2, zk - hk @ x)
            if not d2 <= 2.0 * gate2:
                stats.rejected["gated"] += 1
                stats.log_likelihood -= gate2 + 0.5 * math.log(
                    max(np.linalg.det(2.0 * math.pi * S2), 1e-300)
                )
                continue
        for j in range(2):
            h = hk[j]
            Ph = P @ h
            S = h @ Ph + var[j]
            nu = zk[j] - h @ x
            Kg = Ph / S
            if consider is not None:
                Kg[consider] = 0.0  # Schmidt-Kalman: the Joseph form holds for any gain
            x = x + Kg * nu
            A = eye - np.outer(Kg, h)
            P = A @ P @ A.T + var[j] * np.outer(Kg, Kg)  # Joseph form: stays SPD
            stats.nis.append(nu * nu / S)
            stats.log_likelihood -= 0.5 * (nu * nu / S + math.log(2.0 * math.pi * S))
            if records is not None:
                records.append((h, Kg, S, nu))
        used[k] = True
        stats.used += 1
    return x, 0.5 * (P + P.T), used, stats


def _scale_prior(P: np.ndarray, config: FilterConfig) -> np.ndarray:
    """The prior covariance of an update, with the range-scale error of its lines appended
    (variance line_scale_sigma^2, uncorrelated with the state) when that option is on."""
    sig = float(config.line_scale_sigma)
    if sig <= 0.0:
        return P.copy()
    n = len(P)
    Pa = np.zeros((n + 1, n + 1))
    Pa[:n, :n] = P
    Pa[n, n] = sig * sig
    return Pa


def excitation_angle(state: FilterState) -> float:
    """Angle (rad) between the estimated rate and the angular momentum direction in body axes:
    0 for a spin about a principal axis (where the moment ratios are unobservable)."""
    w = state.omega_t
    h = state.inertia @ w
    den = np.linalg.norm(w) * np.linalg.norm(h)
    if den <= 0:
        return 0.0
    return float(np.arctan2(np.linalg.norm(np.cross(w, h)), w @ h))


def _euler_active(state: FilterState, config: FilterConfig) -> bool:
    """Whether the estimated-inertia Euler model runs in the next prediction (hysteresis:
    on above `inertia_excitation_deg` with the rate known to 5 %, off below 60 % of it)."""
    thr = np.deg2rad(config.inertia_excitation_deg)
    if thr <= 0:
        return True
    eps = excitation_angle(state)
    if state.euler_active:
        return eps >= 0.6 * thr
    sig_w = np.sqrt(np.max(np.diag(state.P)[9:12]))
    return eps >= thr and sig_w < 0.05 * np.linalg.norm(state.omega_t)


def _consider_states(state: FilterState, config: FilterConfig):
    """Indices of the error states held as consider parameters in this update (or None): the
    inertia states while the Euler model is off."""
    if state.inertia_l is None or state.euler_active:
        return None
    return np.arange(N_ERR, N_ERR + N_INERTIA)


def _map_cost(
    prior: FilterState,
    geom: ServicerGeometry,
    meas: LineMeasurements,
    used: np.ndarray,
    x: np.ndarray,
    P_inv: np.ndarray,
) -> float:
    """MAP cost x^T P^-1 x + sum_k |r_k(x)|^2_R of the error x for the accepted lines (x and
    P_inv with the range-scale error appended when it is on)."""
    n0 = prior.n_err
    lin = _apply_error(prior, x[:n0])
    scale = float(x[n0]) if len(x) > n0 else None
    N, _, _ = measurement_jacobian(lin, geom, meas.model_p1_t[used], meas.model_p2_t[used], scale)
    n = meas.normals_c[used]
    s = np.where(np.einsum("ki,ki->k", n, N) >= 0, 1.0, -1.0)
    r = np.einsum("kji,ki->kj", meas.basis_c[used], s[:, None] * n - N)
    return float(x @ P_inv @ x + np.sum(r * r / meas.variances[used]))


def _nonlinear_step(state: FilterState, geom: ServicerGeometry, x: np.ndarray) -> bool:
    """True when the correction x is large enough for relinearisation to matter: an attitude
    change above 0.2 deg or a position change above 0.2 % of the range (the normals' second-order
    terms then exceed ~1e-5 rad, a fraction of a pixel's worth)."""
    if np.linalg.norm(x[6:9]) > np.deg2rad(0.2):
        return True
    T_pos, _ = _position_map(geom, state.a_ref)
    rng = np.linalg.norm(geom.roe_map[:3] @ state.roe)
    return bool(np.linalg.norm(T_pos @ x[:6]) > 2e-3 * max(rng, 1e-3))


def _damped_iterations(
    prior: FilterState,
    geom: ServicerGeometry,
    meas: LineMeasurements,
    config: FilterConfig,
    used: np.ndarray,
    x_first: np.ndarray,
):
    """Damped iterated update: Gauss-Newton on the MAP cost (prior + accepted lines), each
    relinearised step halved until the cost decreases, so a large first correction cannot
    overshoot. Returns (x, P) with P from the pass linearised at the final x."""
    P_inv = np.linalg.inv(_scale_prior(prior.P, config))
    x = np.zeros(len(P_inv))
    cost = _map_cost(prior, geom, meas, used, x, P_inv)
    proposal = x_first
    for _ in range(config.iterations):
        for _halving in range(8):
            new_cost = _map_cost(prior, geom, meas, used, proposal, P_inv)
            if new_cost <= cost:
                break
            proposal = x + 0.5 * (proposal - x)
        else:
            break  # no decrease along this direction: keep x
        converged = np.max(np.abs(proposal - x)) < 1e-6
        x, cost = proposal, new_cost
        if converged:
            break
        proposal = _sequential_pass(prior, geom, meas, config, x, used)[0]
    return x, _sequential_pass(prior, geom, meas, config, x, used)[1]


def update_lines(
    state: FilterState,
    geom: ServicerGeometry,
    meas: LineMeasurements,
    config: FilterConfig,
    stats: UpdateStats | None = None,
):
    """Measurement update with K line normals: sequential scalar updates in the decorrelated
    basis of each normal's rank-2 noise, sign-aligned residuals, innovation gating, Joseph form,
    then the MEKF reset q <- q * dq(a_p), a_p <- 0. Returns (state, stats).

    With `config.iterations > 1` the update is iterated whenever the correction is large
    (`_nonlinear_step`): a damped IEKF (Bell & Cathey 1993, with step halving on the MAP cost),
    relinearised at the updated estimate until the correction changes by less than 1e-6 (units
    of the error state). This keeps large initial errors (e.g. the paper's 1 m/s at 3.75 m
    range, or 3 m of predicted position error after a 3 s interval) from overshooting; in steady
    state one pass is enough and no iteration happens.
    The lines accepted by the gates of the first pass are kept for the later passes.
    """
    check_lines(meas)
    check_state(state)
    check_geometry(geom)
    if len(meas) == 0:
        return state, UpdateStats() if stats is None else stats
    lam = fading_factor(state, geom, meas, config)
    if lam > 1.0:
        state = scale_kinematic_covariance(state, lam)
    records = [] if state.adapt is not None else None
    n_upd = state.n_err + int(config.line_scale_sigma > 0.0)
    x, P, used, st = _sequential_pass(state, geom, meas, config, np.zeros(n_upd), None, records)
    iterated = config.iterations > 1 and used.any() and _nonlinear_step(state, geom, x)
    if iterated:
        x, P = _damped_iterations(state, geom, meas, config, used, x)
    n = state.n_err
    x, P = x[:n], P[:n, :n]  # the range-scale error of these lines is marginalised
    if records is not None and n_upd > n:
        records = [(h[:n], K[:n], S, nu) for h, K, S, nu in records]
    adapt = state.adapt
    if adapt is not None:
        # the first pass's innovations are the prior's, iterated update or not: a filter whose
        # errors are large for its covariance iterates at every update, and is exactly the one
        # whose noise must grow (measured: with iterated updates left out, a 3.9 deg/s random
        # tumble on the constant-rate fallback kept lambda = 1.0 at 10 deg errors, 20 % inside
        # 3-sigma, 3 track losses; with them 99.6 %, no loss)
        adapt = adapt_after_update(adapt, records, state.t, config, config.adaptive_noise)
    st.fading = lam
    if stats is not None:
        stats.fading = max(stats.fading, lam)
        stats.used += st.used
        for r, c in st.rejected.items():
            stats.rejected[r] += c
        stats.nis.extend(st.nis)
        stats.log_likelihood += st.log_likelihood
        st = stats
    new = replace(_apply_error(state, x), P=_keep_positive_definite(P), adapt=adapt)
    return new, st


def fading_factor(state: FilterState, geom: ServicerGeometry, meas: LineMeasurements,
                  config: FilterConfig) -> float:  # fmt: skip
    """The fading factor lambda >= 1 of the prior covariance (FilterConfig.fading_probability):
    1 when the lines' innovations at the prior pass the chi-square test, else the root of
    nu^T (lambda H P H^T + R)^-1 nu = m (m scalars; monotone in lambda, solved by bisection on
    log lambda), capped at fading_max. Only lines that pass `update_lines`'s own checks and its
    2-dof gate at the prior count, so an outlier that the update rejects moves nothing, and the
    line with the largest innovation is left out (a covariance that is too small shows in all
    the lines, one mis-associated line inside the gate must not inflate it; found on a test
    where it did, by 1000 in one epoch); fewer than 4 lines: 1."""
    from scipy.stats import chi2

    if config.fading_probability <= 0.0 or len(meas) == 0:
        return 1.0
    N, H, sin_angle = measurement_jacobian(state, geom, meas.model_p1_t, meas.model_p2_t)
    ok = (
        np.isfinite(meas.normals_c).all(axis=1)
        & np.isfinite(meas.variances).all(axis=1)
        & (meas.length_px >= config.min_length_px)
        & (sin_angle >= config.min_sin_angle)
    )
    signs = np.where(np.einsum("ki,ki->k", meas.normals_c, N) >= 0, 1.0, -1.0)
    h = np.einsum("kaj,kjn->kan", meas.basis_c, H)  # (K, 2, n) decorrelated rows
    z = np.einsum("kaj,kj->ka", meas.basis_c, signs[:, None] * meas.normals_c - N)
    P = state.P
    HPH2 = np.einsum("kan,nm,kbm->kab", h, P, h)
    S2 = HPH2 + np.einsum("ka,ab->kab", meas.variances, np.eye(2))
    d2 = _gate_d2(S2, z)
    ok &= np.isfinite(d2) & (d2 <= 2.0 * config.gate_sigma**2)
    if ok.sum() < 4:
        return 1.0
    ok[np.flatnonzero(ok)[np.argmax(d2[ok])]] = False  # not one (mis-associated) line's doing
    Hs = h[ok].reshape(-1, h.shape[-1])
    nu = z[ok].reshape(-1)
    R = np.diag(meas.variances[ok].reshape(-1))
    HPH = Hs @ P @ Hs.T
    m = len(nu)

    def stat(lam: float) -> float:
        return float(nu @ np.linalg.solve(lam * HPH + R, nu))

    if stat(1.0) <= chi2.ppf(config.fading_probability, m):
        return 1.0
    lo, hi = 0.0, float(np.log(config.fading_max))
    if stat(config.fading_max) > m:
        return float(config.fading_max)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stat(float(np.exp(mid))) > m else (lo, mid)
    return float(np.exp(hi))


def scale_kinematic_covariance(state: FilterState, lam: float) -> FilterState:
    """The state with its ROE, attitude and rate covariance (the first 12 error states) scaled
    by lam, their cross-covariance with any further states (inertia) by sqrt(lam): D P D."""
    d = np.ones(state.n_err)
    d[:12] = np.sqrt(lam)
    return replace(state, P=state.P * np.outer(d, d))


def _keep_positive_definite(P: np.ndarray) -> np.ndarray:
    """P itself if its Cholesky factor exists; else its eigenvalues floored at 1e-15 of the
    largest. After acquisition from a 1 m/s velocity error the ROE block spans ~12 orders of
    magnitude (a*da ~ 2 v / n ~ 2 km against mm positions), where round-off in sequential
    updates can leave a tiny negative eigenvalue that would later collapse the gates."""
    try:
        np.linalg.cholesky(P)
        return P
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(P)
        w = np.maximum(w, 1e-15 * w.max())
        return (V * w) @ V.T


# ---------------------------------------------------------------------------------------------
class NavigationFilter:
    """Thin stateful wrapper: holds the state and the per-update diagnostics.

    >>> nav = NavigationFilter(initialize_state(...), FilterConfig())
    >>> nav.predict(geometry_prev, dt); nav.update(geometry, measurements)
    """

    def __init__(self, state: FilterState, config: FilterConfig | None = None):
        self.state = state
        self.config = config or FilterConfig()
        self.history: list[UpdateStats] = []

    def predict(self, geom, dt: float) -> FilterState:
        self.state = predict(self.state, geom, dt, self.config)
        return self.state

    def update(self, geom: ServicerGeometry, meas: LineMeasurements) -> UpdateStats:
        self.state, stats = update_lines(self.state, geom, meas, self.config)
        self.history.append(stats)
        return stats

    def pose(self, geom: ServicerGeometry):
        return predicted_pose(self.state, geom)

    def sigma_camera(self, geom: ServicerGeometry):
        return pose_sigma_camera(self.state, geom)


__all__ = [
    "FilterConfig",
    "FilterState",
    "NavigationFilter",
    "carry_inertia",
    "fading_factor",
    "scale_kinematic_covariance",
    "ServicerGeometry",
    "UpdateStats",
    "initialize_state",
    "measurement_jacobian",
    "pose_covariance_camera",
    "add_pose_offset_covariance",
    "add_pose_rate_covariance",
    "pose_sigma_camera",
    "predict",
    "predicted_pose",
    "relative_rate",
    "update_lines",
]
