"""The inertia bank (navigation.inertia_bank): its shape hypotheses, the lines' log-likelihood
it compares them by (against the joint Gaussian density), its configuration, and closed loops:
a near-prolate target under the Tango model's oblate prior (the bank finds the rod and the
filter stays inside its bounds) and a principal-axis spin (no bank: nothing to tell apart)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.errors import ConfigError, InputError
from spacepose.navigation import (
    FilterConfig,
    ServicerGeometry,
    initialize_state,
    line_normals_from_pixels,
    predicted_pose,
    update_lines,
)
from spacepose.navigation.inertia import InertiaPrior, params_from_inertia
from spacepose.navigation.inertia_bank import (
    InertiaBankConfig,
    inertia_hypotheses,
    resolve_bank,
    start_bank,
)
from spacepose.navigation.mekf import measurement_jacobian
from spacepose.orbits import KeplerianElements
from spacepose.simulation.scenario import TWO_BODY_TRUTH

CHIEF = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.0, 0.3)
GEOM = ServicerGeometry(chief=CHIEF, R_c_rtn=np.array([[0.0, 0, -1], [1.0, 0, 0], [0, -1.0, 0]]))
TANGO_LIKE = (0.0351, 0.0361, 0.0533)  # the Tango model's homogeneous moments (an oblate body)


def _sorted_ratios(J) -> np.ndarray:
    w = np.linalg.eigvalsh(np.asarray(J, float))
    return w / w.max()


# ---- hypotheses ------------------------------------------------------------------------------
def test_an_oblate_prior_gives_three_plates_and_three_rods():
    hyps = inertia_hypotheses(InertiaPrior(TANGO_LIKE))
    assert [h.label for h in hyps][0] == "prior"
    np.testing.assert_allclose(hyps[0].tensor, np.diag(TANGO_LIKE), atol=1e-12)
    plates = [
        h for h in hyps if np.allclose(_sorted_ratios(h.tensor), [0.658, 0.677, 1], atol=2e-3)
    ]
    rods = [h for h in hyps if np.allclose(_sorted_ratios(h.tensor), [0.5, 0.99, 1], atol=5e-3)]
    assert len(plates) == 3 and len(rods) == 3 and len(hyps) == 6
    # each plate's major axis (each rod's minor one) along a different model axis
    major = {int(np.argmax(np.diag(h.tensor))) for h in plates}
    minor = {int(np.argmin(np.diag(h.tensor))) for h in rods}
    assert major == {0, 1, 2} and minor == {0, 1, 2}
    for h in hyps:  # the prior's scale and sigmas
        assert np.isclose(np.trace(h.tensor), sum(TANGO_LIKE))
        assert h.prior.ratio_sigma == 0.3 and h.prior.axes_sigma_rad == pytest.approx(
            np.deg2rad(10)
        )


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.05, 1.0), min_size=3, max_size=3),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
)
def test_every_hypothesis_is_a_rigid_body_and_none_repeats(s, rv):
    """Any positive second moments about any axes: every hypothesis is a valid inertia (SPD,
    triangle inequality: InertiaPrior validates), the first is the prior, none within
    same_tol of another, at most 12."""
    s = np.asarray(s)
    R = rot.dcm_from_quat(rot.quat_from_rotvec(np.asarray(rv)))
    J = R @ np.diag([s[1] + s[2], s[0] + s[2], s[0] + s[1]]) @ R.T
    hyps = inertia_hypotheses(InertiaPrior(tuple(map(tuple, J))))
    assert 1 <= len(hyps) <= 12
    np.testing.assert_allclose(hyps[0].tensor, J, atol=1e-9 * np.abs(J).max())
    norm = [h.tensor / np.trace(h.tensor) for h in hyps]
    for i in range(len(hyps)):
        params_from_inertia(hyps[i].tensor)
        for j in range(i):
            assert np.linalg.norm(norm[i] - norm[j]) >= 0.05


def test_a_sphere_needs_no_bank():
    prior = InertiaPrior((1.0, 1.0, 1.0))
    assert len(inertia_hypotheses(prior)) == 1
    state = initialize_state(0.0, [1, 0, 0, 0], [0, 0, 5.0], GEOM, inertia_prior=prior)
    assert start_bank(state, prior, InertiaBankConfig()) is None
    no_inertia = initialize_state(0.0, [1, 0, 0, 0], [0, 0, 5.0], GEOM)
    assert start_bank(no_inertia, InertiaPrior(TANGO_LIKE), InertiaBankConfig()) is None


def test_members_start_from_their_hypotheses_and_the_prior_keeps_what_it_learnt():
    prior = InertiaPrior(TANGO_LIKE)
    state = initialize_state(0.0, [1, 0, 0, 0], [0, 0, 5.0], GEOM, inertia_prior=prior)
    sl = state.inertia_slice
    P = state.P.copy()
    P[sl, :6] = P[:6, sl] = 1e-6  # something learnt: a cross-covariance
    state = replace(state, P=P, inertia_l=state.inertia_l + 0.01)
    bank = start_bank(state, prior, InertiaBankConfig(prior_weight=0.6))
    assert bank.members[0] is state and len(bank.members) == 6
    np.testing.assert_allclose(bank.posterior(), [0.6] + [0.08] * 5)
    hyps = inertia_hypotheses(prior)
    for m, h in zip(bank.members[1:], hyps[1:], strict=True):
        np.testing.assert_allclose(
            m.inertia / np.trace(m.inertia), h.tensor / np.trace(h.tensor), atol=1e-12
        )
        assert not m.P[sl, :6].any()
        np.testing.assert_allclose(m.P[sl, sl], h.prior.mean_and_covariance()[2])
        np.testing.assert_array_equal(m.P[:12, :12], state.P[:12, :12])
    # ended before it resolved: the lead is kept and says why
    st_end, rec = resolve_bank(bank, 5.0, InertiaBankConfig(), "track lost")
    assert st_end is state and rec["how"] == "track lost" and rec["chosen_is_prior"]
    assert resolve_bank(bank, 5.0, InertiaBankConfig()) is None  # nothing decided yet


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(time_s=0.0), "time_s"),
        (dict(prior_weight=1.0), "prior_weight"),
        (dict(resolve_probability=float("nan")), "resolve_probability"),
        (dict(prune_probability=0.9999), "prune_probability"),
        (dict(min_updates=0), "min_updates"),
    ],
)
def test_bad_bank_configuration_is_named(kw, match):
    with pytest.raises(InputError, match=match):
        InertiaBankConfig(**kw)


def test_scenario_fields_of_the_bank():
    from spacepose.analysis.run import settings_from_scenario
    from spacepose.simulation import load_scenario, with_overrides

    sc = load_scenario("tumble_box")
    assert settings_from_scenario(sc).inertia_bank == InertiaBankConfig(time_s=600.0)
    off = with_overrides(sc, {"filter.inertia_bank": False})
    assert settings_from_scenario(off).inertia_bank is None
    with pytest.raises(ConfigError, match="inertia_bank_time_s"):
        with_overrides(sc, {"filter.inertia_bank_time_s": -5.0})


# ---- the log-likelihood ----------------------------------------------------------------------
def _lines(rng, state, k, outlier_first=False):
    cam = load_camera("prisma")
    q, t = predicted_pose(state, GEOM)
    R = rot.dcm_from_quat(q)
    p1 = rng.uniform(-0.4, 0.4, (k, 3))
    p2 = rng.uniform(-0.4, 0.4, (k, 3))
    uv1 = cam.project(p1 @ R.T + t) + rng.normal(0, 1.0, (k, 2))
    uv2 = cam.project(p2 @ R.T + t) + rng.normal(0, 1.0, (k, 2))
    if outlier_first:  # moved 300 px across itself
        d = uv2[0] - uv1[0]
        off = 300.0 * np.array([-d[1], d[0]]) / np.linalg.norm(d)
        uv1[0] += off
        uv2[0] += off
    return line_normals_from_pixels(uv1, uv2, cam, 2.0, p1, p2)


def _prior(q):
    """A well-conditioned prior (the comparison is to rounding: a 1 m/s velocity sigma beside
    1e-7 rad^2 line variances leaves 1e-4 nats of it)."""
    return initialize_state(
        0.0, q, [0.1, -0.2, 6.0], GEOM, sigma_pos_c=[0.02] * 3, sigma_att_c=np.deg2rad([0.5] * 3),
        sigma_vel_c=[1e-3] * 3, sigma_omega_c=np.deg2rad([0.05] * 3),
    )  # fmt: skip


def _joint_log_density(state, meas, lines) -> float:
    """log N(z; 0, H P H^T + R) of the stacked decorrelated rows of `lines` at the prior."""
    N, H, _ = measurement_jacobian(state, GEOM, meas.model_p1_t, meas.model_p2_t)
    rows, z, var = [], [], []
    for k in lines:
        sign = 1.0 if meas.normals_c[k] @ N[k] >= 0 else -1.0
        rows.append(meas.basis_c[k] @ H[k])
        z.append(meas.basis_c[k] @ (sign * meas.normals_c[k] - N[k]))
        var.append(meas.variances[k])
    Hs, z, var = np.vstack(rows), np.concatenate(z), np.concatenate(var)
    S = Hs @ state.P @ Hs.T + np.diag(var)
    _, logdet = np.linalg.slogdet(2.0 * np.pi * S)
    return float(-0.5 * (z @ np.linalg.solve(S, z) + logdet))


def test_log_likelihood_is_the_joint_gaussian_density_of_the_lines():
    """The sum of the sequential scalar terms is the joint density of all the lines' rows
    (the chain rule), exactly for the linearised model: checked against the stacked form."""
    rng = np.random.default_rng(11)
    cfg = FilterConfig(iterations=1, gate_sigma=1e3)
    for _ in range(5):
        q = rot.random_quaternion(rng)
        state = _prior(q)
        meas = _lines(rng, state, 6)
        _, stats = update_lines(state, GEOM, meas, cfg)
        assert stats.used == 6
        ref = _joint_log_density(state, meas, range(6))
        assert stats.log_likelihood == pytest.approx(ref, rel=1e-8, abs=1e-7)
        assert abs(stats.log_likelihood) > 1.0


def test_a_gated_line_counts_at_its_gate():
    """An outlier (300 px off) is gated and contributes -(2 g^2 + ln det(2 pi S))/2: a filter
    that has to reject lines is less likely than one that explains them."""
    rng = np.random.default_rng(3)
    cfg = FilterConfig(iterations=1)
    q = rot.random_quaternion(rng)
    state = _prior(q)
    meas = _lines(rng, state, 5, outlier_first=True)
    _, stats = update_lines(state, GEOM, meas, cfg)
    assert stats.rejected["gated"] == 1 and stats.used == 4
    N, H, _ = measurement_jacobian(state, GEOM, meas.model_p1_t, meas.model_p2_t)
    h0 = meas.basis_c[0] @ H[0]
    S0 = h0 @ state.P @ h0.T + np.diag(meas.variances[0])
    penalty = -(cfg.gate_sigma**2) - 0.5 * np.log(np.linalg.det(2 * np.pi * S0))
    ref = penalty + _joint_log_density(state, meas, range(1, 5))
    assert stats.log_likelihood == pytest.approx(ref, rel=1e-8, abs=1e-7)


# ---- closed loops ----------------------------------------------------------------------------
ROD = [[1.5612, 0.6957, -0.1263], [0.6957, 1.5582, 0.1191], [-0.1263, 0.1191, 2.2436]]


def _rod_scenario(bank: bool):
    """A near-prolate target (principal moments 0.84, 2.25, 2.27 kg m^2: a rod whose small
    moment lies in the model's x-y plane) tumbling at 3.3 deg/s under the Tango model's oblate
    prior (the random tumble rt5313 of docs/navigation.md, 400 s, two-body truth)."""
    from spacepose.simulation import load_scenario, with_overrides

    return with_overrides(
        load_scenario("tumble_box"),
        {
            "duration_s": 400.0,
            "target.spacecraft.inertia_kg_m2": ROD,
            "target.attitude.q_s_t": [0.14104, -0.18559, -0.86656, -0.44128],
            "target.attitude.omega_deg_s": [-2.6410, 0.1727, 1.9463],
            "measurements.seed": 5313,
            "filter.inertia_bank": bank,
            **TWO_BODY_TRUTH,
        },
    )


@pytest.fixture(scope="module")
def rod_runs():
    from spacepose.analysis.run import run_scenario

    return {bank: run_scenario(_rod_scenario(bank)) for bank in (True, False)}


def test_the_bank_finds_the_rod_and_shortens_the_transient(rod_runs):
    """Measured (400 s): the bank starts at 23 s and resolves to a rod at 125 s; the attitude
    error over 100-400 s is 2.8 deg rms against 6.0 without it (10 deg peaks, 0 % inside
    3-sigma for 100 s), and 93 % inside its bounds over 250-400 s (71 % without). What is
    left: the truth's small axis lies 45 deg between two hypotheses' axes, and the chosen member
    is outside its bounds while it turns its axes there (150-250 s: docs/navigation.md,
    "Inertia bank")."""
    s = rod_runs[True].summary
    b = s["inertia_bank"]
    assert b["how"] == "resolved" and b["chosen"].startswith("dual")
    assert b["ended_s"] - b["started_s"] < 300.0

    def rms_deg(run, t0, t1):
        m = (run.t_s >= t0) & (run.t_s < t1)
        return np.rad2deg(np.sqrt(np.mean(np.sum(run.e_r[m] ** 2, axis=1))))

    on, off = rod_runs[True].run, rod_runs[False].run
    assert rms_deg(on, 100, 400) < 0.6 * rms_deg(off, 100, 400)
    late = on.t_s >= 250.0
    assert np.all(np.abs(on.e_r[late]) <= 3 * on.sigma_att_c[late], axis=1).mean() > 0.85
    assert "inertia_bank" not in rod_runs[False].summary


def test_a_principal_axis_spin_starts_no_bank():
    from spacepose.analysis.run import run_scenario
    from spacepose.simulation import load_scenario, with_overrides

    sc = with_overrides(load_scenario("roe3"), {"duration_s": 200.0, **TWO_BODY_TRUTH})
    res = run_scenario(sc)
    assert res.run.inertia_bank is None and "inertia_bank" not in res.summary


def test_a_flicker_of_the_euler_model_starts_no_bank_and_an_idle_bank_ends():
    """The bank starts once the Euler model has run start_after_s without a break (a principal-
    axis spin's transient flickers over the threshold for a few steps: roe3 seed 12 did for 3
    and would have paid 6 filters for 600 s), and ends, its lead kept, after idle_s off."""
    from spacepose.navigation.inertia_bank import InertiaBankRun

    prior = InertiaPrior(TANGO_LIKE)
    base = initialize_state(0.0, [1, 0, 0, 0], [0, 0, 5.0], GEOM, inertia_prior=prior)
    runner = InertiaBankRun(InertiaBankConfig(start_after_s=10.0, idle_s=30.0), prior)

    def at(t, on):
        return replace(base, t=float(t), euler_active=on)

    for t in range(0, 5):  # 5 s on, then off: no bank
        runner.step(at(t, True), float(t), True)
    runner.step(at(5, False), 5.0, True)
    assert runner.bank is None
    for t in range(6, 16):  # on again, but not tracking: no bank
        runner.step(at(t, True), float(t), False)
    assert runner.bank is None
    for t in range(16, 27):  # on and tracking for 10 s: the bank starts
        runner.step(at(t, True), float(t), True)
    assert runner.bank is not None and runner.bank.t_start == 26.0
    for t in range(27, 57):  # off for 29 s: still running
        runner.step(at(t, False), float(t), True)
    assert runner.bank is not None
    out = runner.step(at(57, False), 57.0, True)
    assert runner.bank is None and out.t == 26.0  # the lead (not propagated in this test)
    rec = runner.finish(out, 60.0)
    assert rec["how"] == "not excited (the Euler model off)" and rec["chosen"] == "prior"
    for t in range(60, 80):  # once per run
        runner.step(at(t, True), float(t), True)
    assert runner.bank is None


def test_a_member_whose_update_fails_leaves_and_never_leads(monkeypatch):
    """A member whose update raises (its own state gone bad) leaves the bank named "update
    failed", even when the others' lines are unlikely (its log weight does not stand still
    while theirs fall); the lead's failure is the run's and is raised."""
    from spacepose.navigation import inertia_bank as ib

    prior = InertiaPrior(TANGO_LIKE)
    rng = np.random.default_rng(5)
    state = _prior(rot.random_quaternion(rng))
    state = initialize_state(
        0.0, predicted_pose(state, GEOM)[0], [0.1, -0.2, 6.0], GEOM, inertia_prior=prior
    )
    bank = start_bank(state, prior, InertiaBankConfig())
    bad = bank.members[2]
    real = ib.update_lines

    def update(m, *a, **k):
        if m is bad:
            raise InputError("state.P has negative variances on its diagonal")
        new, st = real(m, *a, **k)
        st.log_likelihood = -1e6  # every other member finds these lines very unlikely
        return new, st

    monkeypatch.setattr(ib, "update_lines", update)
    meas = _lines(rng, state, 4)
    out, _ = ib.bank_update(bank, GEOM, meas, FilterConfig(), InertiaBankConfig())
    assert bank.labels[2] not in out.labels and len(out.members) == 5
    assert out.dropped[bank.labels[2]][1] == "update failed"
    assert np.all(np.isfinite(out.log_weight))
    bad = bank.members[bank.lead]
    with pytest.raises(InputError, match="negative variances"):
        ib.bank_update(bank, GEOM, meas, FilterConfig(), InertiaBankConfig())


def test_the_image_loop_runs_the_bank():
    """With images in the loop (rendered frames, the navigator's own acquisition and parallel
    pose filters) the bank starts once the track's Euler model has run 10 s, its members take
    the lines the navigator associated at the lead's prediction, and it resolves to a rod for
    rt5313's shape under the Tango prior (120 s, black sky; measured: started at 20 s, a rod
    kept at 84 s)."""
    from spacepose.analysis.image_run import run_images
    from spacepose.simulation import with_overrides

    sc = with_overrides(_rod_scenario(True), {"duration_s": 120.0})
    s = run_images(sc, None, earth=False, contact_sheet=False).summary
    b = s["inertia_bank"]
    assert b["how"] == "resolved" and b["chosen"].startswith("dual")
    assert 10.0 <= b["started_s"] < b["ended_s"] < 120.0
    assert s["track"]["first_track_s"] <= b["started_s"] - 10.0
