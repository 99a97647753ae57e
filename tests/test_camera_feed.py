"""The camera feed of the image loop (simulation.camera_feed) and the Earth constants in orbits."""

from __future__ import annotations

import math
import multiprocessing
import os
import pickle
from types import SimpleNamespace

import numpy as np
import pytest

from spacepose import orbits
from spacepose.camera import load_camera
from spacepose.errors import InputError
from spacepose.models import load_mesh
from spacepose.render import EARTH_RADIUS_M
from spacepose.simulation.camera_feed import (
    Frame,
    FrameChecks,
    PrefetchedFeed,
    TruthRenderer,
    earth_in_view,
    frame_check,
    frame_condition,
    half_fov_diagonal_deg,
    prefetch_possible,
)

Q_C_T = np.array([0.14182, -0.2032, -0.60846, -0.75391])
Q_C_T = Q_C_T / np.linalg.norm(Q_C_T)
T_C = np.array([0.0049, -0.0991, 2.9039])
SUN_C = np.array([0.6373, 0.729, 0.2498])


def _fake_truth(n=4, illumination=(1.0, 0.5, 0.0, 1.0)):
    """The arrays TruthRenderer reads: servicer axes = camera = ECI (q_i_s identity), so the
    Sun direction in the camera is sun_i."""
    return SimpleNamespace(
        t_s=np.arange(n, dtype=float),
        q_i_s=np.tile([1.0, 0, 0, 0], (n, 1)),
        sun_i=np.tile(SUN_C / np.linalg.norm(SUN_C), (n, 1)),
        illumination_t=np.asarray(illumination, float),
        q_c_t=np.tile(Q_C_T, (n, 1)),
        t_c=np.tile(T_C, (n, 1)),
        r_s_i=np.tile([orbits.R_EARTH_WGS84 + 700e3, 0, 0], (n, 1)),
        epoch="2011-06-01T00:00:00Z",
    )


def test_gmst_at_j2000_and_after_one_sidereal_day():
    assert math.degrees(orbits.gmst_rad("", 0.0)) == pytest.approx(orbits.GMST_J2000_DEG)
    assert orbits.gmst_rad("2000-01-01T12:00:00Z", 0.0) == pytest.approx(orbits.gmst_rad("", 0))
    sidereal_day = 86400.0 * 360.0 / orbits.GMST_RATE_DEG_PER_DAY
    g0 = orbits.gmst_rad("2011-06-01T00:00:00Z", 100.0)
    assert orbits.gmst_rad("2011-06-01T00:00:00Z", 100.0 + sidereal_day) == pytest.approx(g0)
    # 6 h later the Earth has turned by ~90.25 deg
    d = math.degrees(orbits.gmst_rad("2011-06-01T00:00:00Z", 21700.0) - g0) % 360.0
    assert d == pytest.approx(90.0 * orbits.GMST_RATE_DEG_PER_DAY / 360.0, abs=1e-6)
    # the naive epoch is UTC
    assert orbits.gmst_rad("2011-06-01T00:00:00", 5.0) == orbits.gmst_rad("2011-06-01T00:00:00Z", 5)


def test_earth_radius_constants_live_in_orbits():
    assert EARTH_RADIUS_M is orbits.R_EARTH_WGS84 or EARTH_RADIUS_M == orbits.R_EARTH_WGS84
    assert orbits.R_EARTH_WGS84 - orbits.R_EARTH == pytest.approx(0.7)  # WGS-84 vs EGM-96


def test_frame_condition_reasons_in_order():
    checks = FrameChecks(half_fov_deg=20.0, sun_margin_deg=5.0)
    lit = np.zeros((580, 752), np.uint8)
    lit[100:300, 100:300] = 120
    assert frame_condition(Frame(lit, 90.0, 1.0), checks) is None
    assert frame_condition(Frame(lit, 24.9, 1.0), checks) == "sun_in_fov"
    assert frame_condition(Frame(lit, 25.1, 1.0), checks) is None
    assert frame_condition(Frame(None, 10.0, 0.0), checks) == "sun_in_fov"  # the Sun first
    assert frame_condition(Frame(None, 90.0, 0.0), checks) == "eclipse"
    assert frame_condition(Frame(np.zeros_like(lit), 90.0, 1.0), checks) == "blank_frame"
    assert frame_condition(Frame(np.full_like(lit, 255), 90.0, 1.0), checks) == "saturated_frame"
    few = np.zeros_like(lit)
    few[0, :199] = 200  # 199 bright pixels: still blank
    assert frame_check(few, checks) == "blank_frame"
    few[0, 199] = 200
    assert frame_check(few, checks) is None
    with pytest.raises(InputError):
        frame_condition(Frame(lit, 90.0, 1.0), FrameChecks(half_fov_deg=None))


