"""Divergence monitor: a diverged run says "track lost" (with the time), a healthy one does not."""

from __future__ import annotations

import pytest

from spacepose.navigation.monitor import MonitorConfig, TrackMonitor, monitor_update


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


def test_a_healthy_window_is_not_lost():
    healthy = [(4, 0, [1.2, 0.7] * 4)] * 50 + [(3, 1, [2.0] * 6)] * 10
    assert not _feed(TrackMonitor(), healthy).lost


@pytest.fixture(scope="module")
def roe3():
    from spacepose.simulation import load_scenario, with_overrides

    return with_overrides(load_scenario("roe3"), {"duration_s": 300.0})


def test_a_diverging_run_is_declared_lost_and_marked(roe3):
    """roe3 at 2 s intervals with noise seed 7 diverges from the Table 3 errors (the stress
    campaign's case): the run says so, with the time, and marks the samples after it."""
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import with_overrides

    r = run_scenario(with_overrides(roe3, {"measurements.interval_s": 2.0}), seed=7)
    tr = r.summary["track"]
    assert tr["lost"] and 100.0 <= tr["lost_at_s"] <= 200.0
    assert r.summary["status"] == "failed"
    assert any("track lost" in x for x in r.summary["status_reasons"])
    lost = r.run.t_s >= tr["lost_at_s"]
    assert not r.run.tracking[lost].any() and r.run.tracking[~lost].all()
    assert r.summary["position_error_m"]["rms_3d"] > 1.0  # it really diverged


def test_a_converging_run_is_not_lost(roe3):
    from spacepose.analysis.run import run_scenario

    r = run_scenario(roe3)
    assert not r.summary["track"]["lost"] and r.run.tracking.all()
