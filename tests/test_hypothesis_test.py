"""The resolution rule of the image loop's parallel filters (navigation.hypotheses): the line
log-likelihood and the edge evidence must agree (ImageLoopParams.llr_threshold, edge_margin,
edge_veto, edge_min_px). One row per case: the chains' log-likelihoods, each rival's edge
margin over the lead (None: not measured), and the expected winner (index) and test."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from spacepose.models import load_wireframe
from spacepose.navigation.hypotheses import (
    Chain,
    HypothesisSet,
    agreed_winner,
    asymmetry_cov,
    pose_fix,
    resolution_info,
    symmetric_fix,
    symmetric_pose,
)
from spacepose.navigation.image_nav import ImageLoopParams, ImageNavigator
from spacepose.navigation.initiation import Initiation
from spacepose.rotations import dcm_from_quat, quat_from_dcm, random_quaternion
from spacepose.vision.groups import model_symmetries, symmetry_residual
from spacepose.vision.tracker import pose_distance

P = ImageLoopParams()
T = P.llr_threshold


def _winner(chains):
    return agreed_winner(chains, P.llr_threshold, P.edge_margin, P.edge_veto, P.edge_min_px)


def _chains(lls, margins):
    out = [Chain([], ll=lls[0])]
    for ll, m in zip(lls[1:], margins, strict=True):
        c = Chain([], ll=ll)
        if m is not None:
            c.edge_w = 2 * P.edge_min_px
            c.edge_net = m * c.edge_w
        out.append(c)
    return out


CASES = [
    # lls (lead first), rival edge margins over the lead, winner index, by
    ((0.0,), (), 0, "alone"),
    # the edges do not tell them apart: nor can the lines (the same parts differ)
    ((T + 1, 0.0), (None,), None, ""),
    ((T + 1, 0.0), (-0.15,), 0, "lines"),  # the edges on the lead's side: the lines decide
    # a rival displaces the lead only with the edges for it beyond the indifference zone
    ((0.0, T + 1), (None,), None, ""),
    ((0.0, T + 5), (0.05,), None, ""),
    ((0.0, T + 1), (0.15,), 1, "lines"),
    ((T + 20, 0.0), (0.05,), None, ""),  # inside the indifference zone, either side
    ((T + 20, 0.0), (-0.05,), None, ""),
    ((T + 1, 0.0), (0.15,), None, ""),  # the lead leads on the lines, is behind on the edges
    ((0.0, T + 20), (-0.15,), None, ""),  # a flip explains the lines better, the edges say no
    ((0.0, 1.0), (0.3,), 1, "edges"),  # the edges decide what the lines cannot
    ((1.0, 0.0), (-0.3,), 0, "edges"),
    ((T + 10, 0.0), (0.3,), None, ""),  # decisive edges, contradicted by the lines
    ((0.0, 1.0, 2.0), (0.3, None), None, ""),  # a rival not measured: the edges cannot decide
    ((0.0, T + 2, 1.0), (0.25, 0.0), 1, "lines"),
    ((0.0, 0.5, 1.0), (-0.3, -0.25), 0, "edges"),
]


@pytest.mark.parametrize("lls, margins, winner, by", CASES)
def test_the_two_tests_must_agree(lls, margins, winner, by):
    chains = _chains(lls, margins)
    win, how = _winner(chains)
    assert (None if win is None else chains.index(win)) == winner
    assert how == by
    # the navigator decides with the same rule and its own parameters
    assert ImageNavigator._agreed_winner(SimpleNamespace(p=P), chains) == (win, how)


def test_resolution_info_reports_the_set():
    chains = _chains((0.0, T + 2, 1.0), (0.25, None))
    chains[1].rank, chains[1].flip = 2, True
    info = resolution_info(HypothesisSet(chains, 100.0, 7, True), chains[1], "lines", 107.0,
                           P.edge_min_px)  # fmt: skip
    assert info["hypotheses"] == 3 and info["after_s"] == 7.0 and info["frames"] == 7
    assert info["llr"] == pytest.approx(T + 1.0) and info["edge_margins"] == [0.25, None]
    assert info["switched"] and info["winner_flip"] and info["winner_rank"] == 2
    assert info["flip_involved"] and info["by"] == "lines"
    alone = resolution_info(HypothesisSet(chains[:1], 0.0, 1), None, "ambiguous", 1.0, 200.0)
    assert alone["llr"] == math.inf and not alone["switched"] and alone["winner_rank"] is None


def test_edge_margin_needs_enough_discriminative_length():
    c = Chain([], ll=1.0, edge_net=0.25 * P.edge_min_px, edge_w=P.edge_min_px / 2)
    lead = Chain([], ll=0.0)
    win, how = _winner([lead, c])
    assert math.isclose(c.edge_margin, 0.5)
    assert win is None and how == ""  # margin 0.5 on too little length: nothing decided
    c.edge_w = P.edge_min_px
    c.edge_net = 0.5 * c.edge_w
    win, how = _winner([lead, c])
    assert win is c and how == "edges"
    assert P.edge_veto < P.edge_margin


def _symmetric_nav(calls):
    c, syms = model_symmetries(load_wireframe("tango"))
    nav = SimpleNamespace(
        p=P,
        symmetries=[(A, None) for A, proper in syms if proper],
        symmetry_centre=np.asarray(c),
        config=None,
        inertia_prior=None,
        counts={"symmetric_rivals": 0, "correlated_initiations": 0},
    )
    nav._same = lambda a, b: ImageNavigator._same(nav, a, b)
    nav._batch = lambda fixes, prior: ImageNavigator._batch(nav, fixes, prior)

    def initiator(fixes, config, prior, inertia_prior):
        calls.append(fixes)
        return Initiation(state=object(), ok=True, chi2=30.0, dof=30, reason="")

    nav.initiator = initiator
    return nav


def test_an_initiation_always_weighs_the_models_symmetric_flip():
    """Tango's solid part is near-symmetric under 180 deg about its z axis: a chain initiated
    alone gets that flip as a rival (its fixes: the symmetric poses, the model's symmetry
    centre where it was), initiated from those fixes; a chain set that holds the flip already
    gets it too (twins are merged later); with symmetric_rivals off, none."""
    calls = []
    nav = _symmetric_nav(calls)
    assert len(nav.symmetries) == 1
    A, c = nav.symmetries[0][0], nav.symmetry_centre
    rng = np.random.default_rng(5)
    fixes = []
    for k in range(6):
        q, t = random_quaternion(rng), np.r_[rng.normal(0, 0.2, 2), 4.0]
        fixes.append(pose_fix(float(k), q, t, np.eye(6) * 1e-4, None))
    lead = Chain(list(fixes))
    rivals = ImageNavigator._symmetric_rivals(nav, lead, [lead], None)
    assert len(rivals) == 1 and rivals[0].flip and nav.counts["symmetric_rivals"] == 1
    assert len(calls[0]) == P.initiate_fixes
    for f, g in zip(fixes, rivals[0].fixes, strict=True):
        R, Rg = dcm_from_quat(f.q_c_t), dcm_from_quat(g.q_c_t)
        np.testing.assert_allclose(Rg, R @ A, atol=1e-9)
        np.testing.assert_allclose(Rg @ c + g.t_c, R @ c + f.t_c, atol=1e-12)
        assert pose_distance(f.q_c_t, f.t_c, g.q_c_t, g.t_c)[0] > 170.0
    # the flip already held by another chain: the rival is still made (that chain may be a
    # poor initiation of the same flip, tumble_c seed 3702: 11 deg off, where the mapped fixes
    # were 1 deg off); twins are merged by the parallel filters
    again = ImageNavigator._symmetric_rivals(nav, lead, [lead, rivals[0]], None)
    assert len(again) == 1
    nav.p = ImageLoopParams(symmetric_rivals=False)
    assert ImageNavigator._symmetric_rivals(nav, lead, [lead], None) == []


def test_symmetric_pose_keeps_the_centre_and_is_an_involution():
    rng = np.random.default_rng(2)
    R = dcm_from_quat(random_quaternion(rng))
    t, c = rng.normal(size=3), rng.normal(size=3)
    A = np.diag([-1.0, -1.0, 1.0])
    R1, t1, J = symmetric_pose(R, t, A, c)
    np.testing.assert_allclose(R1 @ c + t1, R @ c + t, atol=1e-12)
    R2, t2, J2 = symmetric_pose(R1, t1, A, c)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)
    np.testing.assert_allclose(J2 @ J, np.eye(6), atol=1e-12)
    assert quat_from_dcm(R1).shape == (4,)


def test_a_symmetric_fix_carries_the_models_asymmetry():
    """Tango is only nearly symmetric under its 180 deg z flip: its mapped solid edges sit
    ~2.4 cm RMS from the model's (a mirror that is exact: 0); the flip's fix gets that as an
    extra position and (over the model's radius) attitude variance on top of J P J^T."""
    model = load_wireframe("tango")
    c, syms = model_symmetries(model)
    by_kind = {proper: A for A, proper in syms}
    rms, radius = symmetry_residual(model, by_kind[True])
    assert 0.01 < rms < 0.04 and 0.3 < radius < 0.6
    exact = [A for A, proper in syms if symmetry_residual(model, A)[0] < 1e-9]
    assert exact and all(not np.isclose(np.linalg.det(A), 1.0) for A in exact)  # a mirror
    extra = asymmetry_cov(rms, radius)
    np.testing.assert_allclose(np.diag(extra), [rms**2] * 3 + [(rms / radius) ** 2] * 3)
    rng = np.random.default_rng(4)
    q = random_quaternion(rng)
    f = pose_fix(0.0, q, np.array([0.1, 0.0, 4.0]), np.eye(6) * 1e-6, None)
    plain, wide = symmetric_fix(f, by_kind[True], c), symmetric_fix(f, by_kind[True], c, extra)
    np.testing.assert_allclose(wide.cov - plain.cov, extra, atol=1e-15)
    np.testing.assert_allclose(wide.t_c, plain.t_c)


def test_filter_exclude_tags_leaves_those_lines_out_of_the_update_only():
    """filter_exclude_tags drops the matched lines of those model edges from the filter's
    measurements (the antennae's detected lines sit ~1 px off their axis frame after frame:
    docs/images_loop.md); the association and its score keep them."""
    from spacepose.camera import load_camera
    from spacepose.models import load_mesh
    from spacepose.render import render
    from spacepose.vision.tracker import detect, track

    cam, model = load_camera("prisma"), load_wireframe("tango")
    q = np.array([0.14182, -0.2032, -0.60846, -0.75391])
    q /= np.linalg.norm(q)
    t = np.array([0.0049, -0.0991, 2.9039])
    image = render(load_mesh("tango"), cam, q, t, np.array([0.6373, 0.729, 0.2498]), rng=3).image
    det = detect(image, cam)
    P = np.diag([1e-6] * 3 + [np.deg2rad(0.1) ** 2] * 3)
    res = track(det, q, t, P, cam, model)
    tags = np.asarray(model.edge_tags)
    e = res.association.edge_index
    assert (tags[e] == "antenna").any() and (tags[e] != "antenna").any()

    def meas(**kw):
        nav = SimpleNamespace(
            p=ImageLoopParams(**kw), tp=ImageLoopParams().tracker, model=model, interval_s=1.0
        )
        return ImageNavigator._measurements(nav, res, det)

    full, cut = meas(filter_exclude_tags=()), meas(filter_exclude_tags=("antenna",))
    keep = tags[np.asarray(full.edge_index)] != "antenna"
    assert len(cut) == keep.sum() < len(full)
    np.testing.assert_array_equal(cut.normals_c, full.normals_c[keep])
    np.testing.assert_array_equal(cut.variances, full.variances[keep])
    assert np.all(tags[np.asarray(cut.edge_index)] != "antenna")


def test_an_initiation_whose_fixes_agree_too_well_counts_them_once():
    """A batch residual chi-square below the lower 0.1 % quantile of its dof says the fixes'
    errors are correlated (not the independent measurements the batch assumes): the initiated
    ROE / attitude / rate covariance is scaled by the number of fixes; a typical chi-square,
    or the option off, leaves it alone."""
    from dataclasses import replace

    from spacepose.navigation import ServicerGeometry, initialize_state
    from spacepose.orbits import KeplerianElements

    chief = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), 0.0, 0.0, 0.3)
    geom = ServicerGeometry(chief=chief, R_c_rtn=np.array([[0.0, 0, -1], [1, 0, 0], [0, -1, 0]]))
    st = initialize_state(0.0, [1.0, 0, 0, 0], [0.0, 0.0, 4.0], geom)
    for chi2, on, scaled in ((0.3, True, True), (25.0, True, False), (0.3, False, False)):
        nav = SimpleNamespace(
            p=replace(P, correlated_fixes=on), config=None, inertia_prior=None,
            counts={"correlated_initiations": 0},
            initiator=lambda f, c, p, i, chi2=chi2: Initiation(st, True, chi2, 30),
        )  # fmt: skip
        out = ImageNavigator._batch(nav, [None] * 5, None)
        k = 5.0 if scaled else 1.0
        np.testing.assert_allclose(out.state.P[:12, :12], k * st.P[:12, :12])
        assert nav.counts["correlated_initiations"] == int(scaled)


