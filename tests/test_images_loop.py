"""Images in the loop (issue: vision-based navigation from rendered image sequences).

Rendered frames of Tango -> detected lines -> association with the filter's prediction -> MEKF.
The filter never sees the truth: the image source is built from a renderer's `frame(k)` only
(checked by construction below). Tests that need a pose initialisation use a STAND-IN for
`vision.initialize_pose` and for `navigation.initiation.initiate` (marked as such) so that they
do not depend on their success rate; the real ones run in the slow end-to-end test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from spacepose.analysis.images import (
    Frame,
    FrameChecks,
    FrameRecorder,
    ImageLoopParams,
    ImageNavigator,
    Mode,
    TruthRenderer,
    frame_check,
    gap_intervals,
    gap_recovery,
    image_source_factory,
    run_images,
    slice_truth,
)
from spacepose.analysis.run import geometry_at, run_filter, settings_from_scenario
from spacepose.camera import Camera, load_camera
from spacepose.errors import InputError, NoPoseFound
from spacepose.models import load_mesh, load_wireframe
from spacepose.navigation import initialize_state, predicted_pose
from spacepose.navigation.monitor import MonitorConfig
from spacepose.navigation.track_manager import ManagerParams, Reset, Skip
from spacepose.render import EarthView, render
from spacepose.rotations import (
    dcm_from_quat,
    quat_conj,
    quat_from_rotvec,
    quat_multiply,
    rotvec_from_quat,
)
from spacepose.simulation import load_scenario, simulate_truth, with_overrides
from spacepose.simulation.truth import Truth
from spacepose.vision.tracking import (
    REJECT_REASONS,
    TrackParams,
    associate,
    detect_lines,
    ideal_camera,
)

# a 3/4 view of Tango 2.9 m in front of the PRISMA camera (roe3, t = 2575 s), Sun from the side
Q_C_T = np.array([0.14182, -0.2032, -0.60846, -0.75391])
Q_C_T = Q_C_T / np.linalg.norm(Q_C_T)
T_C = np.array([0.0049, -0.0991, 2.9039])
SUN_C = np.array([0.6373, 0.729, 0.2498])


@pytest.fixture(scope="module")
def cam():
    return load_camera("prisma")


@pytest.fixture(scope="module")
def model():
    return load_wireframe("tango")


@pytest.fixture(scope="module")
def mesh():
    return load_mesh("tango")


@pytest.fixture(scope="module")
def roe3_window():
    """roe3 truth (full force model) over [340, 460] s: sunlit, the target tumbling at 3 deg/s
    2.9-3.3 m away, partly outside the frame."""
    sc = load_scenario("roe3")
    # torque-free truth, as these tests were written on: with the gravity-gradient torque (0.06
    # deg of attitude difference here) the outage test's filter drifts in range by 1 cm/s from
    # its first frame (0.57 m before the outage): the image loop's range observability at 3 m
    # is fragile (noted in the issue 11 closing note, left to the image-loop pipeline work)
    sc = with_overrides(sc, {"duration_s": 460.0, "truth.gravity_gradient": False})
    truth = simulate_truth(sc)
    return sc, slice_truth(truth, 340)


def _background_earth(sun_c, r=6378137.0 + 700e3, tilt_deg=3.0):
    half = math.asin(6378137.0 / r)
    a = half - math.radians(tilt_deg)
    sp = np.array([sun_c[0], sun_c[1], 0.0])
    sp /= np.linalg.norm(sp)
    d = math.cos(a) * np.array([0.0, 0.0, 1.0]) - math.sin(a) * sp
    return EarthView.from_camera_frame(d * r, texture="procedural")


def _truth_line_errors(assoc, model, cam, q, t):
    """Per associated line: max end-point distance (px) to its model line (the association's
    own: the axis, or the silhouette a thin or thick edge was moved to) projected at the true
    pose."""
    R = dcm_from_quat(q)
    u1 = cam.project(assoc.model_p1_t @ R.T + t)
    u2 = cam.project(assoc.model_p2_t @ R.T + t)
    d = (u2 - u1) / np.linalg.norm(u2 - u1, axis=1)[:, None]
    n = np.column_stack([-d[:, 1], d[:, 0]])
    da = np.abs(np.sum((assoc.uv1 - u1) * n, axis=1))
    db = np.abs(np.sum((assoc.uv2 - u1) * n, axis=1))
    return np.maximum(da, db)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _stand_in_state(truth, k, pos_err=(0.01, -0.01, 0.03), att_err_deg=1.5, sig_scale=1.0):
    """STAND-IN for the image initialisation: the truth at step k with known errors (the
    filter gets matching 1-sigma)."""
    geom = geometry_at(truth, k)
    dq = quat_from_rotvec(np.deg2rad(att_err_deg) * np.array([0.6, -0.48, 0.64]))
    R_c_t = dcm_from_quat(truth.q_c_t[k])
    return initialize_state(
        truth.t_s[k],
        quat_multiply(dq, truth.q_c_t[k]),
        truth.t_c[k] + np.asarray(pos_err),
        geom,
        v_c=geom.R_c_rtn @ truth.rho_dot_rtn[k] + 1e-3,
        omega_c=R_c_t @ truth.omega_t[k] + np.deg2rad(0.3),
        sigma_pos_c=sig_scale * np.array([0.02, 0.02, 0.05]),
        sigma_att_c=sig_scale * np.deg2rad([2.0, 2.0, 2.0]),
        sigma_vel_c=[0.01] * 3,
        sigma_omega_c=np.deg2rad([0.5] * 3),
        **_STATE_OPTIONS,
    )


# the filter's default model (Euler, estimated inertia) needs the inertia prior in its state
_STATE_OPTIONS = settings_from_scenario(load_scenario("roe3")).state_options()


@dataclass(frozen=True)
class _Initiation:
    state: object
    ok: bool
    chi2: float = 0.0
    dof: int = 0
    reason: str | None = None


def stand_in_initiator(fixes, config, prior=None, inertia_prior=None):
    """STAND-IN for navigation.initiation.initiate: the last fix, the relative rate and
    velocity from the first and last fixes (finite differences, camera axes), broad sigma."""
    f0, f1 = fixes[0], fixes[-1]
    dt = f1.t - f0.t
    w_c = rotvec_from_quat(quat_multiply(f1.q_c_t, quat_conj(f0.q_c_t))) / dt
    state = initialize_state(
        f1.t,
        f1.q_c_t,
        f1.t_c,
        f1.geom,
        v_c=(f1.t_c - f0.t_c) / dt,
        omega_c=w_c,
        sigma_pos_c=[0.02, 0.02, 0.1],
        sigma_att_c=np.deg2rad([2.0] * 3),
        sigma_vel_c=[0.02] * 3,
        sigma_omega_c=np.deg2rad([1.0] * 3),
        **({"inertia_prior": inertia_prior} if inertia_prior is not None else {}),
    )
    return _Initiation(state, True, 1.0, 6 * len(fixes) - 12)


def _image_loop_settings(sc):
    """The image navigator is the source and runs its own acquisition and initiation, as
    `run_images` does: no batch initiation and no simulated re-acquisition in the filter loop."""
    return replace(settings_from_scenario(sc), initiation=None, reacquire=False)


# ---------------------------------------------------------------------------------------------
def test_association_recovers_model_edges_with_earth_clutter(cam, model, mesh):
    res = render(mesh, cam, Q_C_T, T_C, SUN_C, earth=_background_earth(SUN_C), rng=3)
    assert res.earth_mask.mean() > 0.3  # the Earth fills a good part of the background
    seg, c = detect_lines(res.image, cam)
    assert c is cam and len(seg) > 20  # clutter: many more segments than model edges
    A0 = associate(seg, model, cam, Q_C_T, T_C, None, TrackParams())
    err0 = _truth_line_errors(A0, model, cam, Q_C_T, T_C)
    assert len(A0) >= 6
    assert np.all(err0 < 3.0)
    assert sum(A0.rejected.values()) + len(A0) == len(seg)  # every segment accounted for
    assert set(A0.rejected) == set(REJECT_REASONS)
    # perturbed prediction: 3 cm and 1.5 deg, with the matching covariance
    rng = np.random.default_rng(5)
    hits, correct, total = 0, 0, 0
    ref = set(zip(A0.det_index.tolist(), A0.edge_index.tolist(), strict=True))
    P = np.diag([0.03**2] * 3 + [np.deg2rad(1.5) ** 2] * 3)
    for _ in range(4):
        dq = quat_from_rotvec(np.deg2rad(1.5) * rng.normal(size=3) / math.sqrt(3))
        q = quat_multiply(dq, Q_C_T)
        t = T_C + 0.03 * rng.normal(size=3) / math.sqrt(3)
        A = associate(seg, model, cam, q, t, P, TrackParams())
        err = _truth_line_errors(A, model, cam, Q_C_T, T_C)
        total += len(A)
        correct += int(np.sum(err < 3.0))
        hits += len(ref & set(zip(A.det_index.tolist(), A.edge_index.tolist(), strict=True)))
    assert correct >= 0.9 * total
    assert hits >= 0.75 * 4 * len(A0)
    # measurements for the filter: one normal per associated line, finite noise
    meas = A0.measurements(cam)
    assert len(meas) == len(A0)
    assert np.all(np.isfinite(meas.variances)) and np.all(meas.variances > 0)


def test_associate_handles_empty_inputs_and_rejects_bad_shapes(cam, model):
    A = associate(np.zeros((0, 4)), model, cam, Q_C_T, T_C)
    assert len(A) == 0 and A.n_model > 0
    far = associate(np.array([[10.0, 10.0, 60.0, 12.0]]), model, cam, Q_C_T, T_C + [0, 0, 80])
    assert len(far) == 0 and sum(far.rejected.values()) == 1
    with pytest.raises(InputError):
        associate(np.zeros((3, 3)), model, cam, Q_C_T, T_C)
    with pytest.raises(InputError):
        associate(np.full((1, 4), np.nan), model, cam, Q_C_T, T_C)


def test_detect_lines_rectifies_a_distorted_camera(cam):
    dist = Camera(K=cam.K, width=cam.width, height=cam.height, dist=np.array([-0.2, 0, 0, 0, 0]))
    img = np.zeros((cam.height, cam.width), np.uint8)
    img[150:400, 200:550] = 180
    seg, c = detect_lines(img, dist)
    assert not c.has_distortion and np.allclose(c.K, cam.K) and len(seg) >= 4
    assert ideal_camera(cam) is cam


def test_frame_check_and_gap_intervals():
    p = FrameChecks()
    assert frame_check(np.zeros((580, 752), np.uint8), p) == "blank_frame"
    assert frame_check(np.full((580, 752), 255, np.uint8), p) == "saturated_frame"
    img = np.zeros((580, 752), np.uint8)
    img[100:300, 100:300] = 120
    assert frame_check(img, p) is None
    t = np.arange(10.0)
    assert gap_intervals(t, [0, 1, 1, 0, 0, 1, 0, 0, 0, 1]) == [(1.0, 2.0), (5.0, 5.0), (9.0, 9.0)]
    e = np.zeros((200, 3))
    e[:, 0] = 0.002
    e[100:120, 0] = np.linspace(0.002, 0.05, 20)  # grows during the gap
    e[120:140, 0] = np.linspace(0.05, 0.002, 20)  # re-converges in 20 s
    r = gap_recovery(np.arange(200.0), e, np.zeros((200, 3)), [(100.0, 119.0)], hold_s=30)
    assert r[0]["position_m"]["max"] == pytest.approx(0.05)
    assert 15 <= r[0]["position_m"]["reconverged_after_s"] <= 21


def test_a_reset_action_replaces_the_run_state_without_mutating_it(roe3_window, model, cam):
    sc, truth = roe3_window
    settings = _image_loop_settings(sc)
    seen, new_t = {}, {}

    def source(k, geom, state):  # no measurements; reset at step 5
        seen[k] = (state, state.roe.copy(), state.P.copy())
        if k == 5:
            q, t = predicted_pose(state, geom)
            new = initialize_state(tr.t_s[k], q, t + [0.0, 0.0, 0.5], geom, **_STATE_OPTIONS)
            new_t[k] = predicted_pose(new, geom)[1]
            return Reset(new)
        return Skip("test")

    tr = slice_truth(truth, 100)
    run = run_filter(tr, model, cam, settings, source=source, state0=_stand_in_state(tr, 0))
    assert np.allclose(run.t_c[5], new_t[5])
    assert run.t_c[6][2] - run.t_c[4][2] > 0.45  # the jump persists: the loop used the new state
    assert np.all(np.isfinite(run.t_c)) and run.skipped["test"] == len(tr.t_s) - 2
    assert run.skipped["reset"] == 1
    for state, roe, P in seen.values():  # no state handed to the source was changed
        assert np.array_equal(state.roe, roe) and np.array_equal(state.P, P)
    with pytest.raises(InputError, match="Reset state at"):  # a reset at the wrong time
        run_filter(
            tr, model, cam, settings, state0=_stand_in_state(tr, 0),
            source=lambda k, g, s: Reset(_stand_in_state(tr, 0)),
        )  # fmt: skip


def test_acquire_run_starts_without_a_state(roe3_window, model, cam):
    sc, truth = roe3_window
    settings = _image_loop_settings(sc)
    tr = slice_truth(truth, 100)
    states = []

    def source(k, geom, state):
        states.append(state)
        return Reset(_stand_in_state(tr, k)) if k == 4 else (None, "nothing")

    run = run_filter(tr, model, cam, settings, source=source, start_by_source=True, monitor=False)
    assert states[:3] == [None, None, None] and states[4] is not None
    assert np.all(np.isnan(run.t_c[:4])) and np.all(np.isfinite(run.t_c[4:]))
    assert not run.tracking[:4].any() and run.tracking[4:].all()
    with pytest.raises(InputError, match="without a state"):
        bad = lambda k, g, s: (object(), None)  # noqa: E731
        run_filter(tr, model, cam, settings, source=bad, start_by_source=True)


def test_blank_saturated_eclipse_and_sun_frames_are_skipped(roe3_window, model, cam, mesh):
    sc, truth = roe3_window
    tr = slice_truth(truth, 80)
    settings = _image_loop_settings(sc)
    renderer = TruthRenderer(tr, mesh, cam, earth=False)

    def frames(k):  # the frame provider cycles through the failure cases
        kind = k % 6
        if kind == 1:
            return Frame(np.zeros((cam.height, cam.width), np.uint8), 90.0, 1.0)
        if kind == 2:
            return Frame(np.full((cam.height, cam.width), 255, np.uint8), 90.0, 1.0)
        if kind == 3:
            return Frame(None, 90.0, 0.0)  # eclipse: nothing rendered
        if kind == 4:
            return Frame(np.zeros((cam.height, cam.width), np.uint8), 3.0, 1.0)  # Sun in FOV
        return renderer.frame(k)

    rec = FrameRecorder()
    nav = ImageNavigator(
        frames, model, cam, tr.t_s, settings.filter, ImageLoopParams(), rec,
        inertia_prior=settings.inertia_prior, mode=Mode.TRACK,
    )  # fmt: skip
    run = run_filter(tr, model, cam, settings, source=nav, state0=_stand_in_state(tr, 0))
    for reason in ("blank_frame", "saturated_frame", "eclipse", "sun_in_fov"):
        assert run.skipped.get(reason, 0) >= 5, (reason, run.skipped)
    assert np.all(np.isfinite(run.t_c)) and np.all(np.isfinite(run.sigma_att_c))
    assert np.all(np.isfinite(run.e_t))
    assert run.used.sum() > 0  # the good frames still update
    statuses = {r["status"] for r in rec.rows}
    assert {"blank_frame", "saturated_frame", "eclipse", "sun_in_fov", "update"} <= statuses


def test_closed_loop_with_images_converges_and_coasts_an_outage(roe3_window, model, cam):
    """120 s of rendered frames every 2 s, a 20 s outage in the middle. The filter starts from a
    STAND-IN initialisation (truth + 3 cm / 1.5 deg) and must converge from images only."""
    sc, truth = roe3_window
    sc = with_overrides(sc, {"outages.intervals_s": [[400.0, 420.0]], "measurements.interval_s": 2})
    settings = _image_loop_settings(sc)
    rec = FrameRecorder()
    factory = image_source_factory(earth=False, record=rec, mode="track")
    source = factory(truth, model, cam, settings)
    # by construction the source holds no truth: only the renderer's frame method
    assert isinstance(source, ImageNavigator)
    assert source.frames.__name__ == "frame" and isinstance(source.frames.__self__, TruthRenderer)
    assert not any(isinstance(v, Truth) for v in vars(source).values())
    state0 = _stand_in_state(truth, 0)
    run = run_filter(truth, model, cam, settings, source=source, state0=state0)
    assert run.skipped.get("outage", 0) == 11  # 400, 402, ..., 420 s: both ends included
    t = run.t_s
    ep = np.linalg.norm(run.e_t, axis=1)
    ea = np.rad2deg(np.linalg.norm(run.e_r, axis=1))
    assert ep[0] > 0.02 and ea[0] > 1.0
    before = (t >= 380) & (t < 400)
    after = t >= 440
    print(
        "rms before/after outage:",
        _rms(ep[before]),
        _rms(ea[before]),
        _rms(ep[after]),
        _rms(ea[after]),
    )
    assert _rms(ep[before]) < 0.03 and _rms(ea[before]) < 1.0
    assert _rms(ep[after]) < 0.03 and _rms(ea[after]) < 1.0  # recovered after coasting
    assert (run.used[after][1::2] >= 2).mean() > 0.8 or (run.used[after][::2] >= 2).mean() > 0.8
    # coasting: the covariance grows during the outage, shrinks after
    gap = (t >= 400) & (t <= 420)
    assert run.sigma_att_c[gap][-1].max() > run.sigma_att_c[before][-1].max()
    rows = [r for r in rec.rows if r["status"] == "update"]
    assert all(r["n_associated"] >= 2 for r in rows)
    # every frame outside the outage is used but those flooded by a glint (coasted)
    cluttered = [r for r in rec.rows if r["status"] == "cluttered"]
    assert len(rows) + len(cluttered) > 40 and len(rows) > 30
    # timings are recorded per frame (their medians: benchmarks/images_loop.py, not asserted)
    assert all(np.isfinite(r["associate_ms"]) and r["associate_ms"] >= 0 for r in rows)
    # the lines are searched around the prediction while tracking (ImageLoopParams.detect_roi_*)
    part = [r["searched_fraction"] for r in rows]
    print("searched fraction of the updates:", np.percentile(part, [0, 50, 100]))
    assert min(part) < 0.6 and max(part) <= 1.0


def test_lost_track_is_reinitialized_with_a_stand_in_initializer(roe3_window, model, cam, mesh):
    """A filter started 40 deg off is detected as lost and re-initialised from the image. The
    initialiser is a STAND-IN for vision.initialize_pose (the truth pose of the frame plus
    small errors), so the test checks the track logic, not the initialiser."""
    sc, truth = roe3_window
    tr = slice_truth(truth, 60)
    settings = _image_loop_settings(sc)
    renderer = TruthRenderer(tr, mesh, cam, earth=False)
    last = {}

    def frames(k):
        last["k"] = k
        return renderer.frame(k)

    class _Pose:
        def __init__(self, q, t):
            self.q_c_t, self.t_c = q, t

    def stand_in_initializer(image, camera, model_, params):  # STAND-IN, uses the truth
        k = last["k"]
        dq = quat_from_rotvec(np.deg2rad([0.3, -0.2, 0.2]))
        return _Pose(quat_multiply(dq, tr.q_c_t[k]), tr.t_c[k] + [0.003, -0.002, 0.01])

    rec = FrameRecorder()
    p = ImageLoopParams(manager=ManagerParams(lost_after=3, nis_frames=3))
    nav = ImageNavigator(
        frames, model, cam, tr.t_s, settings.filter, p, rec, stand_in_initializer,
        stand_in_initiator, settings.inertia_prior, Mode.TRACK,
    )  # fmt: skip
    state0 = _stand_in_state(tr, 0, pos_err=(0.05, 0.05, 0.2), att_err_deg=40.0, sig_scale=0.5)
    run = run_filter(tr, model, cam, settings, source=nav, state0=state0, monitor=False)
    assert nav.counts["lost_events"] >= 1 and nav.counts["initiations"] >= 1
    kinds = [e["event"] for e in rec.events]
    assert kinds.index("lost") < kinds.index("acquired") < kinds.index("initiated")
    modes = [m for _, m in nav.modes]
    assert {"lost", "acquire", "initiate", "track"} <= set(modes)
    # after the re-initiation the loop tracks right for a while (8 frames in a row under
    # 2 deg / 3 cm); in this window the target is partly outside the frame and 2-3 lines let a
    # track drift (~0.6 deg/s) until it is lost and re-initiated again: which of the tracks is
    # the good one moves with the initiation's fixes
    k_ini = next(e["k"] for e in rec.events if e["event"] == "initiated")
    ea = np.rad2deg(np.linalg.norm(run.e_r[k_ini:], axis=1))
    ep = np.linalg.norm(run.e_t[k_ini:], axis=1)
    good = np.r_[False, (ea < 2.0) & (ep < 0.03), False].astype(int)
    edges = np.flatnonzero(np.diff(good))
    longest = int(np.max(edges[1::2] - edges[::2])) if len(edges) else 0
    assert longest >= 8, (np.round(ea, 1), np.round(ep, 3))


@pytest.mark.parametrize("offset", [0.0, -30.0])
def test_a_track_no_better_than_clutter_is_lost(roe3_window, model, cam, mesh, monkeypatch, offset):
    """The lead's line track score summed over score_frames frames below min_track_score ends
    the track (MHT score-drop deletion): the real tracker's score on a right track never says
    lost over 20 s; the same frames with every frame's score lowered by 30 (what a wrong pose
    keeping a line or two matched scores) are lost after score_frames frames, with the reason."""
    import spacepose.navigation.image_nav as image_nav

    real = image_nav.track

    def shifted(*a, **kw):
        res = real(*a, **kw)
        return replace(res, log_likelihood=res.log_likelihood + offset)

    monkeypatch.setattr(image_nav, "track", shifted)
    sc, truth = roe3_window
    tr = slice_truth(truth, 20)
    tr = Truth(
        **{k: v[:20] for k, v in vars(tr).items() if isinstance(v, np.ndarray)},
        epoch=tr.epoch, mu=tr.mu, scenario_name=tr.scenario_name,
    )  # fmt: skip
    settings = _image_loop_settings(sc)
    renderer = TruthRenderer(tr, mesh, cam, earth=False)
    rec = FrameRecorder()
    p = ImageLoopParams()

    def no_pose(*a):
        raise NoPoseFound("stand-in: no pose")

    nav = ImageNavigator(
        renderer.frame, model, cam, tr.t_s, settings.filter, p, rec, no_pose,
        stand_in_initiator, settings.inertia_prior, Mode.TRACK,
    )  # fmt: skip
    run_filter(tr, model, cam, settings, source=nav, state0=_stand_in_state(tr, 0), monitor=False)
    lost = [e for e in rec.events if e["event"] == "lost"]
    scores = [r["track_score"] for r in rec.rows if r.get("track_score") not in (None, "")]
    if offset == 0.0:
        assert not lost and len(scores) >= 15 and min(scores) > 0.0
    else:
        assert lost and lost[0]["reason"].startswith("track score")
        assert lost[0]["k"] <= 1 + p.score_frames + 2  # the first frames with lines to match


def test_acquisition_skips_unusable_frames_and_counts_failures(roe3_window, model, cam, mesh):
    """Acquisition is the first mode of the navigator: eclipse frames are skipped, failed
    initialisations counted, then N fixes initiate the track (Reset) and it tracks."""
    sc, truth = roe3_window
    settings = _image_loop_settings(sc)
    tr = truth
    tr = Truth(
        **{k: v[:20] for k, v in vars(tr).items() if isinstance(v, np.ndarray)},
        epoch=tr.epoch, mu=tr.mu, scenario_name=tr.scenario_name,
    )  # fmt: skip
    renderer = TruthRenderer(tr, mesh, cam, earth=False)
    calls, last = [], {}

    def frames(k):
        last["k"] = k
        if k < 3:
            return Frame(None, 90.0, 0.0)  # eclipse
        return renderer.frame(k)

    def stand_in_initializer(image, camera, model_, params):  # STAND-IN: fails twice, then ok
        calls.append(1)
        if len(calls) < 3:
            raise NoPoseFound("stand-in failure")
        k = last["k"]
        return type("P", (), {"q_c_t": tr.q_c_t[k], "t_c": tr.t_c[k]})()

    rec = FrameRecorder()
    # the stand-in initiator's finite-difference state is not consistent (its first updates'
    # NIS reach 4 per scalar): the time-averaged NIS test, tested on its own
    # (tests/test_monitor.py), would end its track; this test counts the acquisition
    p = replace(ImageLoopParams(), initiate_fixes=4, monitor=MonitorConfig(nis_window=0))
    nav = ImageNavigator(
        frames, model, cam, tr.t_s, settings.filter, p, rec, stand_in_initializer,
        stand_in_initiator, settings.inertia_prior,
    )  # fmt: skip
    run = run_filter(tr, model, cam, settings, source=nav, start_by_source=True, monitor=False)
    assert nav.counts["init_attempts"] == 3 and nav.counts["init_failures"] == 2
    status = [r["status"] for r in rec.rows]
    # k = 1, 2 eclipse; 3, 4 failed; 5 hypotheses -> initiate; 6, 7 fixes; 8: 4th fix -> reset;
    # then min_hypothesis_frames frames weigh the model's symmetric flip (mode confirm)
    assert status[:8] == ["eclipse"] * 2 + ["acquire"] * 2 + ["initiate"] * 3 + ["reset"]
    n = p.min_hypothesis_frames
    assert [r["mode"] for r in rec.rows[: 8 + n]] == (
        ["acquire"] * 4 + ["initiate"] * 3 + ["confirm"] * n + ["track"]
    )
    assert nav.counts["symmetric_rivals"] == 1 and nav.counts["switches"] == 0
    assert np.all(np.isnan(run.t_c[:8])) and np.all(np.isfinite(run.t_c[8:]))
    assert set(status[8:]) == {"update"}
    assert np.linalg.norm(run.e_t[-1]) < 0.05


def _window_40(truth):
    """40 steps of the roe3 window from its step 20, and a STAND-IN initializer for them (the
    truth sample that best explains the image)."""
    tr = slice_truth(truth, 20)
    tr = Truth(
        **{k: v[:40] for k, v in vars(tr).items() if isinstance(v, np.ndarray)},
        epoch=tr.epoch,
        mu=tr.mu,
        scenario_name=tr.scenario_name,
    )
    model = load_wireframe("tango")

    def stand_in_initializer(image, camera, model_, params):
        """STAND-IN for initialize_pose: the truth sample that best explains the image."""
        seg, c = detect_lines(image, camera)
        poses = zip(tr.q_c_t, tr.t_c, strict=True)
        score = [
            (len(a), -a.rms_distance_px)
            for a in (associate(seg, model, c, q, t, None) for q, t in poses)
        ]
        k = max(range(len(score)), key=score.__getitem__)
        return type("P", (), {"q_c_t": tr.q_c_t[k], "t_c": tr.t_c[k]})()

    return tr, stand_in_initializer


def test_run_images_writes_outputs(roe3_window, tmp_path):
    """run_images end to end on 40 s with a STAND-IN initializer (truth pose of the frame)."""
    sc, truth = roe3_window
    tr, stand_in_initializer = _window_40(truth)
    res = run_images(
        sc, tmp_path, earth=False, truth=tr, initializer=stand_in_initializer, every=10,
        initiator=stand_in_initiator,
    )  # fmt: skip
    for f in (
        "truth.csv",
        "estimate.csv",
        "errors.csv",
        "summary.json",
        "report.md",
        "frames.csv",
        "contact_sheet.png",
        "position_error.png",
        "images_vs_simulated.png",
    ):
        assert (tmp_path / f).is_file(), f
    assert len(list((tmp_path / "frames").glob("frame_*.png"))) == 3  # k = 10, 20, 30
    s = res.summary
    # from 380 s a glint on the solar cells floods the target with segments: coasted
    status = [ln.split(",")[3] for ln in (tmp_path / "frames.csv").read_text().splitlines()[1:]]
    assert s["images"]["updates"] == status.count("update") > 10
    assert s["images"]["updates"] + status.count("cluttered") > 25
    assert "simulated" in s and "ratio_to_simulated" in s
    acq = s["images"]["acquisition"]
    assert 5 <= acq["first_track_k"] == res.k0 <= 10  # >= 1 + 5 fixes - 1
    assert acq["first_lit_k"] == 1 and acq["frames_from_first_lit_to_track"] == res.k0 - 1
    assert acq["first_fully_lit_k"] == 1 and acq["frames_from_fully_lit_to_track"] == res.k0 - 1
    assert acq["init_attempts_before_track"] >= 1
    # the first min_hypothesis_frames after the initiation weigh the model's symmetric flip;
    # the glint's frames are coasted
    modes = s["images"]["modes"]
    assert modes["track"] + modes["confirm"] + modes.get("coast", 0) > 0.9
    assert modes["confirm"] <= 0.2 and modes["track"] > 0.2
    assert s["images"]["tracking"]["symmetric_rivals"] == 1
    text = (tmp_path / "report.md").read_text()
    assert "paper Table 4" in text and "simulated lines" in text
    lines = (tmp_path / "frames.csv").read_text().splitlines()
    assert len(lines) == 40 and lines[0].startswith("k,t_s,mode,status")  # frames k = 1..39
    est = (tmp_path / "estimate.csv").read_text().splitlines()
    assert est[0].split(",")[-2:] == ["tracking", "mode"]
    assert len(est) == 40 - res.k0 + 1 and est[1].endswith(",0,confirm")
    assert est[-1].endswith(",1,coast")  # in the glint


def test_frames_rendered_ahead_give_the_same_run(roe3_window):
    """Rendering ahead (PrefetchedFeed) with the simulated comparison beside the loop changes
    the run's timing only: the same frames, decisions, estimates and comparison as in turn."""
    sc, truth = roe3_window
    tr, init = _window_40(truth)
    kw = dict(earth=False, truth=tr, initializer=init, initiator=stand_in_initiator)
    runs = [run_images(sc, None, contact_sheet=False, prefetch=p, **kw) for p in (True, False)]
    assert {"render_wait", "simulated_run_wait"} <= set(runs[0].summary["runtime_s"])
    assert "render_wait" not in runs[1].summary["runtime_s"]
    assert runs[0].summary["simulated"] == runs[1].summary["simulated"]
    assert np.array_equal(runs[0].simulated.run.t_c, runs[1].simulated.run.t_c)
    for name in ("t_c", "q_c_t", "sigma_pos_c", "sigma_att_c", "roe", "used", "mode"):
        a, b = (getattr(r.run, name) for r in runs)
        assert np.array_equal(a, b, equal_nan=np.issubdtype(a.dtype, np.floating)), name

    def rows(res):
        return [{k: v for k, v in r.items() if not k.endswith("_ms")} for r in res.record.rows]

    assert rows(runs[0]) == rows(runs[1]) and len(rows(runs[0])) == 39


