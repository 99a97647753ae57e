"""Ground truth of a scenario: both orbits (brahe, full force model) and both attitudes.

Orbit truth (Sharma & D'Amico, Results): brahe's ``NumericalOrbitPropagator`` for the servicer
(osculating elements of the scenario) and the target (``elements_from_roe(servicer, roe_m / a)``)
with GGM05S gravity to ``truth.gravity_degree`` (0 = point mass), cannonball drag (NRLMSISE-00 or
Harris-Priester), SRP with a conical Earth shadow and analytic ("low precision") Sun and Moon
third-body gravity, each switchable in ``[truth]``. The integrator is brahe's fixed-step RK4
stepped exactly onto every output time (sub-steps <= ``truth.integrator_step_s``): brahe's dense
output gave ~18 m relative-motion errors; this leaves ~1e-6 m (docs/scenarios.md, "Truth").

Elements <-> Cartesian conversions use brahe's GM (``brahe.GM_EARTH`` = 3.986004415e14, the GM of
GGM05S and of brahe's point-mass model), exposed as ``Truth.mu``. ``spacepose.orbits.MU_EARTH``
(3.986004418e14) differs by 7.5e-10 relative, i.e. ~7 cm of along-track drift per orbit in a
two-body comparison; pass ``mu=truth.mu`` when comparing against two-body formulas.

Attitude truth: the servicer (= camera) frame is fixed in RTN (boresight along
``camera.boresight_rtn``, image-down along ``camera.image_down_rtn``); the target is a
rigid body (``simulation.attitude``) under the gravity-gradient torque
(``truth.gravity_gradient``, on unless the Earth is a point mass; torque-free otherwise)
started from ``q_i_t = q_i_s q_s_t(0)`` and the inertial rate ``omega_t(0) + R_t_s w_s(0)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from spacepose.errors import InputError
from spacepose.orbits import KeplerianElements, elements_from_roe
from spacepose.rotations import dcm_from_quat, quat_from_dcm, quat_multiply
from spacepose.simulation.attitude import (
    make_sign_continuous,
    propagate_torque_free,
    relative_attitude,
    rtn_following_attitude,
    rtn_frame,
)
from spacepose.simulation.scenario import Scenario, TruthConfig, load_scenario

__all__ = [
    "OrbitTruth",
    "Truth",
    "TruthSample",
    "brahe_epoch",
    "force_model",
    "initial_states",
    "osculating_elements",
    "propagate_orbits",
    "roe_batch",
    "simulate_truth",
]

_PROPAGATION_SHARE = 0.8  # share of the progress bar spent in the orbit propagation


def _brahe():
    """Import brahe and install its packaged EOP and space-weather files once (offline)."""
    import brahe as bh

    if not bh.get_global_eop_initialization():
        bh.set_global_eop_provider(bh.FileEOPProvider.from_default_standard(True, "Hold"))
    if not bh.get_global_sw_initialization():
        bh.set_global_space_weather_provider(bh.FileSpaceWeatherProvider.from_default_file())
    return bh


def gm_earth() -> float:
    """The GM [m^3/s^2] of brahe's Earth gravity models (used for every element conversion)."""
    return float(_brahe().GM_EARTH)


def brahe_epoch(epoch):
    """A brahe ``Epoch`` (UTC) from an ISO string like ``2011-06-01T00:00:00Z`` or a
    :class:`Scenario` (its epoch)."""
    bh = _brahe()
    if isinstance(epoch, Scenario):
        dt = epoch.epoch_datetime
    else:
        from spacepose.simulation.scenario import _parse_epoch

        dt = _parse_epoch(epoch, "epoch")
    return bh.Epoch.from_datetime(
        dt.year,
        dt.month,
        dt.day,
        dt.hour,
        dt.minute,
        dt.second + dt.microsecond * 1e-6,
        0.0,
        bh.TimeSystem.UTC,
    )