@pytest.mark.parametrize(
    "mode, bank, reported",
    [
        ("track", None, "track"),
        ("track", "set", "confirm"),
        ("coast", "set", "confirm"),  # a coast does not confirm an unresolved set
        ("coast", None, "coast"),
        ("acquire", None, "acquire"),
    ],
)
def test_an_unresolved_hypothesis_set_is_not_tracking_even_in_a_coast(mode, bank, reported):
    """Seed 901 (black sky): an initiation whose two hypotheses were both wrong stayed
    unresolved, then coasted 25 s over cluttered frames; those samples were counted as
    tracking (mode "coast") and so as silent wrong answers. They are "confirm" now."""
    from spacepose.navigation.track_manager import Mode, ModeState

    nav = SimpleNamespace(mode=ModeState(Mode(mode)), bank=bank)
    assert ImageNavigator.reported_mode.fget(nav) == reported


def _geometry_and_state():
    from spacepose.navigation import ServicerGeometry, initialize_state
    from spacepose.orbits import KeplerianElements

    chief = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), 0.0, 0.0, 0.3)
    geom = ServicerGeometry(chief=chief, R_c_rtn=np.array([[0.0, 0, -1], [1, 0, 0], [0, -1, 0]]))
    q = np.array([0.3, -0.6, 0.5, 0.55]) / np.linalg.norm([0.3, -0.6, 0.5, 0.55])
    return geom, initialize_state(0.0, q, [0.1, -0.05, 5.0], geom, omega_c=[0.02, -0.01, 0.03])