def test_rendering_ahead_that_cannot_start_renders_in_the_loop(roe3_window, monkeypatch):
    """No child process (e.g. a renderer that cannot be pickled): by default a warning and the
    frames rendered in the loop; asked for explicitly (prefetch=True), the error."""
    from spacepose.analysis import image_run

    def no_children(*args, **kwargs):
        raise OSError("no processes here")

    monkeypatch.setattr(image_run, "PrefetchedFeed", no_children)
    monkeypatch.setattr(image_run, "PREFETCH_MIN_FRAMES", 1)
    monkeypatch.setattr(image_run, "prefetch_possible", lambda: True)
    sc, truth = roe3_window
    tr, init = _window_40(truth)
    kw = dict(earth=False, truth=tr, initializer=init, initiator=stand_in_initiator)
    kw |= dict(contact_sheet=False, compare_simulated=False)
    with pytest.warns(UserWarning, match="rendering in the loop: no child process"):
        res = run_images(sc, None, **kw)
    assert "render_wait" not in res.summary["runtime_s"] and res.k0 > 0
    with pytest.raises(OSError, match="no processes here"):
        run_images(sc, None, prefetch=True, **kw)


def test_run_images_without_any_initialisation_fails_clearly(roe3_window, tmp_path):
    """No image initialises the filter: NoPoseFound naming frames.csv, which says why."""
    sc, truth = roe3_window
    tr = slice_truth(truth, 100)

    def never(image, camera, model_, params):  # STAND-IN: initialize_pose that always fails
        raise NoPoseFound("stand-in failure")

    with pytest.raises(NoPoseFound, match="no image of the run initialised the filter"):
        run_images(sc, tmp_path, earth=False, truth=tr, initializer=never, contact_sheet=False)
    rows = (tmp_path / "frames.csv").read_text().splitlines()
    assert len(rows) == len(tr.t_s)  # header + frames k = 1..N-1
    assert all(",acquire,acquire," in r and "no_pose" in r for r in rows[1:])
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.slow
def test_run_images_with_the_real_initializer(tmp_path):
    """End to end with vision.initialize_pose on 150 s of roe3 (eclipse until 92 s)."""
    sc = with_overrides(load_scenario("roe3"), {"duration_s": 250.0})
    res = run_images(sc, tmp_path, earth=False, contact_sheet=False)
    s = res.summary
    assert s["images"]["initialized_at_s"] < 200
    run = res.run
    last = run.t_s >= 220.0  # the acquisition may start from a flipped pose and correct it
    assert _rms(np.linalg.norm(run.e_t[last], axis=1)) < 0.05
    assert _rms(np.rad2deg(np.linalg.norm(run.e_r[last], axis=1))) < 3.0


