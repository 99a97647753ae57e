"""The navigation filter in a closed loop on simulated truth (issue: core library)."""

from dataclasses import replace

import numpy as np
import pytest

from spacepose.analysis.run import (
    OUTAGE,
    UPDATE,
    run_filter,
    run_scenario,
    settings_from_scenario,
    update_schedule,
)
from spacepose.models import load_wireframe
from spacepose.simulation.scenario import TWO_BODY_TRUTH, load_scenario, with_overrides
from spacepose.simulation.truth import simulate_truth

TWO_BODY = dict(TWO_BODY_TRUTH)


@pytest.fixture(scope="module")
def two_body_roe1():
    """Target 10 m behind the servicer, tumbling at 3 deg/s, two-body orbits, one orbit."""
    sc = with_overrides(load_scenario("roe1"), TWO_BODY)
    return sc, simulate_truth(sc)


def test_closed_loop_two_body_reaches_accuracy_and_consistency(two_body_roe1):
    sc, truth = two_body_roe1
    assert truth.t_s[-1] > 5900  # one servicer orbit
    assert np.allclose(np.linalg.norm(truth.rho_rtn[0]), 10.0, atol=0.01)
    res = run_scenario(sc, truth=truth)
    s = res.summary
    # Table 3 initial errors: 0.1 m per axis, [1, 1, 10] deg, 1 m/s, 0.6 deg/s per axis.
    # Measured over noise seeds 1-8 (this truth): 3D rms 0.0144-0.0216 m (mean 0.0168, sd
    # 0.0024; this seed 0.0185), attitude 0.80-1.05 deg: limits from that spread, not at its edge
    assert s["position_error_m"]["rms_3d"] < 0.03
    assert s["attitude_error_deg"]["rms_3d"] < 1.5
    assert s["within_3sigma"]["position"] >= 0.95
    assert s["within_3sigma"]["attitude"] >= 0.95
    # consistency: normalised innovations average ~1 per scalar
    assert 0.7 < s["mean_nis"] < 1.3
    # the filter used nearly all the lines it was given
    assert s["measurements"]["used"] > 0.95 * 4 * 5900


def test_same_seed_same_trajectory_and_different_seed_differs(two_body_roe1):
    sc, truth = two_body_roe1
    sc = with_overrides(sc, {"duration_s": 120.0})
    short = simulate_truth(sc)
    model = load_wireframe("tango")
    cam = sc.camera.load()
    a = run_filter(short, model, cam, settings_from_scenario(sc, seed=5))
    b = run_filter(short, model, cam, settings_from_scenario(sc, seed=5))
    c = run_filter(short, model, cam, settings_from_scenario(sc, seed=6))
    np.testing.assert_array_equal(a.t_c, b.t_c)
    np.testing.assert_array_equal(a.q_c_t, b.q_c_t)
    assert not np.array_equal(a.t_c, c.t_c)


def test_plain_ekf_diverges_from_papers_velocity_error_but_iterated_update_converges():
    """Table 3's 1 m/s initial velocity error at ROE 3's 3.75 m range: the single-pass EKF
    update leaves the linear regime and loses the target; the iterated update converges."""
    sc = with_overrides(load_scenario("roe3"), {"duration_s": 300.0})
    truth = simulate_truth(sc)
    model = load_wireframe("tango")
    cam = sc.camera.load()
    initiated = settings_from_scenario(sc)
    # the paper's start: the MEKF from the a-priori state, no track initiation, no re-acquisition
    st = replace(initiated, initiation=None, reacquire=False)
    ekf = run_filter(truth, model, cam, replace(st, filter=replace(st.filter, iterations=1)))
    iekf = run_filter(truth, model, cam, st)
    assert np.linalg.norm(ekf.e_t[-1]) > 1.0
    assert np.linalg.norm(iekf.e_t[-60:], axis=1).max() < 0.05
    # track initiation (navigation.initiation) absorbs the velocity error before the MEKF runs:
    # even the single-pass EKF converges, and its samples before the first track say so
    ekf_init = run_filter(
        truth, model, cam, replace(initiated, filter=replace(st.filter, iterations=1))
    )
    assert np.linalg.norm(ekf_init.e_t[-60:], axis=1).max() < 0.05
    n_init = initiated.initiation.n_fixes * int(round(st.interval_s / sc.step_s))
    assert not ekf_init.tracking[:n_init].any() and ekf_init.tracking[n_init + 1 :].all()
    assert ekf_init.track_summary()["first_track_s"] == pytest.approx(n_init * sc.step_s)
    # a smaller velocity error (0.1 m/s) lets the paper's single-pass EKF converge too
    slow = replace(
        st,
        filter=replace(st.filter, iterations=1),
        initial=replace(st.initial, velocity_m_s=(0.1, 0.1, 0.1)),
    )
    ekf_slow = run_filter(truth, model, cam, slow)
    assert np.linalg.norm(ekf_slow.e_t[-60:], axis=1).max() < 0.05


@pytest.mark.parametrize(
    "overrides, seed",
    [
        ({"measurements.pixel_noise_px": 1.0}, 6),  # covariance collapse before the PD repair
        ({"measurements.interval_s": 3.0}, 5),  # 3 m predicted error at the first update
        ({"measurements.interval_s": 2.0}, 3),  # overshoot before the damped iterations
    ],
)
def test_acquisition_from_table3_errors_in_hard_cases(overrides, seed):
    """Cases where the undamped update diverged from Table 3's errors (1 m/s at 3.75 m)."""
    sc = with_overrides(load_scenario("roe3"), {"duration_s": 200.0, **overrides})
    truth = simulate_truth(sc)
    run = run_filter(
        truth, load_wireframe("tango"), sc.camera.load(), settings_from_scenario(sc, seed=seed)
    )
    assert np.linalg.norm(run.e_t[-20:], axis=1).max() < 0.05
    assert np.rad2deg(np.abs(run.e_r[-20:])).max() < 3.0
    assert run.rejected_by_reason["gated"] < 20


def test_update_schedule_one_update_per_interval_and_outages_marked():
    t = np.arange(0.0, 11.0)
    s = update_schedule(t, 2.0, [(3.5, 6.0)])
    assert np.flatnonzero(s).tolist() == [2, 4, 6, 8, 10]
    assert s[4] == s[6] == OUTAGE and s[2] == s[8] == s[10] == UPDATE
    # an interval shorter than the step: at most one update per step
    assert np.flatnonzero(update_schedule(t, 0.5)).tolist() == list(range(1, 11))
    # steps that are not multiples of the interval: the first step at or after each due time
    assert np.flatnonzero(update_schedule(np.arange(0.0, 10.0, 0.7), 2.0)).tolist() == [3, 6, 9, 12]
    assert len(update_schedule([], 1.0)) == 0