def test_a_pose_offset_covariance_is_exactly_q_in_the_camera_and_leaves_the_rates():
    """add_pose_offset_covariance adds a pose offset common to every fix (a symmetric rival's
    asymmetry): the camera-frame pose covariance grows by exactly Q; the offset is at rest, so
    the relative velocity's covariance ([rho; rho_dot] = M roe) and the rates' do not change."""
    from dataclasses import replace

    from spacepose.navigation.mekf import add_pose_offset_covariance, pose_covariance_camera

    geom, st = _geometry_and_state()
    st = replace(st, P=1e-8 * np.eye(12))  # (an acquisition's km-scale a*da would swamp Q)
    rng = np.random.default_rng(11)
    A = rng.normal(size=(6, 6))
    Q = A @ A.T * 1e-4
    new = add_pose_offset_covariance(st, geom, Q)
    np.testing.assert_allclose(
        pose_covariance_camera(new, geom) - pose_covariance_camera(st, geom), Q, atol=1e-12
    )
    V = geom.roe_map[3:] / st.a_ref  # the relative velocity's rows of the error-state map
    dP = new.P - st.P
    np.testing.assert_allclose(V @ dP[:6, :6] @ V.T, 0.0, atol=1e-15)
    np.testing.assert_array_equal(dP[9:12, :], 0.0)
    assert np.all(np.linalg.eigvalsh(new.P) > 0)