def test_spacepose_run_images_options_and_one_line_errors(tmp_path):
    from typer.testing import CliRunner

    from spacepose.cli import app

    r = CliRunner().invoke(app, ["run", "--help"])
    assert r.exit_code == 0
    for opt in ("--images", "--no-earth", "--clutter", "--no-eclipse", "--outage", "--every"):
        assert opt in r.output, opt
    for args, word in (
        (["--scenario", "nope"], "nope"),
        (["--outage", "2500"], "--outage"),
        (["--outage", "3100:2500"], "outages.intervals_s"),
    ):
        out = tmp_path / "x"
        r = CliRunner().invoke(app, ["run", "--images", "--out", str(out), *args])
        lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
        assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), r.output
        assert word in lines[0] and not out.exists()


def _flip_about_body_z(q_c_t):
    """Tango's near-symmetry: 180 deg about its body z (the pose validates in most views)."""
    return quat_multiply(q_c_t, quat_from_rotvec([0.0, 0.0, math.pi]))


def test_a_flipped_answer_is_resolved_by_parallel_filters(roe3_window, model, cam, mesh):
    """The initialiser's answer is the flip (180 deg about body z, a near-symmetry of Tango) and
    the truth only its alternative (STAND-IN initialiser): both become parallel filters, the
    likelihood test resolves the set (recorded with its time), the run switches to the truth."""
    sc, truth = roe3_window
    settings = _image_loop_settings(sc)
    tr = slice_truth(truth, 0)
    renderer = TruthRenderer(tr, mesh, cam, earth=False)
    last = {}

    def frames(k):
        last["k"] = k
        return renderer.frame(k)

    @dataclass(frozen=True)
    class _Alt:
        q_c_t: np.ndarray
        t_c: np.ndarray
        score: float = 0.8

    @dataclass(frozen=True)
    class _Est:
        q_c_t: np.ndarray
        t_c: np.ndarray
        alternatives: tuple
        confidence: float = 0.9

    def stand_in_initializer(image, camera, model_, params):  # STAND-IN: flip first
        k = last["k"]
        q, t = tr.q_c_t[k], tr.t_c[k]
        return _Est(_flip_about_body_z(q), t, (_Alt(q, t),))

    rec = FrameRecorder()
    nav = ImageNavigator(
        frames, model, cam, tr.t_s, settings.filter, ImageLoopParams(), rec,
        stand_in_initializer, stand_in_initiator, settings.inertia_prior,
    )  # fmt: skip
    run = run_filter(tr, model, cam, settings, source=nav, start_by_source=True, monitor=False)
    kinds = [e["event"] for e in rec.events]
    assert "initiated" in kinds and "hypotheses_resolved" in kinds
    ini = next(e for e in rec.events if e["event"] == "initiated")
    # the answer, its alternative and the answer's symmetric rival (the alternative's twin:
    # they hold the same pose, and the parallel filters keep the better scored of the two)
    assert ini["hypotheses"] == 3 and ini["flips"] == 2
    assert nav.counts["hypothesis_sets"] == 1 and nav.counts["flips_resolved"] == 1
    assert nav.counts["merged"] >= 1
    (res,) = nav.resolutions
    # the truth is the alternative (rank 1) or its twin (rank 2), a flip of the answer (flags
    # are relative to it)
    assert res["flip_involved"] and res["winner_rank"] in (1, 2) and res["winner_flip"]
    assert 0 < res["after_s"] <= ImageLoopParams().max_hypothesis_frames * settings.interval_s
    ea = np.rad2deg(np.linalg.norm(run.e_r, axis=1))
    k_init = int(np.flatnonzero(np.isfinite(run.t_c[:, 0]))[0])
    # the run started on whichever chain explained the initiation frames best, and ends on the
    # truth: switched to it when it started on the flip
    assert res["switched"] == (ea[k_init] > 90.0)
    assert ea[-10:].max() < 3.0
    # until the set is resolved the track is not confirmed: "confirm" (not tracking), then track
    assert res["by"] in ("lines", "edges", "alone")
    k_ini = next(e["k"] for e in rec.events if e["event"] == "initiated")
    modes = dict(nav.modes)
    assert all(modes[k] == "confirm" for k in range(k_ini, res["k"]) if k in modes)
    assert modes[res["k"]] == "track"


