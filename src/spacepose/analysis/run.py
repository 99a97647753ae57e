"""Closed-loop run of the navigation filter on a simulated truth (the `spacepose run` job).

truth (simulation.truth) -> measurements (simulated lines, or images in the loop) -> MEKF
(navigation) -> errors (Eq. 30-32) -> steady-state statistics. Library code: no printing;
progress goes to an optional callable.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from ..camera import Camera
from ..errors import FilterDiverged, InputError
from ..io_atomic import staged_dir
from ..navigation import (
    FilterConfig,
    FilterState,
    ServicerGeometry,
    initialize_state,
    pose_sigma_camera,
    predicted_pose,
)
from ..navigation.inertia import InertiaPrior, moment_ratios
from ..navigation.inertia_bank import InertiaBankConfig, InertiaBankRun
from ..navigation.initiation import InitiationConfig, LineFix, initiate
from ..navigation.mekf import REJECT_REASONS, carry_inertia, relative_rate
from ..navigation.monitor import TrackMonitor, monitor_covariance, monitor_update
from ..navigation.track_manager import Reset, Skip, Update
from ..orbits import KeplerianElements
from ..rotations import dcm_from_quat, quat_from_rotvec, quat_multiply
from ..simulation.measurements import simulate_lines
from ..validation import (
    check_int,
    check_number,
    check_output_dir,
    check_run,
    check_seed,
)
from .errors import fraction_within, pose_errors, steady_state_stats
from .evidence import evidence_status, steady_state_window, window_tracking_fraction

# A measurement source `source(k, geom, state)` returns what the filter does at step k: an
# action (navigation.track_manager: Update(measurements), Reset(state), Skip(reason)) or the
# tuple (measurements, None) / (None, reason). `state` is None before the first Reset of a run
# started with `start_by_source=True`. A source with an `updated(t, stats)` method is told the
# UpdateStats of each update it asked for.
MeasurementSource = Callable[[int, ServicerGeometry, FilterState | None], object]


def as_action(ret) -> Update | Reset | Skip:
    """A source's return value as an action (the (measurements, reason) tuple of simple
    sources becomes Update or Skip)."""
    if isinstance(ret, Update | Reset | Skip):
        return ret
    meas, reason = ret
    return Skip(str(reason)) if meas is None else Update(meas)


# An acquisition gives the a-priori state at step k (pose initialization) after a lost track.
Acquisition = Callable[[int], FilterState]


@dataclass(frozen=True)
class InitialErrors:
    """A-priori errors added to the truth at t0 (paper Table 3), all in camera axes.

    The filter's initial 1-sigma equals the magnitude of each error (floored by `sigma_floor`).
    """

    position_m: tuple = (0.1, 0.1, 0.1)
    attitude_deg: tuple = (1.0, 1.0, 10.0)
    velocity_m_s: tuple = (1.0, 1.0, 1.0)
    omega_deg_s: tuple = (0.6, 0.6, 0.6)
    sigma_floor: tuple = (0.01, 0.1, 0.001, 0.01)  # m, deg, m/s, deg/s


@dataclass(frozen=True)
class RunSettings:
    """Everything the closed loop needs besides truth, model and camera."""

    interval_s: float = 1.0
    lines: int = 4
    pixel_noise_px: float = 5.0
    min_length_px: float = 20.0
    seed: int = 1
    filter: FilterConfig = field(default_factory=FilterConfig)
    initial: InitialErrors = field(default_factory=InitialErrors)
    outages_s: tuple = ()
    steady_state_window_s: float = 1000.0
    inertia_prior: InertiaPrior | None = None
    # track initiation (navigation.initiation): None starts the MEKF from the a-priori state
    # as the paper does; reacquire: after a lost track, a new (simulated) pose initialization
    initiation: InitiationConfig | None = field(default_factory=InitiationConfig)
    reacquire: bool = True
    # a bank of filters over the inertia prior's shapes (navigation.inertia_bank); None: off
    inertia_bank: InertiaBankConfig | None = None

    def state_options(self) -> dict:
        """Keyword arguments of `initialize_state` that this run's filter needs (the inertia
        prior when the inertia is estimated)."""
        if self.filter.estimates_inertia:
            if self.inertia_prior is None:
                raise InputError("filter.estimate_inertia needs RunSettings.inertia_prior")
            return {"inertia_prior": self.inertia_prior}
        return {}

    def __post_init__(self):  # the API's RunSettings obey the scenario file's rules
        check_number(self.interval_s, "measurements.interval_s", gt=0.0)
        check_int(self.lines, "measurements.lines", ge=1)
        check_number(self.pixel_noise_px, "measurements.pixel_noise_px", gt=0.0)
        check_number(self.min_length_px, "measurements.min_length_px", ge=0.0)
        check_seed(self.seed, "measurements.seed")
        check_number(self.steady_state_window_s, "steady_state_window_s", gt=0.0)


@dataclass
class FilterRun:
    """Time series of one run (N steps) and its diagnostics."""

    t_s: np.ndarray
    q_c_t: np.ndarray
    t_c: np.ndarray
    sigma_pos_c: np.ndarray
    sigma_att_c: np.ndarray
    roe: np.ndarray
    omega_t: np.ndarray
    used: np.ndarray
    rejected: np.ndarray
    skipped: dict
    e_t: np.ndarray = None
    e_r: np.ndarray = None
    timings_s: dict = field(default_factory=dict)
    nis: list = field(default_factory=list)
    # estimated inertia (NaN when not estimated): moment ratios (J1/J3, J2/J3) about the
    # filter's principal axes and their 1-sigma, 1-sigma of the axes (rad); noise scales
    inertia_ratios: np.ndarray = None
    inertia_ratio_sigma: np.ndarray = None
    inertia_axes_sigma: np.ndarray = None
    noise_scale: np.ndarray = None
    euler_active: np.ndarray = None  # (N,) bool: the Euler model (and inertia updates) ran
    accel_rtn: np.ndarray = None  # (N, 6): empirical acceleration (RTN, m/s^2), its 1-sigma
    final_state: FilterState = None
    tracking: np.ndarray = None  # (N,) bool: the MEKF was tracking (not initiating, not lost)
    mode: np.ndarray = None  # (N,) str: "initiate", "track", "lost" (image loop: the
    # track manager's modes, also "acquire" and "coast")
    track_events: list = field(default_factory=list)  # (t, kind, detail)
    track_lost_at_s: float | None = None  # the first loss
    track_lost_reason: str | None = None
    inertia_bank: dict | None = None  # the inertia bank's record (resolve_bank), if one ran

    def summary(self, window_s: float = 1000.0) -> dict:
        e_r_deg = np.rad2deg(self.e_r)
        s = steady_state_stats(self.t_s, self.e_t, e_r_deg, window_s)
        m = self.t_s >= self.t_s[-1] - window_s
        s["steady_state_window_s"] = window_s
        s["within_3sigma"] = {
            "position": fraction_within(self.e_t[m], self.sigma_pos_c[m]),
            "attitude": fraction_within(self.e_r[m], self.sigma_att_c[m]),
        }
        s["measurements"] = {
            "used": int(self.used.sum()),
            "rejected": int(self.rejected.sum()),
            "rejected_by_reason": {k: int(v) for k, v in self.rejected_by_reason.items()},
            "skipped_updates": dict(self.skipped),
        }
        nis = np.asarray(self.nis)
        s["mean_nis"] = float(nis.mean()) if len(nis) else float("nan")
        s["track"] = self.track_summary()
        s["track"]["window_tracking_fraction"] = window_tracking_fraction(self, window_s)
        if self.inertia_bank is not None:
            s["inertia_bank"] = self.inertia_bank
        return s

    def track_summary(self) -> dict:
        """The track's life: lost at all (the first loss, its reason), the number of losses and
        re-acquisitions, when the first track started, the fraction of samples tracking, the
        final mode, the events, and the time to converge (`converge_time`)."""
        ev = list(self.track_events or [])
        started = [e[0] for e in ev if e[1] == "track"]
        mode = self.mode
        return {
            "lost": self.track_lost_at_s is not None,
            "lost_at_s": self.track_lost_at_s,
            "reason": self.track_lost_reason,
            "losses": sum(e[1] == "lost" for e in ev),
            "reacquisitions": sum(e[1] == "reacquired" for e in ev),
            "initiation_failures": sum(e[1] == "initiation_failed" for e in ev),
            "first_track_s": (started[0] - float(self.t_s[0])) if started else None,
            "tracking_fraction": None if self.tracking is None else float(self.tracking.mean()),
            "final_mode": None if mode is None else str(mode[-1]),
            "time_to_converge_s": converge_time(self.t_s, self.e_t, self.e_r),
            "events": [[float(t), kind, detail] for t, kind, detail in ev][:50],
        }

    rejected_by_reason: dict = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))


#: a run has converged from the time its errors stay below these (the a-priori 1-sigma of Table 3
#: in position; 2 deg in attitude)
CONVERGE_POSITION_M = 0.1
CONVERGE_ATTITUDE_DEG = 2.0


def converge_time(t_s, e_t, e_r, pos_m=CONVERGE_POSITION_M, att_deg=CONVERGE_ATTITUDE_DEG):
    """Time (s from the start) after which the 3D position error stays below `pos_m` and every
    attitude error axis below `att_deg` to the end of the run; None if they do not at the end
    (or the errors are unknown)."""
    if e_t is None or e_r is None or len(t_s) == 0:
        return None
    with np.errstate(invalid="ignore"):
        bad = ~(
            (np.linalg.norm(e_t, axis=1) < pos_m) & (np.rad2deg(np.abs(e_r)).max(axis=1) < att_deg)
        )
    if bad[-1]:
        return None
    idx = np.flatnonzero(bad)
    k = 0 if idx.size == 0 else idx[-1] + 1
    return float(t_s[k] - t_s[0])


def geometry_at(truth, k: int) -> ServicerGeometry:
    """What the servicer knows of itself at step k (orbit from GPS, attitude from star tracker)."""
    chief = KeplerianElements(*truth.servicer_elements[k])
    return ServicerGeometry(
        chief=chief, R_c_rtn=np.asarray(truth.R_c_rtn[k]), omega_s=np.asarray(truth.w_s[k])
    )


def simulated_source(truth, model, camera: Camera, settings: RunSettings) -> MeasurementSource:
    """Line measurements simulated from the true pose (paper's method)."""
    rng = np.random.default_rng(settings.seed)

    def source(k, geom, state):
        meas = simulate_lines(
            model,
            camera,
            dcm_from_quat(truth.q_c_t[k]),
            truth.t_c[k],
            settings.lines,
            settings.pixel_noise_px,
            rng,
            settings.min_length_px,
        )
        if len(meas) == 0:
            return None, "nothing_visible"
        return meas, None

    return source


def initial_state(truth, settings: RunSettings) -> FilterState:
    """Truth at t0 perturbed by the a-priori errors (Table 3), with matching 1-sigma."""
    return prior_state(truth, 0, settings)


def prior_state(truth, k: int, settings: RunSettings, errors: dict | None = None) -> FilterState:
    """A-priori state at step k: the truth plus the signed `errors` (camera axes; keys
    position_m, attitude_deg, velocity_m_s, omega_deg_s; default the magnitudes of
    `settings.initial`, the paper's Table 3 errors) with the 1-sigma of `settings.initial`
    (floored). What pose initialization hands the navigation filter, simulated."""
    ini = settings.initial
    if errors is None:
        errors = dict(
            position_m=ini.position_m,
            attitude_deg=ini.attitude_deg,
            velocity_m_s=ini.velocity_m_s,
            omega_deg_s=ini.omega_deg_s,
        )
    geom = geometry_at(truth, k)
    e_att = np.deg2rad(np.asarray(errors["attitude_deg"], float))
    R_c_t = dcm_from_quat(truth.q_c_t[k])
    floor = ini.sigma_floor

    def sig(v, f):
        return np.maximum(np.abs(np.asarray(v, float)), f)

    return initialize_state(
        truth.t_s[k],
        quat_multiply(quat_from_rotvec(e_att), truth.q_c_t[k]),
        truth.t_c[k] + np.asarray(errors["position_m"], float),
        geom,
        v_c=geom.R_c_rtn @ truth.rho_dot_rtn[k] + np.asarray(errors["velocity_m_s"], float),
        omega_c=R_c_t @ truth.omega_t[k] + np.deg2rad(np.asarray(errors["omega_deg_s"], float)),
        sigma_pos_c=sig(ini.position_m, floor[0]),
        sigma_att_c=np.deg2rad(sig(ini.attitude_deg, floor[1])),
        sigma_vel_c=sig(ini.velocity_m_s, floor[2]),
        sigma_omega_c=np.deg2rad(sig(ini.omega_deg_s, floor[3])),
        rate_model=settings.filter.rate_model,
        **settings.state_options(),
    )


def simulated_acquisition(truth, settings: RunSettings) -> Acquisition:
    """Pose initialization after a lost track, simulated: the a-priori state at step k with
    errors drawn from N(0, sigma^2), sigma = `settings.initial` (Table 3), from the generator
    default_rng([seed, k, 0xAC0]) (reproducible)."""
    ini = settings.initial
    fl = ini.sigma_floor

    def acquire(k: int) -> FilterState:
        rng = np.random.default_rng([settings.seed or 0, int(k), 0xAC0])
        errors = {
            key: rng.normal(0.0, np.maximum(np.abs(np.asarray(v, float)), f))
            for key, v, f in (
                ("position_m", ini.position_m, fl[0]),
                ("attitude_deg", ini.attitude_deg, fl[1]),
                ("velocity_m_s", ini.velocity_m_s, fl[2]),
                ("omega_deg_s", ini.omega_deg_s, fl[3]),
            )
        }
        return prior_state(truth, k, settings, errors)

    return acquire


def inertia_sigmas(state: FilterState):
    """(moment ratios (2,), their 1-sigma (2,), 1-sigma of the principal axes (3,) rad)."""
    r, D = moment_ratios(state.inertia_l)
    P = state.P[state.inertia_slice, state.inertia_slice]
    sr = np.sqrt(np.clip(np.diag(D @ P[:2, :2] @ D.T), 0, None))
    return r, sr, np.sqrt(np.clip(np.diag(P[2:, 2:]), 0, None))


def inertia_summary(run: FilterRun, inertia_true, prior: InertiaPrior | None) -> dict | None:
    """The inertia estimate at the end of a run against the truth's tensor: ratios about the
    filter's principal axes (truth's moments about the same axes), the angle between each
    estimated principal axis and the nearest true one, and the time after which both ratio
    errors stay below 5 % (truth-based, for reporting only: the filter never reads it)."""
    st = run.final_state
    if st is None or st.inertia_l is None:
        return None
    R = dcm_from_quat(st.q_t_p)
    J_true = np.asarray(inertia_true, float)
    Jp_true = np.einsum("ji,jk,ki->i", R, J_true, R)  # truth's moments about the filter's axes
    r_true = Jp_true[:2] / Jp_true[2]
    r_est, sr, sa = inertia_sigmas(st)
    w, V = np.linalg.eigh(J_true)
    cosang = np.abs(R.T @ V).max(axis=1).clip(0, 1)
    rel = np.abs(run.inertia_ratios / r_true - 1.0).max(axis=1)
    bad = np.nonzero(~(rel < 0.05))[0]
    t_conv = None
    if len(bad) == 0:
        t_conv = float(run.t_s[0])
    elif bad[-1] < len(rel) - 1:
        t_conv = float(run.t_s[bad[-1] + 1])
    out = {
        "prior_source": None if prior is None else prior.source,
        "ratios_estimate": r_est.tolist(),
        "ratios_sigma": sr.tolist(),
        "ratios_truth_about_estimated_axes": r_true.tolist(),
        "ratios_error_relative": (r_est / r_true - 1.0).tolist(),
        "ratios_prior": run.inertia_ratios[0].tolist(),
        "ratios_prior_error_relative": (run.inertia_ratios[0] / r_true - 1.0).tolist(),
        "axes_error_deg": np.rad2deg(np.arccos(cosang)).tolist(),
        "axes_sigma_deg": np.rad2deg(sa).tolist(),
        "axes_sigma_prior_deg": np.rad2deg(run.inertia_axes_sigma[0]).tolist(),
        "ratio_sigma_prior": run.inertia_ratio_sigma[0].tolist(),
        "time_to_5pct_s": t_conv,
        "euler_active_fraction": (
            None if run.euler_active is None else float(np.mean(run.euler_active))
        ),
        "tensor_estimate_normalised": (st.inertia / np.trace(st.inertia)).tolist(),
        "tensor_truth_normalised": (J_true / np.trace(J_true)).tolist(),
    }
    return out


def in_outage(t: float, outages) -> bool:
    """True when t0 <= t <= t1 for an outage [t0, t1] (as `OutageConfig.mask`)."""
    return any(a <= t <= b for a, b in outages)


UPDATE, OUTAGE = 1, 2
"""`update_schedule` codes: the source is called; an update time inside an outage."""


def update_schedule(t_s, interval_s: float, outages_s=()) -> np.ndarray:
    """Per step of `t_s`: 0 (no update), UPDATE (the measurement source is called) or OUTAGE
    (an update time inside an outage): the first update at t_s[0] + interval_s, then one each
    interval_s (at most one per step). The filter run follows it; a camera feed that renders
    ahead (`simulation.camera_feed.PrefetchedFeed`) renders the UPDATE steps."""
    t_s = np.asarray(t_s, float)
    out = np.zeros(len(t_s), np.int8)
    if len(t_s) == 0:
        return out
    next_update = t_s[0] + interval_s
    for k in range(1, len(t_s)):
        if t_s[k] >= next_update - 1e-9:
            next_update += interval_s
            out[k] = OUTAGE if in_outage(t_s[k], outages_s) else UPDATE
    return out


def run_filter(*args, **kwargs) -> FilterRun:
    """Run the MEKF along `truth` with measurements every `interval_s` (outages skipped).

    Arguments as `_run_filter`. BLAS is limited to one thread: the filter's matrices are 12x12
    and a multi-threaded BLAS only adds contention (measured: 5 ms instead of 20 us per expm on
    a loaded 2-core machine).
    """
    with threadpool_limits(1):
        return _run_filter(*args, **kwargs)


def _run_filter(
    truth,
    model,
    camera: Camera,
    settings: RunSettings,
    source: MeasurementSource | None = None,
    progress: Callable[[float], None] | None = None,
    state0: FilterState | None = None,
    monitor: bool = True,
    acquire: Acquisition | None = None,
    start_by_source: bool = False,
) -> FilterRun:
    """The loop. `start_by_source=True`: the run starts without a state (the source acquires
    the target and starts the filter with a Reset; the samples before it are NaN, mode
    "acquire"); otherwise from `state0` or the a-priori state (`initial_state`), with the
    track initiation of `settings.initiation`. `acquire(k)`: the a-priori state of a
    re-acquisition after a lost track (default: simulated, `simulated_acquisition`)."""
    source = source or simulated_source(truth, model, camera, settings)
    acquire = acquire or simulated_acquisition(truth, settings)
    updated = getattr(source, "updated", None)
    watch = monitor
    n = len(truth.t_s)
    cfg = settings.filter
    state = None if start_by_source else (state0 or initial_state(truth, settings))
    track = _TrackStart(settings, state, geometry_at(truth, 0))
    out = dict(
        q=np.zeros((n, 4)),
        t=np.zeros((n, 3)),
        sp=np.zeros((n, 3)),
        sa=np.zeros((n, 3)),
        roe=np.zeros((n, 6)),
        w=np.zeros((n, 3)),
        kr=np.full((n, 2), np.nan),
        ks=np.full((n, 2), np.nan),
        ka=np.full((n, 3), np.nan),
        lam=np.ones((n, 2)),
        ea=np.zeros(n, bool),
        acc=np.full((n, 6), np.nan),
    )
    used = np.zeros(n, int)
    rejected = np.zeros(n, int)
    skipped: dict = {}
    by_reason = dict.fromkeys(REJECT_REASONS, 0)
    nis: list = []
    monitor = TrackMonitor()
    mode = np.empty(n, dtype=object)
    t_meas = t_filter = 0.0
    schedule = update_schedule(truth.t_s, settings.interval_s, settings.outages_s)
    geom_prev = None
    watch_covariance = False
    bank = InertiaBankRun(
        settings.inertia_bank if cfg.estimates_inertia else None, settings.inertia_prior
    )

    def diverged(k, exc):
        return FilterDiverged(f"filter diverged at t = {truth.t_s[k]:g} s: {exc}")

    for k in range(n):
        geom = geometry_at(truth, k)
        if k > 0 and state is not None:
            t0 = time.perf_counter()
            try:
                state = bank.predict(state, geom_prev, truth.t_s[k] - truth.t_s[k - 1], cfg)
            except InputError as exc:  # the filter's own state: divergence, not bad input
                raise diverged(k, exc) from exc
            t_filter += time.perf_counter() - t0
        if track.mode == "lost" and settings.reacquire and state is not None:
            state = bank.end(state, truth.t_s[k], "track lost")
            state = carry_inertia(acquire(k), state)  # a new pose initialization
            track.restart(state, truth.t_s[k], geom)
            monitor = TrackMonitor()
        if schedule[k]:
            if schedule[k] == OUTAGE:
                skipped["outage"] = skipped.get("outage", 0) + 1
            else:
                t0 = time.perf_counter()
                action = as_action(source(k, geom, state))
                t1 = time.perf_counter()
                t_meas += t1 - t0
                if isinstance(action, Skip):
                    skipped[action.reason] = skipped.get(action.reason, 0) + 1
                elif isinstance(action, Reset):
                    if abs(action.state.t - truth.t_s[k]) > 1e-6:
                        raise InputError(
                            f"Reset state at t = {action.state.t:g} s applied at "
                            f"t = {truth.t_s[k]:g} s"
                        )
                    bank.end(state, truth.t_s[k], "reset by the measurement source")
                    state = action.state
                    skipped["reset"] = skipped.get("reset", 0) + 1
                    track.reset(float(truth.t_s[k]))
                    monitor = TrackMonitor()
                elif state is None:
                    raise InputError("the measurement source updated a run without a state")
                elif track.mode == "initiate":
                    fix = LineFix(float(truth.t_s[k]), action.measurements, geom)
                    started = track.add(fix, cfg)
                    if started is not None:
                        state = carry_inertia(started, state)
                elif track.mode == "track":
                    try:
                        state, stats = bank.update(state, geom, action.measurements, cfg)
                    except InputError as exc:
                        raise diverged(k, exc) from exc
                    used[k], rejected[k] = stats.used, stats.n_rejected
                    for r, c in stats.rejected.items():
                        by_reason[r] += c
                    nis.extend(stats.nis)
                    if watch:
                        monitor_update(
                            monitor, truth.t_s[k], stats.used, stats.n_rejected, stats.nis
                        )
                        watch_covariance = True  # with the pose below, once per step
                    if updated is not None:
                        updated(truth.t_s[k], stats)
                t_filter += time.perf_counter() - t1
        geom_prev = geom
        if progress is not None and (k % 200 == 0 or k == n - 1):
            progress((k + 1) / n)
        if state is None:
            mode[k] = track.mode
            for key in ("q", "t", "sp", "sa", "roe", "w"):
                out[key][k] = np.nan
            continue
        q, t = predicted_pose(state, geom)
        sp, sa = pose_sigma_camera(state, geom)
        if watch_covariance:
            monitor_covariance(monitor, truth.t_s[k], float(np.linalg.norm(sp)), np.linalg.norm(t))
            watch_covariance = False
        if monitor.lost and track.mode == "track":
            track.lose(monitor.lost_at_s, monitor.reason)
        state = bank.step(state, float(truth.t_s[k]), track.mode == "track")
        mode[k] = track.mode
        out["q"][k], out["t"][k], out["sp"][k], out["sa"][k] = q, t, sp, sa
        out["roe"][k], out["w"][k] = state.roe, relative_rate(state, geom)
        if state.inertia_l is not None:
            out["kr"][k], out["ks"][k], out["ka"][k] = inertia_sigmas(state)
        if state.adapt is not None:
            out["lam"][k] = state.adapt.scale
        out["ea"][k] = state.euler_active
        if state.accel_rtn is not None:
            sl = state.accel_slice
            out["acc"][k] = np.r_[state.accel_rtn, np.sqrt(np.diag(state.P[sl, sl]))]
    run = FilterRun(
        t_s=np.asarray(truth.t_s),
        q_c_t=out["q"],
        t_c=out["t"],
        sigma_pos_c=out["sp"],
        sigma_att_c=out["sa"],
        roe=out["roe"],
        omega_t=out["w"],
        used=used,
        rejected=rejected,
        skipped=skipped,
        nis=nis,
        timings_s={"measurements": t_meas, "filter": t_filter},
        inertia_ratios=out["kr"],
        inertia_ratio_sigma=out["ks"],
        inertia_axes_sigma=out["ka"],
        noise_scale=out["lam"],
        euler_active=out["ea"],
        accel_rtn=out["acc"],
        final_state=state,
        tracking=mode == "track",
        mode=mode.astype(str),
        track_events=track.events,
        track_lost_at_s=track.first_lost_at_s,
        track_lost_reason=track.first_lost_reason,
        inertia_bank=bank.finish(state, float(truth.t_s[-1])),
    )
    run.rejected_by_reason = by_reason
    run.e_t, run.e_r = pose_errors(truth.q_c_t, truth.t_c, run.q_c_t, run.t_c)
    return run


class _TrackStart:
    """The simulated loop's track life cycle: "initiate" (collect line fixes, then the batch fit
    of `navigation.initiation`), "track" (the MEKF updates) and "lost" (the divergence monitor's
    verdict; a new pose initialization restarts the initiation when the run re-acquires).
    Every change is an event (t, kind, detail)."""

    def __init__(self, settings: RunSettings, prior: FilterState | None, geom: ServicerGeometry):
        self.config = settings.initiation
        self.inertia_prior = settings.inertia_prior
        self.events: list = []
        self.first_lost_at_s = self.first_lost_reason = None
        self.failures = 0
        if prior is None:  # the source starts the run (a Reset): acquiring until then
            self.prior, self.prior_geom, self.fixes, self.mode = None, None, [], "acquire"
        else:
            self.restart(prior, prior.t, geom, initial=True)

    def reset(self, t: float) -> None:
        """The measurement source reset the filter (its own track initiation): tracking."""
        self.fixes, self.failures, self.mode = [], 0, "track"
        self.events.append((float(t), "track", "reset by the measurement source"))

    def restart(
        self, prior: FilterState, t: float, geom: ServicerGeometry, initial: bool = False
    ) -> None:
        self.prior, self.prior_geom, self.fixes, self.failures = prior, geom, [], 0
        self.mode = "track" if self.config is None else "initiate"
        if not initial:
            self.events.append((float(t), "reacquired", "new pose initialization"))
        if self.config is None:
            self.events.append((float(t), "track", "from the a-priori state (no initiation)"))

    def add(self, fix: LineFix, cfg: FilterConfig) -> FilterState | None:
        """Add an epoch's lines; once `n_fixes` are in, fit. Returns the started state or None."""
        self.fixes.append(fix)
        if len(self.fixes) < self.config.n_fixes:
            return None
        res = initiate(
            self.fixes, cfg, self.prior, self.inertia_prior, self.config, self.prior_geom
        )
        if res.ok:
            self.mode = "track"
            self.events.append((fix.t, "track", f"initiated from {len(self.fixes)} epochs"))
            return res.state
        self.failures += 1
        self.events.append((fix.t, "initiation_failed", res.reason))
        self.fixes.pop(0)  # slide the window: an inconsistent epoch leaves it
        if self.failures >= 3 * self.config.n_fixes:
            self.lose(fix.t, "track initiation failed repeatedly")
        return None

    def lose(self, t: float, reason: str) -> None:
        self.mode = "lost"
        self.events.append((float(t), "lost", reason))
        if self.first_lost_at_s is None:
            self.first_lost_at_s, self.first_lost_reason = float(t), reason


# ---------------------------------------------------------------------------------------------
def inertia_prior(scenario, model=None) -> InertiaPrior | None:
    """The filter's a-priori inertia (None unless Euler dynamics with estimated inertia): the
    scenario's `filter.inertia_kg_m2` if given, else the homogeneous-solid inertia of the
    target model's own geometry (`models.mass.model_inertia`). Never the truth's."""
    f = scenario.filter
    if f.attitude_dynamics != "euler" or not f.estimate_inertia:
        return None
    if f.inertia_kg_m2 is not None:
        J, source = np.asarray(f.inertia_kg_m2, float), "filter.inertia_kg_m2"
    else:
        from ..models import load_wireframe
        from ..models.mass import model_inertia

        model = model or load_wireframe(scenario.target.spacecraft.model or "tango")
        J, how = model_inertia(model)
        source = f"model {model.name!r} ({how}, homogeneous)"
    return InertiaPrior(
        tuple(map(tuple, np.diag(J) if J.shape == (3,) else J)),
        ratio_sigma=f.inertia_ratio_sigma,
        axes_sigma_rad=float(np.deg2rad(f.inertia_axes_sigma_deg)),
        source=source,
    )


def settings_from_scenario(scenario, seed: int | None = None, model=None) -> RunSettings:
    """RunSettings from a validated Scenario (docs/scenarios.md)."""
    m, f = scenario.measurements, scenario.filter
    fixed = f.attitude_dynamics == "euler" and not f.estimate_inertia
    return RunSettings(
        interval_s=m.interval_s,
        lines=m.lines,
        pixel_noise_px=m.pixel_noise_px,
        min_length_px=m.min_length_px,
        seed=m.seed if seed is None else int(seed),
        filter=FilterConfig(
            accel_noise_m_s2=f.accel_noise_m_s2,
            alpha_noise_rad_s2=f.alpha_noise_rad_s2,
            alpha_noise_euler_rad_s2=f.alpha_noise_euler_rad_s2,
            gate_sigma=f.gate_sigma,
            min_length_px=min(m.min_length_px, FilterConfig().min_length_px),
            min_sin_angle=f.min_sin_angle,
            dynamics=f.dynamics,
            iterations=f.iterations,
            rate_model=f.rate_model,
            attitude_dynamics=f.attitude_dynamics,
            inertia_kg_m2=f.inertia_kg_m2 if fixed else None,
            estimate_inertia=f.attitude_dynamics == "euler" and f.estimate_inertia,
            inertia_walk=f.inertia_walk,
            gravity_gradient=f.gravity_gradient,
            inertia_excitation_deg=f.inertia_excitation_deg,
            adaptive_noise=f.adaptive_noise,
            adapt_time_s=f.adapt_time_s,
            empirical_accel=f.empirical_accel,
            empirical_accel_time_s=f.empirical_accel_time_s,
            empirical_accel_floor_m_s2=f.empirical_accel_floor_m_s2,
            empirical_accel_ballistic_m2_kg=f.empirical_accel_ballistic_m2_kg,
        ),
        initial=InitialErrors(
            position_m=tuple(f.position_error_m),
            attitude_deg=tuple(f.attitude_error_deg),
            velocity_m_s=tuple(f.velocity_error_m_s),
            omega_deg_s=tuple(f.omega_error_deg_s),
        ),
        outages_s=tuple(tuple(map(float, iv)) for iv in scenario.outages.intervals_s),
        inertia_prior=inertia_prior(scenario, model),
        initiation=InitiationConfig(n_fixes=f.initiation_fixes) if f.initiation_fixes else None,
        reacquire=f.reacquire,
        inertia_bank=(InertiaBankConfig(time_s=f.inertia_bank_time_s) if f.inertia_bank else None),
    )


def attitude_model_label(cfg: FilterConfig) -> str:
    """Which attitude model the filter ran (for reports and Table 4)."""
    if cfg.attitude_dynamics == "constant_rate":
        label = f"constant {cfg.rate_model} rate (paper)"
    elif cfg.estimate_inertia:
        label = "Euler, inertia estimated"
    else:
        label = "Euler, inertia fixed"
    return label + (", adaptive noise" if cfg.adaptive_noise else "")


def truth_model_label(scenario) -> str:
    t = scenario.truth
    parts = [
        f"{t.gravity_model} {t.gravity_degree}x{t.gravity_degree}"
        if t.gravity_degree > 1
        else "point-mass Earth"
    ]
    parts += [
        name for name, on in (("drag", t.drag), ("SRP", t.srp), ("Sun/Moon", t.sun_moon)) if on
    ]
    return ", ".join(parts)


def run_facts(scenario, truth, settings: RunSettings, run: FilterRun, lines, pixel_noise_px):
    """The summary keys of every run besides the statistics: duration, interval, measurement
    kind (`lines`, `pixel_noise_px`), seed and models, and the inertia estimate if any."""
    facts = {
        "duration_s": float(truth.t_s[-1] - truth.t_s[0]),
        "interval_s": settings.interval_s,
        "lines": lines,
        "pixel_noise_px": pixel_noise_px,
        "seed": settings.seed,
        "dynamics": settings.filter.dynamics,
        "attitude_model": attitude_model_label(settings.filter),
        "truth_model": truth_model_label(scenario),
    }
    inertia = inertia_summary(run, scenario.target.spacecraft.inertia, settings.inertia_prior)
    if inertia is not None:
        facts["inertia"] = inertia
    acc = run.accel_rtn
    if acc is not None and np.isfinite(acc[-1]).all():
        facts["empirical_accel_rtn_m_s2"] = {
            "final": acc[-1, :3].tolist(),
            "final_sigma": acc[-1, 3:].tolist(),
            "prior_sigma": acc[np.isfinite(acc[:, 3])][0, 3:].tolist(),
        }
    return facts


@dataclass
class ScenarioResult:
    scenario: object
    truth: object
    run: FilterRun
    summary: dict
    out_dir: object = None


def run_scenario(
    scenario,
    out_dir=None,
    seed: int | None = None,
    truth=None,
    progress: Callable[[str, float], None] | None = None,
    source_factory=None,
) -> ScenarioResult:
    """The main job: truth, measurements, filter, errors, and (with `out_dir`) the files.

    progress(stage, fraction) is called with stage in {"truth", "filter", "report"}.
    `source_factory(truth, model, camera, settings)` replaces the simulated line measurements
    (e.g. images in the loop).
    """
    from pathlib import Path

    from ..models import load_wireframe
    from ..simulation.truth import simulate_truth

    def prog(stage):
        return None if progress is None else (lambda f: progress(stage, f))

    seed = check_run(scenario, seed)  # before computing: nothing runs on bad input
    if out_dir is not None:
        out_dir = check_output_dir(out_dir)
    timings = {}
    t0 = time.perf_counter()
    model = load_wireframe(scenario.target.spacecraft.model or "tango")
    camera = scenario.camera.load()
    if truth is None:
        truth = simulate_truth(scenario, progress=prog("truth"))
    timings["truth"] = time.perf_counter() - t0
    settings = settings_from_scenario(scenario, seed, model)
    source = (source_factory or simulated_source)(truth, model, camera, settings)
    run = run_filter(truth, model, camera, settings, source=source, progress=prog("filter"))
    timings.update(run.timings_s)
    duration = float(truth.t_s[-1] - truth.t_s[0])
    window, notes = steady_state_window(settings.steady_state_window_s, duration)
    summary = {
        "scenario": scenario.name,
        **evidence_status(run, settings.interval_s, settings.outages_s, window, notes),
        **run.summary(window),
        **run_facts(scenario, truth, settings, run, settings.lines, settings.pixel_noise_px),
    }
    if run.final_state is not None and run.final_state.adapt is not None:
        from ..navigation.adaptive import SOURCES

        lam = run.noise_scale
        m = run.t_s >= run.t_s[-1] - settings.steady_state_window_s
        summary["noise_scale"] = {
            name: {"final": float(lam[-1, j]), "steady_state_median": float(np.median(lam[m, j]))}
            for j, name in enumerate(SOURCES)
        }
    result = ScenarioResult(scenario, truth, run, summary)
    if out_dir is not None:
        from . import report

        t1 = time.perf_counter()
        with staged_dir(out_dir) as out:  # all old or all new (io_atomic)
            report.write_time_series(out, truth, run)
            figs = report.plot_errors(out, scenario.name, run, settings.outages_s)
            figs.append(report.plot_trajectory(out, {scenario.name: truth}))
            if "inertia" in summary:
                f = report.plot_inertia(
                    out, scenario.name, run, summary["inertia"], settings.outages_s
                )
                if f:
                    figs.append(f)
            timings["report"] = time.perf_counter() - t1
            timings["total"] = time.perf_counter() - t0
            summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
            report.write_json(out / "summary.json", summary)
            report.write_run_report(out, scenario, summary, figs)
        result.out_dir = Path(out_dir)
    else:
        timings["total"] = time.perf_counter() - t0
        summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
    return result