def force_model(truth: TruthConfig):
    """brahe ``ForceModelConfig`` of a ``[truth]`` table. Parameters are read from the vector
    ``[mass, drag_area, Cd, srp_area, Cr]`` (``SpacecraftConfig.brahe_params``)."""
    bh = _brahe()
    if truth.gravity_degree == 0:
        gravity = bh.GravityConfiguration.point_mass()
    else:
        model = getattr(bh.GravityModelType, truth.gravity_model)
        gravity = bh.GravityConfiguration.spherical_harmonic(
            truth.gravity_degree, truth.gravity_degree, model
        )
    param = bh.ParameterSource.parameter_index
    drag = None
    if truth.drag:
        atmosphere = {
            "nrlmsise00": bh.AtmosphericModel.NRLMSISE00,
            "harris-priester": bh.AtmosphericModel.HARRIS_PRIESTER,
        }[truth.drag_model]
        drag = bh.DragConfiguration(atmosphere, param(1), param(2))
    srp = None
    if truth.srp:
        srp = bh.SolarRadiationPressureConfiguration(param(3), param(4), bh.EclipseModel.CONICAL)
    third = None
    if truth.sun_moon:
        low = bh.EphemerisSource.LowPrecision
        third = [
            bh.ThirdBodyConfiguration(bh.ThirdBody.SUN, low),
            bh.ThirdBodyConfiguration(bh.ThirdBody.MOON, low),
        ]
    return bh.ForceModelConfig(gravity=gravity, drag=drag, srp=srp, third_body=third, mass=param(0))


def initial_states(scenario: Scenario, mu: float | None = None):
    """Initial inertial states ``(r_s, v_s, r_t, v_t)`` [m, m/s] and the elements of both
    spacecraft (servicer osculating elements; target = elements_from_roe(servicer, roe_m / a))."""
    mu = gm_earth() if mu is None else float(mu)
    chief = scenario.servicer.orbit.elements()
    deputy = elements_from_roe(chief, scenario.target.roe_m.roe(chief.a))
    r_s, v_s = chief.to_cartesian(mu)
    r_t, v_t = deputy.to_cartesian(mu)
    return r_s, v_s, r_t, v_t, chief, deputy


@dataclass(frozen=True, eq=False)
class OrbitTruth:
    """Inertial (GCRF) states and total accelerations of both spacecraft at ``t_s``."""

    t_s: np.ndarray
    r_s_i: np.ndarray
    v_s_i: np.ndarray
    a_s_i: np.ndarray
    r_t_i: np.ndarray
    v_t_i: np.ndarray
    a_t_i: np.ndarray


