"""Run status: a physical gap (the target in the Earth's shadow of an image-loop run) is not an
empty-evidence failure, but it is said."""

import types

import numpy as np

from spacepose.analysis.evidence import evidence_status


def _run():
    t = np.arange(0.0, 3000.0)
    used = np.zeros(3000, int)
    used[1:1500] = 4  # lines while lit, none in the last 1500 s (eclipse)
    return types.SimpleNamespace(t_s=t, used=used, skipped={"eclipse": 1500})


def test_eclipse_over_the_steady_state_window_is_a_warning_that_says_so():
    s = evidence_status(_run(), 1.0, (), 1000.0, (), expected_gaps=[(1500.0, 2999.0, "eclipse")])
    assert s["status"] == "warning"
    assert any("eclipse" in r for r in s["status_reasons"])
    assert any("coasted" in r for r in s["status_reasons"])


def test_the_same_gap_unexplained_is_a_failure():
    assert evidence_status(_run(), 1.0, (), 1000.0)["status"] == "failed"


def test_a_window_mostly_without_lines_is_a_warning_that_says_so():
    """A target that drifts out of the field of view 300 s before the end (a random tumble at
    330 km did): the window's figures are then partly a coast; 95 % of the window with lines
    is still ok."""
    t = np.arange(0.0, 1500.0)
    used = np.full(1500, 4)
    used[1200:] = 0
    run = types.SimpleNamespace(t_s=t, used=used, skipped={"nothing_visible": 300})
    s = evidence_status(run, 1.0, (), 1000.0)
    assert s["status"] == "warning"
    assert any(
        "only 701 of 1001 epochs" in r and "nothing_visible 300" in r for r in s["status_reasons"]
    )
    used[1450:] = 0
    used[1200:1450] = 4
    assert evidence_status(run, 1.0, (), 1000.0)["status"] == "ok"


def test_a_window_held_open_by_the_adaptive_noise_is_a_warning():
    """A random tumble whose dynamics the filter could not follow (rt5419: the rotational noise
    scaled up ~800x over the window, 77 % inside 3-sigma) warns; a scale of 6 (the highest of
    the other 47 random tumbles) does not, nor a spike shorter than half the window."""
    t = np.arange(0.0, 1500.0)
    lam = np.ones((1500, 2))
    run = types.SimpleNamespace(t_s=t, used=np.full(1500, 4), skipped={}, noise_scale=lam)
    assert evidence_status(run, 1.0, (), 1000.0)["status"] == "ok"
    lam[:, 1] = 6.0
    assert evidence_status(run, 1.0, (), 1000.0)["status"] == "ok"
    lam[1000:1400, 1] = 800.0  # 400 of the window's 1000 s
    assert evidence_status(run, 1.0, (), 1000.0)["status"] == "ok"
    lam[600:, 1] = 800.0
    s = evidence_status(run, 1.0, (), 1000.0)
    assert s["status"] == "warning"
    assert any("rotational process noise was scaled up 800x" in r for r in s["status_reasons"])
    assert not any("translational" in r for r in s["status_reasons"])