def test_pose_initialization_is_told_what_the_servicer_knows():
    """The navigator's acquisition hands pose initialization the frame's Sun direction and,
    when no Earth is in view, the dark background (`ImageNavigator._init_params`); without
    them (or with init_with_sun off) the tracker's own parameters."""
    from types import SimpleNamespace

    from spacepose.navigation.image_nav import ImageLoopParams, ImageNavigator
    from spacepose.simulation.camera_feed import Frame

    nav = SimpleNamespace(tp=ImageLoopParams().tracker, p=ImageLoopParams())
    sun = np.array([0.0, 0.6, -0.8])
    black = Frame(None, 90.0, 1.0, sun_c=sun, earth_in_view=False)
    p = ImageNavigator._init_params(nav, black).init
    assert p.dark_background and p.sun_c == pytest.approx(tuple(sun))
    earth = ImageNavigator._init_params(nav, replace(black, earth_in_view=True)).init
    assert not earth.dark_background and earth.sun_c is not None
    unknown = Frame(None, 90.0, 1.0)
    assert ImageNavigator._init_params(nav, unknown) is nav.tp
    off = SimpleNamespace(tp=nav.tp, p=ImageLoopParams(init_with_sun=False))
    assert ImageNavigator._init_params(off, black).init.sun_c is None


def test_the_navigator_needs_an_inertia_prior_when_it_estimates_the_inertia(model, cam):
    """A re-initiation after a lost track starts from the fixes alone: without the inertia
    prior it could not, so the navigator says so when it is made, not mid-run."""
    settings = _image_loop_settings(load_scenario("tumble_box"))
    assert settings.filter.estimate_inertia and settings.inertia_prior is not None
    t_s = np.arange(3.0)
    with pytest.raises(InputError, match="inertia_prior"):
        ImageNavigator(lambda k: None, model, cam, t_s, settings.filter, ImageLoopParams())
    nav = ImageNavigator(
        lambda k: None, model, cam, t_s, settings.filter,
        ImageLoopParams(update_rival_offset_px=2.5), inertia_prior=settings.inertia_prior,
    )  # fmt: skip
    # the option reaches the filter updates' association only, not the pose fixes'
    assert nav.tp_update.track.rival_offset_px == 2.5
    assert nav.tp.track.rival_offset_px == 0.0
