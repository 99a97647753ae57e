"""Divergence monitor: a diverged run says "track lost" (with the time), a healthy one does not."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from spacepose.errors import InputError
from spacepose.navigation.monitor import (
    MonitorConfig,
    TrackMonitor,
    monitor_covariance,
    monitor_update,
    time_averaged_nis,
)


def _feed(mon, epochs):
    for k, (used, rejected, nis) in enumerate(epochs):
        monitor_update(mon, float(k), used, rejected, nis)
    return mon


def test_no_verdict_before_the_window_is_full_then_rejections_declare_it_lost():
    mon = _feed(TrackMonitor(MonitorConfig(window_epochs=10)), [(0, 4, [])] * 9)
    assert not mon.lost  # 36 of 36 rejected, but only 9 epochs: the acquisition transient
    _feed(mon, [(0, 4, [])])
    assert mon.lost and "rejected" in mon.reason


def test_large_accepted_innovations_declare_it_lost_and_it_stays_lost():
    mon = _feed(TrackMonitor(MonitorConfig(window_epochs=10)), [(4, 0, [9.0] * 8)] * 10)
    assert mon.lost and "NIS" in mon.reason
    t = mon.lost_at_s
    _feed(mon, [(4, 0, [1.0] * 8)] * 20)
    assert mon.lost_at_s == t


def test_a_covariance_that_no_longer_knows_where_the_target_is_declares_it_lost():
    young = monitor_covariance(TrackMonitor(), 1.0, 1.0, 3.75)
    assert not young.lost  # the start's transient (the window is not full): no verdict
    mon = _feed(TrackMonitor(MonitorConfig(window_epochs=10)), [(4, 0, [1.0] * 8)] * 10)
    monitor_covariance(mon, 5.0, 0.5, 3.75)  # 13 % of the range: tracking
    assert not mon.lost
    monitor_covariance(mon, 6.0, 1.2, 3.75)  # 32 %
    assert mon.lost and mon.lost_at_s == 6.0 and "1-sigma" in mon.reason
    full = _feed(TrackMonitor(MonitorConfig(window_epochs=10)), [(4, 0, [1.0] * 8)] * 10)
    assert monitor_covariance(full, 1.0, float("nan"), 3.75).lost


def test_a_healthy_window_is_not_lost():
    healthy = [(4, 0, [1.2, 0.7] * 4)] * 50 + [(3, 1, [2.0] * 6)] * 10
    assert not _feed(TrackMonitor(), healthy).lost


def _consistent_epochs(rng, n, scalars, scale=1.0):
    """Update epochs of a filter whose innovations are `scale`^0.5 x its prediction: per-scalar
    NIS scale * chi-square(1)."""
    return [(scalars // 2, 0, list(scale * rng.chisquare(1, scalars))) for _ in range(n)]


def test_time_averaged_nis_fires_at_its_false_alarm_rate_and_catches_inconsistency():
    """On consistent innovations the 5-epoch test fires at ~nis_alpha per epoch (it needs no
    full 60-epoch window); on innovations whose variance is twice the filter's prediction (3
    sigma bounds too tight by 1.4x) it fires within a few epochs; off by default."""
    cfg = MonitorConfig(nis_window=5, nis_alpha=0.01)
    rng = np.random.default_rng(3)
    alarms = epochs = 0
    mon = TrackMonitor(cfg)
    for k, (u, r, nis) in enumerate(_consistent_epochs(rng, 6000, 12)):
        monitor_update(mon, float(k), u, r, nis)
        epochs += len(mon.window) >= cfg.nis_window
        if mon.lost:
            assert "time-averaged NIS" in mon.reason and "3-sigma" in mon.reason
            alarms += 1
            mon = TrackMonitor(cfg)
    assert 0.4 * cfg.nis_alpha < alarms / epochs < 1.8 * cfg.nis_alpha, alarms / epochs
    first = []
    for _ in range(40):
        mon = _feed(TrackMonitor(cfg), _consistent_epochs(rng, 30, 12, scale=2.0))
        assert mon.lost
        first.append(mon.lost_at_s + 1)
    assert np.median(first) <= 8
    assert not _feed(TrackMonitor(), _consistent_epochs(rng, 30, 12, scale=2.0)).lost  # off


def test_time_averaged_nis_sum_and_bound():
    mon = _feed(TrackMonitor(MonitorConfig(nis_window=3)), [(2, 0, [1.0] * 4)] * 2)
    assert np.isnan(time_averaged_nis(mon.window, 3, 1e-3)[0]) and not mon.lost  # not full
    _feed(mon, [(2, 0, [1.0] * 4)])
    s, bound, beyond = time_averaged_nis(mon.window, 3, 1e-3)
    assert s == 12.0 and bound == pytest.approx(chi2.ppf(0.999, 12)) and not beyond
    assert _feed(TrackMonitor(MonitorConfig(nis_window=3)), [(2, 0, [4.0] * 4)] * 3).lost
    # an epoch without accepted lines adds no dof; NaN counts as beyond
    empty = _feed(TrackMonitor(MonitorConfig(nis_window=2)), [(0, 3, [])] * 2)
    assert not time_averaged_nis(empty.window, 2, 1e-3)[2] and not empty.lost
    assert not time_averaged_nis(mon.window, 0, 1e-3)[2]  # window 0: off
    assert _feed(TrackMonitor(MonitorConfig(nis_window=1)), [(1, 0, [float("nan")] * 2)]).lost
    with pytest.raises(InputError, match="nis_window"):
        MonitorConfig(nis_window=-1)
    with pytest.raises(InputError, match="nis_window"):
        MonitorConfig(window_epochs=10, nis_window=11)
    with pytest.raises(InputError, match="nis_alpha"):
        MonitorConfig(nis_alpha=0.0)


@pytest.fixture(scope="module")
def roe3():
    from spacepose.simulation import load_scenario, with_overrides

    return with_overrides(load_scenario("roe3"), {"duration_s": 300.0})


def test_a_diverging_run_is_declared_lost_and_marked(roe3):
    """roe3 at 2 s intervals with noise seed 7 diverges from the Table 3 errors (the stress
    campaign's case): the run says so, with the time, and marks the samples after it."""
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import with_overrides

    paper_start = {"filter.initiation_fixes": 0, "filter.reacquire": False}
    r = run_scenario(with_overrides(roe3, {"measurements.interval_s": 2.0, **paper_start}), seed=7)
    tr = r.summary["track"]
    assert tr["lost"] and 100.0 <= tr["lost_at_s"] <= 200.0
    assert r.summary["status"] == "failed"
    assert any("track lost" in x for x in r.summary["status_reasons"])
    lost = r.run.t_s >= tr["lost_at_s"]
    assert not r.run.tracking[lost].any() and r.run.tracking[~lost].all()
    assert r.summary["position_error_m"]["rms_3d"] > 1.0  # it really diverged


def test_a_lost_track_is_reacquired_and_converges(roe3):
    """The same divergent start with re-acquisition on: the loss is reported with its time, a
    new (simulated) pose initialization restarts the track initiation, the run converges, the
    samples between loss and new track are marked, and a steady-state window after the new
    track makes it a warning (a window over the loss would make it a failure)."""
    from spacepose.analysis.evidence import evidence_status
    from spacepose.analysis.run import run_filter, settings_from_scenario
    from spacepose.models import load_wireframe
    from spacepose.simulation import with_overrides
    from spacepose.simulation.truth import simulate_truth

    sc = with_overrides(roe3, {"measurements.interval_s": 2.0, "filter.initiation_fixes": 0})
    truth = simulate_truth(sc)
    run = run_filter(
        truth, load_wireframe("tango"), sc.camera.load(), settings_from_scenario(sc, 7)
    )
    tr = run.summary(100.0)["track"]
    assert tr["lost"] and tr["losses"] == 1 and tr["reacquisitions"] == 1
    assert tr["final_mode"] == "track" and tr["window_tracking_fraction"] == 1.0
    gap = (run.t_s >= tr["lost_at_s"]) & ~run.tracking
    assert gap.any() and run.tracking[run.t_s > tr["lost_at_s"] + 60].all()
    assert np.linalg.norm(run.e_t[-100:], axis=1).max() < 0.05
    ev = evidence_status(run, 2.0, (), 100.0)
    assert ev["status"] == "warning" and any("re-acquired" in x for x in ev["status_reasons"])
    assert evidence_status(run, 2.0, (), 300.0)["status"] == "failed"


def test_track_initiation_prevents_the_divergence(roe3):
    """With track initiation (the default) the same seed converges without a loss; only the
    initiation's samples are marked as not tracking."""
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import with_overrides

    r = run_scenario(with_overrides(roe3, {"measurements.interval_s": 2.0}), seed=7)
    tr = r.summary["track"]
    assert not tr["lost"] and tr["first_track_s"] == pytest.approx(10.0)
    assert not r.run.tracking[r.run.t_s - r.run.t_s[0] < 10.0].any()
    assert r.run.tracking[r.run.t_s - r.run.t_s[0] >= 10.0].all()
    assert tr["time_to_converge_s"] is not None and tr["time_to_converge_s"] < 60.0


def test_a_converging_run_is_not_lost(roe3):
    from spacepose.analysis.run import run_scenario

    r = run_scenario(roe3)
    first = r.summary["track"]["first_track_s"]
    assert not r.summary["track"]["lost"] and first is not None
    assert r.run.tracking[r.run.t_s - r.run.t_s[0] >= first].all()
