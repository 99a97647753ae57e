"""Data snooping of line matches (`vision.snooping`, `TrackParams.snoop_nis`).

The leave-one-out statistic against a brute-force refit without the match (property test), its
chi-square(2) distribution when the matches are what the model says, and on Tango's projected
edges: a segment moved 12 px off its edge is matched without the test and removed with it, the
refined pose then stays on the truth (measured 0.22 deg with the test, 0.92 deg without, six
lines), clean noisy lines keep every match.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.models import load_wireframe, visible_segments
from spacepose.vision.snooping import jackknife_covariance, leave_one_out_nis, snoop
from spacepose.vision.tracking import TrackParams, associate
from test_tracking_refine import Q_C_T, T_C  # the same 3/4 view of Tango at 2.9 m


def _system(rng, K):
    J = rng.normal(scale=300.0, size=(K, 2, 6))  # px per m / rad, as a 3 m view's
    sd = rng.uniform(0.5, 2.0, K)
    L = rng.normal(size=(6, 6)) * 0.01
    P = L @ L.T + np.diag([1e-4] * 3 + [1e-4] * 3)
    return J, sd, P


def _refit_without(J, r, sd, P, i, offset):
    """The linearised least-squares fit without match i, by loops: its normal matrix A and
    its solution (the prior centred `offset` from the linearisation point)."""
    Pinv = np.linalg.inv(P)
    A, b = Pinv.copy(), -Pinv @ offset
    for j in range(len(r)):
        if j != i:
            A += J[j].T @ J[j] / sd[j] ** 2
            b += J[j].T @ r[j] / sd[j] ** 2
    return A, np.linalg.solve(A, b)


def _drawn(K, seed):
    """(rng, J, r, sd, P): a random system of K matches (`_system`) with residuals of a few
    pixels, for the property tests against the brute-force refits."""
    rng = np.random.default_rng(seed)
    J, sd, P = _system(rng, K)
    return rng, J, rng.normal(scale=3.0, size=(K, 2)), sd, P


def _brute(J, r, sd, P, offset):
    """T_i by refitting without match i (the definition in the module docstring)."""
    out = []
    for i in range(len(r)):
        A, d = _refit_without(J, r, sd, P, i, offset)
        v = r[i] - J[i] @ d
        S = J[i] @ np.linalg.inv(A) @ J[i].T + sd[i] ** 2 * np.eye(2)
        out.append(v @ np.linalg.solve(S, v))
    return np.array(out)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 12), st.integers(0, 2**31 - 1))
def test_leave_one_out_is_the_refit_without_the_match(K, seed):
    rng, J, r, sd, P = _drawn(K, seed)
    offset = rng.normal(scale=0.005, size=6)
    T = leave_one_out_nis(J, r, sd, P, offset)
    np.testing.assert_allclose(T, _brute(J, r, sd, P, offset), rtol=1e-6, atol=1e-9)


def test_the_statistic_is_chi_square_2_when_the_matches_fit_the_model():
    """Pose drawn from the prior, residuals from the linear model and the noise: T ~ chi2(2)."""
    rng = np.random.default_rng(7)
    T = []
    for _ in range(400):
        J, sd, P = _system(rng, 8)
        offset = rng.normal(scale=0.003, size=6)  # the linearisation point off the prior's centre
        x = -offset + np.linalg.cholesky(P) @ rng.normal(size=6)  # truth, from the linearisation
        r = np.einsum("kai,i->ka", J, x) + sd[:, None] * rng.normal(size=(8, 2))
        T.append(leave_one_out_nis(J, r, sd, P, offset))
    T = np.concatenate(T)
    assert abs(T.mean() - 2.0) < 0.1
    assert abs(np.mean(T > chi2.ppf(0.95, 2)) - 0.05) < 0.01


def test_snoop_finds_the_wrong_match_and_no_other():
    rng = np.random.default_rng(3)
    J, sd, P = _system(rng, 8)
    x = np.linalg.cholesky(P) @ rng.normal(size=6)
    r = np.einsum("kai,i->ka", J, x) + sd[:, None] * rng.normal(size=(8, 2))
    assert len(snoop(J, r, sd, P, 18.4, 3)) == 0
    r[5] += 12.0 * sd[5]
    assert snoop(J, r, sd, P, 18.4, 3).tolist() == [5]
    assert len(snoop(J, r, sd, P, 0.0, 0)) == 0  # nothing may be removed
    assert len(snoop(J[:3], r[:3], sd[:3], P, 18.4, 3)) == 0  # three cannot test one another


@pytest.fixture(scope="module")
def scene():
    cam, model = load_camera("prisma"), load_wireframe("tango")
    vis = visible_segments(model, rot.dcm_from_quat(Q_C_T), T_C, cam, min_length_px=20)
    seg = np.hstack([vis.uv1, vis.uv2])
    order = np.argsort(-np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]))
    return cam, model, seg[order]  # longest first


MOVED = 2  # the third longest segment: the two longer ones move out of their gates when shifted


P_POSE = np.diag([0.01**2] * 3 + [np.deg2rad(0.8) ** 2] * 3)
Q_PRED = rot.quat_multiply(rot.quat_from_rotvec(np.deg2rad([0.3, -0.2, 0.1])), Q_C_T)
T_PRED = T_C + np.array([0.003, -0.002, 0.01])


def _shifted(seg, i, px):
    s = seg.copy()
    d = s[i, 2:] - s[i, :2]
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    s[i] += px * np.r_[n, n]
    return s


def _angle_deg(q):
    return float(np.rad2deg(rot.rotation_angle(rot.quat_multiply(q, rot.quat_conj(Q_C_T)))))


@pytest.mark.parametrize("n_lines", [5, 8, 19])
def test_a_segment_beside_its_edge_is_matched_without_the_test_and_removed_with_it(scene, n_lines):
    cam, model, seg = scene
    s = _shifted(seg[:n_lines], MOVED, 12.0)  # its true line undetected, a parallel one 12 px off
    off = associate(
        s, model, cam, Q_PRED, T_PRED, P_POSE, TrackParams(refine_iterations=0, snoop_nis=0)
    )
    on = associate(s, model, cam, Q_PRED, T_PRED, P_POSE, TrackParams(refine_iterations=0))
    assert MOVED in off.det_index.tolist()
    assert MOVED not in on.det_index.tolist()
    assert on.rejected["inconsistent"] == 1
    assert len(on) == len(off) - 1


def test_the_refined_pose_stays_on_the_truth(scene):
    cam, model, seg = scene
    s = _shifted(seg[:6], MOVED, 12.0)
    off = associate(s, model, cam, Q_PRED, T_PRED, P_POSE, TrackParams(snoop_nis=0))
    on = associate(s, model, cam, Q_PRED, T_PRED, P_POSE, TrackParams())
    a_off, a_on = _angle_deg(off.q_c_t_refined), _angle_deg(on.q_c_t_refined)
    assert a_on < 0.35
    assert a_off > 2.0 * a_on
    assert np.linalg.norm(on.t_c_refined - T_C) < 0.5 * np.linalg.norm(off.t_c_refined - T_C)


def test_clean_noisy_lines_keep_every_match(scene):
    cam, model, seg = scene
    rng = np.random.default_rng(11)
    for _ in range(5):
        s = seg + rng.normal(scale=0.5, size=seg.shape)
        on = associate(s, model, cam, Q_PRED, T_PRED, P_POSE, TrackParams())
        off = associate(s, model, cam, Q_PRED, T_PRED, P_POSE, TrackParams(snoop_nis=0))
        assert on.rejected["inconsistent"] == 0
        assert len(on) == len(off)


def _brute_jackknife(J, r, sd, P):
    """The jackknife by refitting without each match (the prior centred at the linearisation
    point)."""
    full = [_refit_without(J, r, sd, P, i, np.zeros(6))[1] for i in range(len(r))]
    d = np.array(full) - np.mean(full, axis=0)
    return (len(r) - 1) / len(r) * d.T @ d


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 12), st.integers(0, 2**31 - 1))
def test_jackknife_is_the_spread_of_the_refits(K, seed):
    _, J, r, sd, P = _drawn(K, seed)
    V = jackknife_covariance(J, r, sd, P)
    B = _brute_jackknife(J, r, sd, P)
    np.testing.assert_allclose(V, B, rtol=1e-6, atol=1e-12 * np.abs(B).max())


def test_jackknife_sees_a_pose_that_rests_on_one_line():
    """Many lines: the jackknife is of the order of the inverse information; one line that
    alone fixes a direction and disagrees with the prior: it is far larger along it."""
    rng = np.random.default_rng(5)
    J, sd, P = _system(rng, 30)
    x = np.linalg.cholesky(P) @ rng.normal(size=6)
    r = np.einsum("kai,i->ka", J, x) + sd[:, None] * rng.normal(size=(30, 2))
    info = np.linalg.inv(np.linalg.inv(P) + np.einsum("kai,kaj,k->ij", J, J, sd**-2.0))
    V = jackknife_covariance(J, r, sd, P)
    ratio = np.sqrt(np.diag(V) / np.diag(info))
    assert np.all((ratio > 0.3) & (ratio < 3.0))
    J2 = J.copy()
    J2[:, :, 2] = 0.0  # no line sees the third axis ...
    J2[0, :, 2] = 300.0  # ... but the first one
    r2 = r.copy()
    r2[0] += 5.0
    info2 = np.linalg.inv(np.linalg.inv(P) + np.einsum("kai,kaj,k->ij", J2, J2, sd**-2.0))
    V2 = jackknife_covariance(J2, r2, sd, P)
    assert V2[2, 2] > 10.0 * info2[2, 2]
    assert not jackknife_covariance(J[:2], r[:2], sd[:2], P).any()  # fewer than three: none


def test_a_fix_on_few_lines_gets_a_wider_jackknife(scene):
    """TrackResult.jackknife_covariance on Tango's lines (0.5 px noise): finite, symmetric,
    positive semi-definite, and wider with the 6 longest lines than with all 19."""
    from spacepose.vision.tracker import TrackResult

    cam, model, seg = scene
    rng = np.random.default_rng(2)
    s = seg + rng.normal(scale=0.5, size=seg.shape)
    sig = []
    for n in (6, len(seg)):
        a = associate(s[:n], model, cam, Q_PRED, T_PRED, P_POSE, TrackParams())
        res = TrackResult(a, a.q_c_t_refined, a.t_c_refined, P_POSE, 0.0, prior_cov=P_POSE)
        V = res.jackknife_covariance()
        assert np.all(np.isfinite(V)) and np.allclose(V, V.T)
        assert np.linalg.eigvalsh(V).min() > -1e-12 * np.abs(V).max()
        sig.append(np.sqrt(np.diag(V)))
    assert sig[0][2] > 2.0 * sig[1][2]  # the range
    empty = associate(s[:0], model, cam, Q_PRED, T_PRED, P_POSE, TrackParams())
    res0 = TrackResult(empty, Q_PRED, T_PRED, P_POSE, 0.0, prior_cov=P_POSE)
    assert not res0.jackknife_covariance().any()