def test_a_pose_rate_covariance_is_exactly_q_on_the_velocity_and_rate():
    """add_pose_rate_covariance adds a pose-rate offset (the asymmetry's drift over a batch):
    the relative velocity's covariance in RTN grows by exactly R_rtn_c Q_v R_c_rtn, the
    target rate's by R_t_c Q_w R_c_t, and the pose at this time does not change."""
    from dataclasses import replace

    from spacepose.navigation.mekf import add_pose_rate_covariance, pose_covariance_camera
    from spacepose.rotations import dcm_from_quat

    geom, st = _geometry_and_state()
    st = replace(st, P=1e-8 * np.eye(12))
    rng = np.random.default_rng(12)
    A = rng.normal(size=(6, 6))
    Q = A @ A.T * 1e-4
    new = add_pose_rate_covariance(st, geom, Q)
    np.testing.assert_allclose(
        pose_covariance_camera(new, geom), pose_covariance_camera(st, geom), atol=1e-12
    )
    V = geom.roe_map[3:] / st.a_ref
    dP = new.P - st.P
    R_rtn_c = geom.R_c_rtn.T
    np.testing.assert_allclose(V @ dP[:6, :6] @ V.T, R_rtn_c @ Q[:3, :3] @ R_rtn_c.T, atol=1e-12)
    R_t_c = (geom.R_c_s @ dcm_from_quat(st.q_s_t)).T
    np.testing.assert_allclose(dP[9:12, 9:12], R_t_c @ Q[3:, 3:] @ R_t_c.T, atol=1e-15)
    np.testing.assert_array_equal(dP[6:9, :], 0.0)
    assert np.all(np.linalg.eigvalsh(new.P) > 0)