def propagate_orbits(
    scenario: Scenario,
    *,
    integrator: str = "rk4",
    integrator_step_s: float | None = None,
    tolerance: float = 1e-12,
    progress: Callable[[float], None] | None = None,
) -> OrbitTruth:
    """Propagate both spacecraft with brahe, stopping the integrator on every output time.

    ``integrator``: ``"rk4"`` (fixed sub-steps of at most ``integrator_step_s``, default
    ``scenario.truth.integrator_step_s``) or an adaptive brahe method ``"dp54"`` / ``"rkf78"``
    (``tolerance`` absolute and relative, steps capped at the output step) -- the latter for
    verification. ``progress(fraction)`` is called as the propagation advances.
    """
    bh = _brahe()
    times = scenario.times
    step = scenario.step_s
    h_max = scenario.truth.integrator_step_s if integrator_step_s is None else integrator_step_s
    if not h_max > 0.0:
        raise InputError(f"integrator_step_s must be > 0, got {h_max}")
    variational = bh.VariationalConfig()
    if integrator == "rk4":
        h = step / math.ceil(step / h_max - 1e-9)
        cfg = bh.NumericalPropagationConfig(
            bh.IntegrationMethod.RK4, bh.IntegratorConfig(initial_step=h), variational
        )
    elif integrator in ("dp54", "rkf78"):
        method = {"dp54": bh.IntegrationMethod.DP54, "rkf78": bh.IntegrationMethod.RKF78}
        cfg = bh.NumericalPropagationConfig(
            method[integrator],
            bh.IntegratorConfig(abs_tol=tolerance, rel_tol=tolerance, max_step=min(step, h_max)),
            variational,
        )
    else:
        raise InputError(f"integrator must be 'rk4', 'dp54' or 'rkf78', got {integrator!r}")
    cfg = cfg.with_store_accelerations(True)
    forces = force_model(scenario.truth)
    epoch0 = brahe_epoch(scenario)
    r_s, v_s, r_t, v_t, _, _ = initial_states(scenario)
    props = []
    n = len(times)
    states = np.empty((2, n, 6))
    accels = np.empty((2, n, 3))
    for j, (r, v, sc) in enumerate(
        (
            (r_s, v_s, scenario.servicer.spacecraft),
            (r_t, v_t, scenario.target.spacecraft),
        )
    ):
        p = bh.NumericalOrbitPropagator(
            epoch0, np.concatenate([r, v]), cfg, forces, sc.brahe_params
        )
        # keep only the latest state (and its acceleration) in brahe's trajectory
        p.set_trajectory_mode(bh.TrajectoryMode.OUTPUT_STEPS_ONLY)
        p.set_eviction_policy_max_size(1)
        traj = p.trajectory
        states[j, 0] = np.concatenate([r, v])
        accels[j, 0] = traj.acceleration_at_idx(len(traj) - 1)
        props.append(p)

    every = max(1, n // 100)
    for k in range(1, n):
        target_epoch = epoch0 + float(times[k])
        for j, p in enumerate(props):
            p.propagate_to(target_epoch)
            traj = p.trajectory
            last = len(traj) - 1
            if abs((traj.epoch_at_idx(last) - epoch0) - times[k]) > 1e-6:  # pragma: no cover
                raise InputError(f"brahe stopped at {traj.epoch_at_idx(last)}, not t = {times[k]}")
            states[j, k] = traj.state_at_idx(last)
            accels[j, k] = traj.acceleration_at_idx(last)
        if progress is not None and (k % every == 0 or k == n - 1):
            progress(k / (n - 1))
    out = [(states[0], accels[0]), (states[1], accels[1])]
    (xs, a_s), (xt, a_t) = out
    return OrbitTruth(times, xs[:, :3], xs[:, 3:], a_s, xt[:, :3], xt[:, 3:], a_t)


@dataclass(frozen=True)
class TruthSample:
    """One time step of a :class:`Truth` (same field names, one sample each)."""

    t_s: float
    r_s_i: np.ndarray
    v_s_i: np.ndarray
    r_t_i: np.ndarray
    v_t_i: np.ndarray
    rho_rtn: np.ndarray
    rho_dot_rtn: np.ndarray
    q_i_s: np.ndarray
    q_i_t: np.ndarray
    q_s_t: np.ndarray
    omega_t: np.ndarray
    w_s: np.ndarray
    w_t: np.ndarray
    q_c_t: np.ndarray
    t_c: np.ndarray
    q_c_rtn: np.ndarray
    R_c_rtn: np.ndarray
    roe: np.ndarray
    servicer_elements: np.ndarray
    target_elements: np.ndarray
    sun_i: np.ndarray
    illumination_t: float


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth at ``t_s`` (N,) [s from ``epoch``]; every array is read-only.

    Inertial (GCRF) states: ``r_s_i, v_s_i`` (servicer), ``r_t_i, v_t_i`` (target) (N, 3) [m,
    m/s]. Relative motion of the target with respect to the servicer in the servicer RTN frame:
    ``rho_rtn`` [m], ``rho_dot_rtn`` [m/s] (derivative seen in the rotating frame, with the
    frame's full rate incl. its radial component ``|r| a_N / |h|``). Attitudes (N, 4),
    sign-continuous: ``q_i_s, q_i_t``, ``q_s_t``; ``omega_t`` (N, 3) [rad/s] relative angular
    velocity of T wrt S in target axes; ``w_s``/``w_t`` inertial rates in own body axes. Pose:
    ``q_c_t`` (N, 4), ``t_c`` (N, 3) [m] target origin in camera axes, ``q_c_rtn`` (N, 4) /
    ``R_c_rtn`` (N, 3, 3). ``roe`` (N, 6) osculating ROE (servicer chief, dimensionless);
    ``servicer_elements``, ``target_elements`` (N, 6) osculating [a, e, i, raan, argp, M] (m,
    rad) computed with GM ``mu``. ``sun_i`` (N, 3) unit vector servicer -> Sun (GCRF),
    ``illumination_t`` (N,) sunlit fraction of the target (conical shadow; 0 umbra, 1 sun).
    """

    t_s: np.ndarray
    r_s_i: np.ndarray
    v_s_i: np.ndarray
    r_t_i: np.ndarray
    v_t_i: np.ndarray
    rho_rtn: np.ndarray
    rho_dot_rtn: np.ndarray
    q_i_s: np.ndarray
    q_i_t: np.ndarray
    q_s_t: np.ndarray
    omega_t: np.ndarray
    w_s: np.ndarray
    w_t: np.ndarray
    q_c_t: np.ndarray
    t_c: np.ndarray
    q_c_rtn: np.ndarray
    R_c_rtn: np.ndarray
    roe: np.ndarray
    servicer_elements: np.ndarray
    target_elements: np.ndarray
    sun_i: np.ndarray
    illumination_t: np.ndarray
    epoch: str = ""
    mu: float = 0.0
    scenario_name: str = ""

    def __post_init__(self):
        n = len(self.t_s)
        for f in fields(TruthSample):
            arr = np.ascontiguousarray(getattr(self, f.name), dtype=float)
            if arr.shape[:1] != (n,):
                raise InputError(f"Truth.{f.name} must have {n} rows, got shape {arr.shape}")
            arr.flags.writeable = False
            object.__setattr__(self, f.name, arr)

    def __len__(self) -> int:
        return len(self.t_s)

    def at(self, k: int) -> TruthSample:
        """The sample at index k (negative indices count from the end)."""
        n = len(self)
        if not -n <= int(k) < n:
            raise InputError(f"truth index {k} out of range for {n} samples")
        vals = {f.name: getattr(self, f.name)[k] for f in fields(TruthSample)}
        vals["t_s"] = float(vals["t_s"])
        vals["illumination_t"] = float(vals["illumination_t"])
        return TruthSample(**vals)

    @property
    def elements(self) -> list[KeplerianElements]:
        """Servicer osculating elements as KeplerianElements (one per step)."""
        return [KeplerianElements(*row) for row in self.servicer_elements]


def _wrap_pi(x):
    y = np.mod(x + math.pi, 2.0 * math.pi) - math.pi
    return np.where(y <= -math.pi, y + 2.0 * math.pi, y)


def osculating_elements(r_i, v_i, mu: float) -> np.ndarray:
    """Osculating [a, e, i, raan, argp, M] (N, 6) [m, rad] of inertial states (N, 3).

    A vectorised copy of ``KeplerianElements.from_cartesian`` (same formulas, same angle ranges
    [0, 2 pi)); the tests check the two agree. Elliptic, non-equatorial orbits only.
    """
    r = np.asarray(r_i, dtype=float)
    v = np.asarray(v_i, dtype=float)
    rn = np.linalg.norm(r, axis=1)
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=1)
    v2 = np.einsum("ij,ij->i", v, v)
    energy = 0.5 * v2 - mu / rn
    if np.any(energy >= 0.0) or np.any(hn <= 0.0):
        raise InputError("osculating_elements: non-elliptic or rectilinear state")
    a = -mu / (2.0 * energy)
    w_hat = h / hn[:, None]
    inc = np.arctan2(np.hypot(w_hat[:, 0], w_hat[:, 1]), w_hat[:, 2])
    node = np.column_stack([-h[:, 1], h[:, 0], np.zeros(len(r))])
    node_n = np.linalg.norm(node, axis=1)
    if np.any(node_n <= 1e-12 * hn):
        raise InputError("osculating_elements: equatorial orbit (node undefined)")
    n_hat = node / node_n[:, None]
    raan = np.arctan2(n_hat[:, 1], n_hat[:, 0])
    m_hat = np.cross(w_hat, n_hat)
    u = np.arctan2(np.einsum("ij,ij->i", r, m_hat), np.einsum("ij,ij->i", r, n_hat))
    rv = np.einsum("ij,ij->i", r, v)
    e_vec = ((v2 - mu / rn)[:, None] * r - rv[:, None] * v) / mu
    ex = np.einsum("ij,ij->i", e_vec, n_hat)
    ey = np.einsum("ij,ij->i", e_vec, m_hat)
    e = np.hypot(ex, ey)
    argp = np.arctan2(ey, ex)
    f = u - argp
    E = 2.0 * np.arctan2(np.sqrt(1.0 - e) * np.sin(f / 2.0), np.sqrt(1.0 + e) * np.cos(f / 2.0))
    M = E - e * np.sin(E)
    return np.column_stack([a, e, inc, _wrap_2pi(raan), _wrap_2pi(argp), _wrap_2pi(M)])


def _wrap_2pi(x):
    """[0, 2 pi) like ``orbits._wrap_2pi`` (np.mod can return 2 pi for tiny negatives)."""
    y = np.mod(x, 2.0 * math.pi)
    return np.where(y >= 2.0 * math.pi, 0.0, y)


def roe_batch(chief, deputy) -> np.ndarray:
    """Quasi-nonsingular ROE (N, 6) from element rows (N, 6); the formulas of
    ``orbits.roe_from_elements`` (dO wrapped to (-pi, pi] before the cos/sin i products)."""
    ac, ec, ic, Oc, wc, Mc = np.asarray(chief, dtype=float).T
    ad, ed, idd, Od, wd, Md = np.asarray(deputy, dtype=float).T
    d_raan = _wrap_pi(Od - Oc)
    return np.column_stack(
        [
            (ad - ac) / ac,
            _wrap_pi((Md + wd) - (Mc + wc) + d_raan * np.cos(ic)),
            ed * np.cos(wd) - ec * np.cos(wc),
            ed * np.sin(wd) - ec * np.sin(wc),
            idd - ic,
            d_raan * np.sin(ic),
        ]
    )


def _sun(bh, epoch0, t_s, r_s, r_t):
    r_sun = np.array([bh.sun_position(epoch0 + float(t)) for t in t_s])
    d = r_sun - r_s
    sun_i = d / np.linalg.norm(d, axis=1, keepdims=True)
    illum = np.array([bh.eclipse_conical(r, rs) for r, rs in zip(r_t, r_sun, strict=True)])
    return sun_i, illum


def simulate_truth(scenario, progress: Callable[[float], None] | None = None) -> Truth:
    """Ground truth of ``scenario`` (a :class:`Scenario` or a name/path for load_scenario) at
    ``scenario.times``. ``progress(fraction)`` (0..1) is called as the work advances."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    bh = _brahe()
    mu = gm_earth()

    def sub(lo, hi):
        return None if progress is None else (lambda f: progress(lo + (hi - lo) * f))

    orbits = propagate_orbits(scenario, progress=sub(0.0, _PROPAGATION_SHARE))
    t = orbits.t_s
    n = len(t)
    r_s, v_s, a_s = orbits.r_s_i, orbits.v_s_i, orbits.a_s_i
    r_t, v_t = orbits.r_t_i, orbits.v_t_i

    # relative motion in the servicer RTN frame (full frame rate, incl. the radial component)
    R_rtn_i, w_rtn = rtn_frame(r_s, v_s, a_s)
    rho = np.einsum("nij,nj->ni", R_rtn_i, r_t - r_s)
    rho_dot = np.einsum("nij,nj->ni", R_rtn_i, v_t - v_s) - np.cross(w_rtn, rho)

    # attitudes: servicer (= camera) fixed in RTN; target torque-free from the scenario's t0
    R_rtn_c = scenario.camera.R_rtn_c
    q_i_s, w_s = rtn_following_attitude(r_s, v_s, a_s, R_rtn_c)
    att = scenario.target.attitude
    R_s_t0 = dcm_from_quat(att.q_s_t0)
    q_i_t0 = quat_multiply(q_i_s[0], att.q_s_t0)
    w_t0 = att.omega_t0 + R_s_t0.T @ w_s[0]
    gg = dict(r_i=r_t, mu=mu) if scenario.truth.gravity_gradient_on else {}
    q_i_t, w_t = propagate_torque_free(q_i_t0, w_t0, scenario.target.spacecraft.inertia, t, **gg)
    q_s_t, omega_t = relative_attitude(q_i_s, w_s, q_i_t, w_t)
    if progress is not None:
        progress(_PROPAGATION_SHARE + 0.05)

    # camera = servicer frame (R_c_s = I, camera at the servicer centre of mass)
    R_c_rtn = np.broadcast_to(R_rtn_c.T, (n, 3, 3)).copy()
    q_c_rtn = np.broadcast_to(quat_from_dcm(R_rtn_c.T), (n, 4)).copy()
    q_c_t = q_s_t.copy()
    t_c = rho @ R_rtn_c  # row-wise R_c_rtn rho

    # osculating elements and ROE
    el_s = osculating_elements(r_s, v_s, mu)
    el_t = osculating_elements(r_t, v_t, mu)
    roe = roe_batch(el_s, el_t)
    if progress is not None:
        progress(_PROPAGATION_SHARE + 0.15)

    sun_i, illum = _sun(bh, brahe_epoch(scenario), t, r_s, r_t)
    truth = Truth(
        t_s=t,
        r_s_i=r_s,
        v_s_i=v_s,
        r_t_i=r_t,
        v_t_i=v_t,
        rho_rtn=rho,
        rho_dot_rtn=rho_dot,
        q_i_s=q_i_s,
        q_i_t=q_i_t,
        q_s_t=q_s_t,
        omega_t=omega_t,
        w_s=w_s,
        w_t=w_t,
        q_c_t=make_sign_continuous(q_c_t),
        t_c=t_c,
        q_c_rtn=q_c_rtn,
        R_c_rtn=R_c_rtn,
        roe=roe,
        servicer_elements=el_s,
        target_elements=el_t,
        sun_i=sun_i,
        illumination_t=illum,
        epoch=scenario.epoch,
        mu=mu,
        scenario_name=scenario.name,
    )
    if progress is not None:
        progress(1.0)
    return truth
