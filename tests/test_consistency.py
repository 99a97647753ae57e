"""Two-sided consistency of the navigation filter: does its covariance tell the truth?

A filter whose covariance is too small (over-confident) or too large (pessimistic) passes
accuracy tests and one-sided "inside 3-sigma" checks; here the normalised estimation error
squared (NEES) of the whole 12-D error state and of the 6-D pose in the camera, and the
normalised innovation squared (NIS) of every scalar update, averaged over seeded runs, must lie
inside two-sided chi-square bounds. A filter made 2x over-confident (the measurement-noise
term of the Joseph update x 0.25) or 2x pessimistic (x 4) fails them
(`benchmarks/mutations.py` checks that).

The fast loop is self-contained and independent of the filter's models: two-body orbits by
Kepler's equation for both spacecraft, the target's velocity kicked by white RTN acceleration
and its inertial rate by white angular acceleration (the densities the filter assumes), a
servicer pointing its camera along -T, 4 random Tango edges per second with Gaussian end-point
noise on an ideal PRISMA camera, initial errors drawn from the filter's own initial covariance.
The truth error state is computed from the orbital elements (`roe_from_elements`) and the
attitudes, so every NEES is exact up to linearisation. One short case on roe3's full-force
truth (GGM05S, drag, SRP, Sun/Moon, Euler-tumbling target) checks the 6-D pose NEES where the
filter's models are only approximations.

The filter configuration is pinned explicitly (not the defaults): constant-rate attitude model
with the inertial rate, Keplerian ROE dynamics, iterated update.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
from scipy.stats import chi2

from spacepose import rotations as rot
from spacepose.camera import Camera, load_camera
from spacepose.lines import line_normals_from_pixels
from spacepose.models import load_wireframe
from spacepose.navigation import (
    FilterConfig,
    ServicerGeometry,
    initialize_state,
    predict,
    predicted_pose,
    update_lines,
)
from spacepose.navigation.mekf import FilterState, pose_covariance_camera
from spacepose.orbits import (
    KeplerianElements,
    elements_from_roe,
    relative_rtn,
    roe_from_elements,
    rtn_matrix,
)

CONFIG = FilterConfig(
    accel_noise_m_s2=5e-5,
    alpha_noise_rad_s2=1e-4,
    gate_sigma=5.0,
    min_length_px=15.0,
    min_sin_angle=2e-3,
    dynamics="keplerian",
    iterations=10,
    rate_model="inertial",
    attitude_dynamics="constant_rate",
    inertia_kg_m2=None,
)
CHIEF0 = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.3, 0.2)
ROE0 = np.array([0.0, -10.0, 0.0, 0.2, 0.3, 0.0]) / CHIEF0.a  # 10 m behind, small e/i vectors
R_C_RTN = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # C1 = R, C2 = N, C3 = -T
_PRISMA = load_camera("prisma")
CAMERA = Camera(K=_PRISMA.K, width=_PRISMA.width, height=_PRISMA.height)  # no distortion
EDGES = load_wireframe("tango").segments()
# initial 1-sigma per camera axis: position (m), attitude (deg), velocity (m/s), rate (deg/s)
SIGMA0 = (0.01, 1.0, 0.002, 0.1)
P_BAND = 0.999  # two-sided probability of the chi-square bands


@dataclass
class Mount:
    R_c_s: np.ndarray
    r_cam_s: np.ndarray


IDENTITY_MOUNT = Mount(np.eye(3), np.zeros(3))


def chi2_band(n_runs: int, dof: int, p: float = P_BAND) -> tuple[float, float]:
    """Two-sided bounds of the average of `n_runs` independent chi-square(dof) samples.

    Averaging the same runs over several (correlated) times as well keeps the mean and cannot
    increase the variance, so the band of a single time is conservative for it."""
    a = (1.0 - p) / 2.0
    lo, hi = chi2.ppf([a, 1.0 - a], dof * n_runs) / n_runs
    return float(lo), float(hi)


def _truth_view(chief: KeplerianElements, deputy: KeplerianElements, q_i_t, mount: Mount):
    """(geometry, roe, q_s_t, q_c_t, t_c) from the two orbits and the target's attitude, with
    the camera placed physically (lever arm r_cam_s from the servicer CM, axes R_c_s)."""
    rc, vc = chief.to_cartesian()
    rd, vd = deputy.to_cartesian()
    R_rtn_i = rtn_matrix(rc, vc)
    R_s_rtn = mount.R_c_s.T @ R_C_RTN  # the servicer attitude that points the camera at -T
    q_s_t = rot.quat_multiply(rot.quat_from_dcm(R_s_rtn @ R_rtn_i), q_i_t)
    w_rtn = np.array([0.0, 0.0, np.linalg.norm(np.cross(rc, vc)) / (rc @ rc)])  # two-body
    geom = ServicerGeometry(
        chief=chief,
        R_c_rtn=R_C_RTN,
        R_c_s=mount.R_c_s,
        r_cam_s=mount.r_cam_s,
        omega_s=R_s_rtn @ w_rtn,
    )
    rho, _ = relative_rtn(rc, vc, rd, vd)
    t_c = R_C_RTN @ (rho - R_s_rtn.T @ mount.r_cam_s)
    q_c_t = rot.quat_multiply(rot.quat_from_dcm(mount.R_c_s), q_s_t)
    return geom, roe_from_elements(chief, deputy), q_s_t, q_c_t, t_c


def _lines(rng, q_c_t, t_c, sigma_px: float, n_lines: int):
    idx = rng.choice(len(EDGES), n_lines, replace=False)
    p1, p2 = EDGES[idx, 0], EDGES[idx, 1]
    R = rot.dcm_from_quat(q_c_t)
    uv1 = CAMERA.project(p1 @ R.T + t_c) + sigma_px * rng.normal(size=(n_lines, 2))
    uv2 = CAMERA.project(p2 @ R.T + t_c) + sigma_px * rng.normal(size=(n_lines, 2))
    return line_normals_from_pixels(uv1, uv2, CAMERA, sigma_px, p1, p2)


def two_body_run(
    seed: int,
    config: FilterConfig = CONFIG,
    n_steps: int = 50,
    dt: float = 1.0,
    sigma_px: float = 2.0,
    n_lines: int = 4,
    mount: Mount = IDENTITY_MOUNT,
    scale_sigma: float = 0.0,
) -> dict:
    """One seeded closed loop; per step the posterior NEES of the 12-D error state, of its ROE
    block (6) and of the 6-D camera pose, the NIS of every scalar update and the pose error.
    `scale_sigma`: each step's lines are seen at (1 + s) times the true position, s ~ N(0,
    scale_sigma^2) drawn per step (an error common to the lines of a frame)."""
    rng = np.random.default_rng([seed, 15])
    q_acc, q_alpha = config.accel_noise_m_s2**2, config.alpha_noise_rad_s2**2
    chief = CHIEF0
    deputy = elements_from_roe(chief, ROE0)
    q_i_t = rot.random_quaternion(rng)
    w_t = np.deg2rad([3.0, -1.0, 2.0]) * rng.uniform(0.5, 1.0)  # inertial rate, target axes
    geom, roe, q_s_t, q_c_t, t_c = _truth_view(chief, deputy, q_i_t, mount)
    s_pos, s_att, s_vel, s_w = SIGMA0
    P0 = initialize_state(
        0.0,
        q_c_t,
        t_c,
        geom,
        sigma_pos_c=[s_pos] * 3,
        sigma_att_c=np.deg2rad([s_att] * 3),
        sigma_vel_c=[s_vel] * 3,
        sigma_omega_c=np.deg2rad([s_w] * 3),
        rate_model="inertial",
    ).P
    x0 = np.linalg.cholesky(P0) @ rng.normal(size=12)  # error = truth (-) estimate ~ N(0, P0)
    est = FilterState(
        0.0,
        roe - x0[:6] / chief.a,
        rot.quat_multiply(q_s_t, rot.quat_from_mrp(-x0[6:9])),
        w_t - x0[9:],
        P0,
        chief.a,
        "inertial",
    )
    out = {k: [] for k in ("nees", "nees_roe", "nees_pose", "nis", "e_t", "e_r")}
    for _ in range(n_steps):
        geom_prev = geom
        # truth: Kepler for both, a velocity kick (white acceleration) on the target in RTN
        chief = chief.propagate(dt)
        rd, vd = deputy.propagate(dt).to_cartesian()
        rc, vc = chief.to_cartesian()
        vd = vd + rtn_matrix(rc, vc).T @ (np.sqrt(q_acc * dt) * rng.normal(size=3))
        deputy = KeplerianElements.from_cartesian(rd, vd)
        q_i_t = rot.quat_integrate(q_i_t, w_t, dt)
        w_t = w_t + np.sqrt(q_alpha * dt) * rng.normal(size=3)
        geom, roe, q_s_t, q_c_t, t_c = _truth_view(chief, deputy, q_i_t, mount)
        # filter
        est = predict(est, geom_prev, dt, config)
        t_seen = t_c * (1.0 + scale_sigma * rng.normal()) if scale_sigma > 0 else t_c
        est, stats = update_lines(est, geom, _lines(rng, q_c_t, t_seen, sigma_px, n_lines), config)
        out["nis"].extend(stats.nis)
        a_err = rot.mrp_from_quat(rot.quat_multiply(rot.quat_conj(est.q_s_t), q_s_t))
        x = np.r_[est.a_ref * (roe - est.roe), a_err, w_t - est.omega_t]
        out["nees"].append(x @ np.linalg.solve(est.P, x))
        out["nees_roe"].append(x[:6] @ np.linalg.solve(est.P[:6, :6], x[:6]))
        q_e, t_e = predicted_pose(est, geom)
        e = np.r_[t_c - t_e, rot.rotvec_from_quat(rot.quat_multiply(q_c_t, rot.quat_conj(q_e)))]
        out["nees_pose"].append(e @ np.linalg.solve(pose_covariance_camera(est, geom), e))
        out["e_t"].append(e[:3])
        out["e_r"].append(e[3:])
    return {k: np.asarray(v) for k, v in out.items()}


def campaign(seeds, **kw) -> dict:
    runs = [two_body_run(s, **kw) for s in seeds]
    return {k: np.array([r[k] for r in runs]) for k in runs[0] if k != "nis"} | {
        "nis": np.concatenate([r["nis"] for r in runs])
    }


def _assert_inside(value: float, band: tuple[float, float], what: str):
    lo, hi = band
    assert lo <= value <= hi, (
        f"{what} = {value:.3f} outside its two-sided {P_BAND:.1%} chi-square band "
        f"[{lo:.3f}, {hi:.3f}]: " + ("over-confident" if value > hi else "pessimistic")
    )


# ---------------------------------------------------------------------------------------------
N_SEEDS = 12


@pytest.fixture(scope="module")
def fast_loop():
    return campaign(range(N_SEEDS))


def test_anees_of_the_whole_error_state_is_inside_two_sided_bounds(fast_loop):
    _assert_inside(float(fast_loop["nees"].mean()), chi2_band(N_SEEDS, 12), "ANEES (12-D)")
    # ROE block alone (the translational half: process noise of the relative orbit)
    _assert_inside(float(fast_loop["nees_roe"].mean()), chi2_band(N_SEEDS, 6), "ANEES (ROE)")


def test_anees_of_the_camera_pose_is_inside_two_sided_bounds(fast_loop):
    _assert_inside(float(fast_loop["nees_pose"].mean()), chi2_band(N_SEEDS, 6), "ANEES (pose)")
    # the second half of the run alone: no drift of the consistency as P shrinks
    half = fast_loop["nees_pose"].shape[1] // 2
    _assert_inside(
        float(fast_loop["nees_pose"][:, half:].mean()), chi2_band(N_SEEDS, 6), "ANEES (pose, late)"
    )


def test_nis_per_scalar_is_inside_two_sided_bounds(fast_loop):
    nis = fast_loop["nis"]
    # most lines used (2 scalars each); random Tango edges include some below min_length_px
    assert len(nis) > 0.7 * N_SEEDS * 50 * 4 * 2
    _assert_inside(float(nis.mean()), chi2_band(len(nis), 1), "mean NIS per scalar")


def test_chi2_band_is_two_sided_and_narrows_with_runs():
    lo, hi = chi2_band(1, 6)
    assert lo < 0.5 and hi > 20.0
    lo, hi = chi2_band(100, 6)
    assert 4.5 < lo < 6.0 < hi < 7.5
    assert chi2_band(100, 6, p=0.95) == pytest.approx(
        tuple(chi2.ppf([0.025, 0.975], 600) / 100), rel=1e-12
    )


def test_closed_loop_with_a_mounted_camera_is_accurate_and_consistent():
    """Camera rotated 25/-40/70 deg in the servicer and 1.1 m from its centre of mass: the
    truth places it physically; the filter must neither be biased nor inconsistent."""
    R_c_s = rot.dcm_from_quat(rot.quat_from_rotvec(np.deg2rad([25.0, -40.0, 70.0])))
    mount = Mount(R_c_s, np.array([0.35, -0.6, 0.9]))
    seeds = range(100, 106)
    res = campaign(seeds, mount=mount, n_steps=40)
    _assert_inside(float(res["nees_pose"].mean()), chi2_band(len(seeds), 6), "ANEES (pose)")
    _assert_inside(float(res["nees"].mean()), chi2_band(len(seeds), 12), "ANEES (12-D)")
    # as accurate as with the camera at the centre of mass (same seeds, rms over the last 10 s:
    # 0.039 m / 0.60 deg mounted, 0.041 m / 0.65 deg at the centre of mass; limits 1.5x)
    assert np.sqrt(np.mean(np.sum(res["e_t"][:, -10:] ** 2, axis=2))) < 0.06
    assert np.rad2deg(np.sqrt(np.mean(np.sum(res["e_r"][:, -10:] ** 2, axis=2)))) < 0.9


# ---------------------------------------------------------------------------------------------
def test_full_force_short_run_pose_nees_is_inside_two_sided_bounds():
    """roe3's full-force truth (GGM05S 40x40, drag, SRP, Sun/Moon; target tumbling by Euler's
    equations) for 150 s: the Keplerian constant-rate filter's 6-D pose NEES (prior, at every
    update), averaged over seeds with their own noise and drawn initial errors, inside the
    two-sided band: its process noise covers what its models leave out, without hiding it."""
    from dataclasses import replace

    from spacepose.analysis.campaign import _PriorNees, drawn_initial_state
    from spacepose.analysis.montecarlo import draw_initial_errors
    from spacepose.analysis.run import run_filter, settings_from_scenario, simulated_source
    from spacepose.simulation import load_scenario, simulate_truth, with_overrides

    sc = with_overrides(
        load_scenario("roe3"),
        {
            "duration_s": 150.0,
            "filter.dynamics": "keplerian",
            "filter.rate_model": "inertial",
            "filter.attitude_dynamics": "constant_rate",
            "filter.iterations": 10,
            "filter.accel_noise_m_s2": 5e-5,
            "filter.alpha_noise_rad_s2": 1e-4,
            "filter.position_error_m": [0.01] * 3,
            "filter.attitude_error_deg": [1.0] * 3,
            "filter.velocity_error_m_s": [0.002] * 3,
            "filter.omega_error_deg_s": [0.1] * 3,
        },
    )
    assert sc.truth.gravity_degree > 1 and sc.truth.drag and sc.truth.srp and sc.truth.sun_moon
    truth = simulate_truth(sc)
    model, cam = load_wireframe("tango"), sc.camera.load()
    seeds = range(20, 28)
    nees = []
    for seed in seeds:
        st = settings_from_scenario(sc, seed=seed)
        assert st.filter.attitude_dynamics == "constant_rate" and st.filter.rate_model == "inertial"
        st = replace(st, filter=replace(st.filter, min_length_px=15.0))
        state0 = drawn_initial_state(truth, draw_initial_errors(sc, seed), st)
        rec = _PriorNees(truth, simulated_source(truth, model, cam, st))
        run_filter(truth, model, cam, st, source=rec, state0=state0)
        nees.append(np.asarray(rec.nees)[:, 0])
    nees = np.array(nees)
    _assert_inside(float(nees.mean()), chi2_band(len(seeds), 6), "ANEES (pose, full force)")


def test_covariance_stays_positive_definite_without_the_repair(monkeypatch):
    """The filter floors P's eigenvalues when round-off makes it indefinite (acquisition from
    1 m/s); in this well-conditioned loop the Joseph updates must never need that repair, or the
    repair would hide a broken update (every SPD assert after it would pass)."""
    from spacepose.navigation import mekf

    repaired = []
    keep = mekf._keep_positive_definite

    def watching(P):
        try:
            np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            repaired.append(P)
        return keep(P)

    monkeypatch.setattr(mekf, "_keep_positive_definite", watching)
    res = two_body_run(7, n_steps=30)
    assert np.all(np.isfinite(res["nees"]))
    assert repaired == []


def test_a_range_scale_error_common_to_a_frame_is_consistent_only_when_modelled():
    """Lines of each frame seen at (1 + s) times the true position, s ~ N(0, 1.5 %^2) per
    frame (at 10 m: 15 cm, ~1.5 px at the model's edges, beside 1 px of end-point noise):
    with FilterConfig.line_scale_sigma = 1.5 % the camera-pose ANEES is inside its two-sided
    band; taken as white line noise alone the filter is over-confident."""
    kw = dict(n_steps=40, sigma_px=1.0, n_lines=6, scale_sigma=0.015)
    seeds = range(100, 110)
    band = chi2_band(len(seeds), 6)
    modelled = campaign(seeds, config=replace(CONFIG, line_scale_sigma=0.015), **kw)
    _assert_inside(float(modelled["nees_pose"].mean()), band, "ANEES (pose, scale modelled)")
    white = campaign(seeds, **kw)
    assert float(white["nees_pose"].mean()) > band[1]