def test_the_asymmetry_takes_the_scale_along_the_line_of_sight():
    rms, radius = 0.024, 0.4
    t = np.array([0.3, -0.2, 5.0])
    Q = asymmetry_cov(rms, radius, t)
    u = t / np.linalg.norm(t)
    assert math.isclose(u @ Q[:3, :3] @ u, (np.linalg.norm(t) * rms / radius) ** 2, rel_tol=1e-12)
    e = np.cross(u, [1.0, 0, 0])
    e /= np.linalg.norm(e)
    assert math.isclose(e @ Q[:3, :3] @ e, rms**2, rel_tol=1e-12)
    np.testing.assert_allclose(Q[3:, 3:], np.eye(3) * (rms / radius) ** 2)
    np.testing.assert_allclose(asymmetry_cov(rms, radius), np.diag([rms**2] * 3 + [0.0036] * 3))


def test_a_symmetric_rival_carries_the_asymmetry_once_for_all_its_fixes():
    """With rival_asymmetry the rival's fixes are the plain mapped poses (the error is common
    to all of them: a batch would average it down), and the asymmetry is added once to the
    initiated state (line of sight at the last fix)."""
    from dataclasses import replace

    from spacepose.navigation.mekf import add_pose_offset_covariance, add_pose_rate_covariance

    geom, st = _geometry_and_state()
    calls = []
    nav = _symmetric_nav(calls)
    model = load_wireframe("tango")
    A = nav.symmetries[0][0]
    asym = symmetry_residual(model, A)
    nav.symmetries = [(A, asym)]
    nav.initiator = lambda fixes, config, prior, ip: (
        calls.append(fixes) or Initiation(state=st, ok=True, chi2=30.0, dof=30, reason="")
    )
    rng = np.random.default_rng(5)
    fixes = [
        pose_fix(float(k), random_quaternion(rng), np.r_[0.1, 0.0, 4.0 + 0.1 * k], 1e-4 * np.eye(6),
                 geom)
        for k in range(6)
    ]  # fmt: skip
    (rival,) = ImageNavigator._symmetric_rivals(nav, Chain(list(fixes)), [], None)
    plain = symmetric_fix(fixes[-1], A, nav.symmetry_centre)
    np.testing.assert_allclose(calls[0][-1].cov, plain.cov)  # no extra on the fixes
    Q = asymmetry_cov(*asym, plain.t_c)
    want = add_pose_offset_covariance(st, geom, Q)
    # ... and its drift over the batch's span (5 fixes, 4 s) on the velocity and rate
    want = add_pose_rate_covariance(want, geom, Q / 4.0**2)
    np.testing.assert_allclose(rival.state.P, want.P)
    nav.p = replace(nav.p, rival_asymmetry_rate=False)
    (rival,) = ImageNavigator._symmetric_rivals(nav, Chain(list(fixes)), [], None)
    np.testing.assert_allclose(rival.state.P, add_pose_offset_covariance(st, geom, Q).P)


def _stand_in_tracking(monkeypatch, log_likelihood):
    """parallel_filters with STAND-INs for the tracker: a chain's state is its pose
    (`state.pose`), `track` returns that pose with log_likelihood(t_c) and no lines, and the
    edges discriminate nothing."""
    from spacepose.navigation import parallel_filters as pf

    def fake_track(det, q, tc, P, *a, **k):
        return SimpleNamespace(q_c_t=q, t_c=tc, log_likelihood=log_likelihood(tc), association=[])

    monkeypatch.setattr(pf, "predicted_pose", lambda s, g: s.pose)
    monkeypatch.setattr(pf, "pose_covariance_camera", lambda s, g: np.eye(6))
    monkeypatch.setattr(pf, "track", fake_track)
    zero = SimpleNamespace(net_a=0.0, net_b=0.0, weight=0.0)
    monkeypatch.setattr(pf, "discriminate", lambda *a, **k: zero)
    return pf