def test_half_fov_is_the_angle_to_the_farthest_corner():
    cam = load_camera("prisma")
    half = half_fov_diagonal_deg(cam)
    corners = np.array([[-0.5, -0.5], [cam.width - 0.5, -0.5], [-0.5, cam.height - 0.5]])
    corners = np.vstack([corners, [[cam.width - 0.5, cam.height - 0.5]]])
    rays = np.column_stack([(corners - cam.K[:2, 2]) / [cam.fx, cam.fy], np.ones(4)])
    ang = np.degrees(np.arccos(rays[:, 2] / np.linalg.norm(rays, axis=1)))
    assert half == pytest.approx(ang.max())
    assert 5.0 < half < 60.0


def test_truth_renderer_frames_follow_illumination():
    cam = load_camera("prisma")
    truth = _fake_truth()
    r = TruthRenderer(truth, load_mesh("tango"), cam, earth=False, seed=2)
    ang, ill = r.conditions(1)
    assert ang == pytest.approx(math.degrees(math.acos(SUN_C[2] / np.linalg.norm(SUN_C))))
    assert ill == 0.5
    full, half, dark = r.frame(0), r.frame(1), r.frame(2)
    assert dark.image is None and dark.illumination == 0.0  # eclipse: nothing rendered
    assert full.image.shape == (cam.height, cam.width) and full.image.dtype == np.uint8
    assert frame_condition(full, FrameChecks(half_fov_deg=half_fov_diagonal_deg(cam))) is None
    assert half.image.mean() < full.image.mean()  # penumbra: dimmer
    assert full.timings_s["render"] > 0
    assert np.array_equal(r.frame(0).image, full.image)  # the noise is seeded per step
    lit = TruthRenderer(truth, load_mesh("tango"), cam, eclipses=False)
    assert lit.conditions(2)[1] == 1.0 and lit.frame(2).image is not None
    with pytest.raises(InputError):
        TruthRenderer(truth, load_mesh("tango"), cam, earth="mars")


def test_background_earth_fills_the_frame_behind_the_target():
    cam = load_camera("prisma")
    truth = _fake_truth()
    black = TruthRenderer(truth, load_mesh("tango"), cam, earth=False).frame(0).image
    bg = TruthRenderer(truth, load_mesh("tango"), cam, earth="background").frame(0).image
    assert (bg > 10).mean() > 2 * (black > 10).mean()


def test_earth_in_view_from_orbit_and_attitude():
    """From 700 km the Earth's disc reaches 64.3 deg from nadir: a camera looking at nadir
    sees it, one looking at the zenith does not, one looking along-track (90 deg from nadir)
    only with a half field of view above 90 - 64.3 - 2 (margin) = 23.7 deg."""
    r = np.array([orbits.R_EARTH_WGS84 + 700e3, 0.0, 0.0])

    def R_c_i(boresight):  # any rotation whose camera z is `boresight` (ECI)
        z = np.asarray(boresight, float) / np.linalg.norm(boresight)
        x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.9 else np.array([1.0, 0, 0])
        x /= np.linalg.norm(x)
        return np.vstack([x, np.cross(z, x), z])

    assert earth_in_view(r, R_c_i([-1.0, 0, 0]), 5.0)  # nadir
    assert not earth_in_view(r, R_c_i([1.0, 0, 0]), 5.0)  # zenith
    # along-track: 90 deg from nadir; the disc's edge is 64.3 deg from nadir
    assert not earth_in_view(r, R_c_i([0.0, 1.0, 0]), 20.0)
    assert earth_in_view(r, R_c_i([0.0, 1.0, 0]), 25.0)
    assert earth_in_view(np.array([1.0, 0, 0]), np.eye(3), 1.0)  # inside the Earth