@pytest.mark.parametrize("other_first", [False, True])
def test_two_rivals_on_one_pose_are_merged_and_the_better_scored_stays(monkeypatch, other_first):
    """A symmetric rival and a pose-initialization alternative can hold the same flip: when
    their tracked poses agree (agree_deg, agree_m) the one with the higher score so far stays,
    the other is dropped (count `merged`); a rival that agrees with neither is kept, before or
    after them (other_first: the twin is not the first rival tracked; dropping it by equality
    compared the chains' arrays and raised, measured on the image loop of rt5313 at 772 s)."""
    lls = {}
    pf = _stand_in_tracking(monkeypatch, lambda tc: lls[float(tc[0])])
    q0 = np.array([1.0, 0, 0, 0])
    flip = np.array([0.0, 0, 0, 1.0])
    near = quat_from_dcm(dcm_from_quat(flip) @ dcm_from_quat([np.cos(0.01), np.sin(0.01), 0, 0]))

    def chain(q, x, ll, score):
        lls[x] = score
        state = SimpleNamespace(t=1.0, pose=(q, np.array([x, 0.0, 5.0])))
        return Chain([], ll=ll, state=state, prior=state)  # a re-acquisition's: arrays

    # the twin's score includes this frame's once: 0.5 + 1 against 0 + 2 keeps b
    for prior_a, prior_b, score_b, kept in (
        (0.0, 5.0, 1.0, 1),
        (5.0, 0.0, 1.0, 0),
        (0.5, 0.0, 2.0, 1),
    ):
        lead = Chain([], ll=0.0)
        a, b = chain(flip, 0.0, prior_a, 1.0), chain(near, 0.01, prior_b, score_b)
        other = chain(flip, 0.5, 0.0, 2.0)  # 0.5 m away: another hypothesis
        rivals = [other, a, b] if other_first else [a, b, other]
        nav = SimpleNamespace(
            bank=HypothesisSet([lead, *rivals], 0.0), p=P, mp=P.manager, counts={"merged": 0},
            camera=None, model=None, tp_update=None,
        )  # fmt: skip
        nav._advance = lambda c, t, g: None
        nav._agree = lambda x, y, nav=nav: pf.ParallelFilters._agree(nav, x, y)
        lead_res = SimpleNamespace(log_likelihood=3.0, q_c_t=q0, t_c=np.array([0.0, 0, 5.0]))
        frame = SimpleNamespace(image=None, sun_c=None)
        assert pf.ParallelFilters._hypothesis_test(nav, 1, 1.0, None, None, lead_res, frame) == (
            None,
            False,
        )
        assert nav.counts["merged"] == 1
        kept_chain = (a, b)[kept]
        expected = [lead, other, kept_chain] if other_first else [lead, kept_chain, other]
        assert [id(c) for c in nav.bank.chains] == [id(c) for c in expected]


@pytest.mark.parametrize("gap_s, resolved_at", [(10.0, 34.0), (0.0, 30.0)])
def test_a_coast_restarts_the_count_of_frames_before_a_resolution(monkeypatch, gap_s, resolved_at):
    """hypothesis_gap_s: 4 frames, a 26 s coast, then frames again: the set is resolved only
    after min_hypothesis_frames frames since the coast (at 34 s), not on the 5th frame overall
    (30 s, the rule off); the count for the ambiguity limit goes on."""
    pf = _stand_in_tracking(monkeypatch, lambda tc: 0.0)
    flip = np.array([0.0, 0, 0, 1.0])
    rival = Chain([], state=SimpleNamespace(t=1.0, pose=(flip, np.array([0.0, 0, 5.0]))))
    lead = Chain([])
    params = ImageLoopParams(hypothesis_gap_s=gap_s)
    resolved = []
    nav = SimpleNamespace(
        bank=HypothesisSet([lead, rival], 0.0), p=params, mp=params.manager,
        counts={"merged": 0}, camera=None, model=None, tp_update=None,
    )  # fmt: skip
    nav._advance = lambda c, t, g: None
    nav._agree = lambda x, y: False
    nav._agreed_winner = lambda chains: (chains[0], "lines")
    nav._resolved = lambda k, t, b, win, by: resolved.append(t)
    lead_res = SimpleNamespace(log_likelihood=1.0, q_c_t=np.array([1.0, 0, 0, 0]), t_c=np.zeros(3))
    frame = SimpleNamespace(image=None, sun_c=None)
    for t in (1.0, 2.0, 3.0, 4.0, 30.0, 31.0, 32.0, 33.0, 34.0):
        pf.ParallelFilters._hypothesis_test(nav, int(t), t, None, None, lead_res, frame)
        if resolved:
            break
    assert resolved == [resolved_at]
    assert nav.bank.frames == (9 if gap_s else 5) and nav.bank.recent == 5