def test_frames_say_whether_the_earth_is_in_view():
    cam = load_camera("prisma")
    truth = _fake_truth()
    assert (
        TruthRenderer(truth, load_mesh("tango"), cam, earth=False).frame(0).earth_in_view is False
    )
    bg = TruthRenderer(truth, load_mesh("tango"), cam, earth="background")
    assert bg.frame(0).earth_in_view is True and bg.frame(2).earth_in_view is True  # eclipse too


class _FailingRenderer(TruthRenderer):
    """A renderer whose frame of step `bad` raises InputError, or ends its process (exit code
    3) when `die` (module level: the feed's spawned child unpickles it)."""

    def __init__(self, *args, bad: int, die: bool = False, **kw):
        super().__init__(*args, **kw)
        self.bad, self.die = bad, die

    def frame(self, k: int) -> Frame:
        if k == self.bad:
            if self.die:
                os._exit(3)
            raise InputError(f"bad frame {k}")
        return super().frame(k)


@pytest.mark.parametrize("workers", [1, 2])
def test_prefetched_feed_gives_the_renderers_frames(workers):
    """Frames rendered ahead in the child equal renderer.frame's; skipped planned steps are
    dropped; unplanned or repeated steps render here; the child stops with the feed."""
    assert prefetch_possible() == ((os.cpu_count() or 1) > 1)  # pytest: not a daemon
    truth = _fake_truth(6, (1.0, 0.5, 0.0, 1.0, 1.0, 0.8))
    r = TruthRenderer(truth, load_mesh("tango"), load_camera("prisma"), seed=5)
    with PrefetchedFeed(r, [0, 1, 2, 4, 5], depth=2, workers=workers, gl_threads=1) as feed:
        for k in (1, 2, 4, 3, 4, 5):  # 0 is dropped; 3 is not planned; 4 is asked twice
            a, b = feed(k), r.frame(k)
            assert (a.image is None) == (b.image is None), k
            assert a.image is None or np.array_equal(a.image, b.image), k
            assert a.illumination == b.illumination and a.sun_angle_deg == b.sun_angle_deg
        assert feed.camera is r.camera and feed.wait_s >= 0.0
    assert not any(p.is_alive() for p in feed._procs)
    with pytest.raises(InputError, match="increasing"):
        PrefetchedFeed(r, [2, 1])
    with pytest.raises(InputError, match="depth and workers"):
        PrefetchedFeed(r, [1, 2], depth=0)


def test_prefetched_feed_that_cannot_start_leaves_no_child(monkeypatch):
    """A renderer that cannot be pickled: the error at once. A second child that fails to
    start: the error, and the first child stopped."""
    r = TruthRenderer(_fake_truth(), load_mesh("tango"), load_camera("prisma"))
    bad = TruthRenderer(_fake_truth(), load_mesh("tango"), load_camera("prisma"))
    bad.hook = lambda k: k  # a lambda does not pickle
    with pytest.raises((AttributeError, TypeError, pickle.PicklingError)):
        PrefetchedFeed(bad, [1, 2])
    start = multiprocessing.context.SpawnProcess.start
    calls = []

    def second_fails(self):
        calls.append(self)
        if len(calls) == 2:
            raise OSError("cannot start")
        start(self)

    monkeypatch.setattr(multiprocessing.context.SpawnProcess, "start", second_fails)
    with pytest.raises(OSError, match="cannot start"):
        PrefetchedFeed(r, [1, 2, 3], workers=2)
    assert calls[0].pid is not None and not calls[0].is_alive()
    assert calls[0] not in multiprocessing.active_children()


def test_prefetched_feed_raises_the_childs_failure_at_its_step():
    truth = _fake_truth(6, (1.0,) * 6)
    args = (truth, load_mesh("tango"), load_camera("prisma"))
    with PrefetchedFeed(_FailingRenderer(*args, bad=2), [1, 2, 3, 4], workers=2) as feed:
        assert feed(1).image is not None
        with pytest.raises(InputError, match="bad frame 2"):
            feed(2)
        assert feed(3).image is not None  # the child has stopped: rendered here
    with PrefetchedFeed(_FailingRenderer(*args, bad=1), [1, 3]) as feed:
        assert feed(3).image is not None  # step 1 failed but was not asked for
    with PrefetchedFeed(_FailingRenderer(*args, bad=1, die=True), [1, 2]) as feed:
        with pytest.raises(RuntimeError, match="render process stopped .exit code 3"):
            feed(2)
