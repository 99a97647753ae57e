"""The lines' persistent offset in the image-loop update (ImageLoopParams.line_offset_*): its
white-equivalent level against a simulated Gauss-Markov offset."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spacepose.errors import InputError
from spacepose.navigation.image_loop_params import ImageLoopParams


def _gauss_markov(sigma, phi, n, runs, rng):
    x = np.empty((runs, n))
    x[:, 0] = sigma * rng.standard_normal(runs)
    w = sigma * math.sqrt(1.0 - phi * phi)
    for k in range(1, n):
        x[:, k] = phi * x[:, k - 1] + w * rng.standard_normal(runs)
    return x


@pytest.mark.parametrize("interval_s", [0.5, 1.0, 5.0])
def test_white_equivalent_gives_the_variance_of_the_mean_of_correlated_offsets(interval_s):
    """N frames of a first-order Gauss-Markov offset average to the variance that N independent
    errors at the white-equivalent sigma give: what a filter infers from many frames (the
    range rate after an acquisition) is then not over-confident."""
    p = ImageLoopParams(line_offset_sigma_px=0.35, line_offset_tau_s=10.0)
    phi = math.exp(-interval_s / p.line_offset_tau_s)
    n = int(40 * p.line_offset_tau_s / interval_s)  # N >> tau / interval
    x = _gauss_markov(p.line_offset_sigma_px, phi, n, 4000, np.random.default_rng(7))
    var_mean = float(np.var(x.mean(axis=1)))
    white = p.line_offset_white_px(interval_s)
    # 4000 runs: the sample variance is good to ~2.2 % (1-sigma); the 1/N tail of the exact
    # variance of the mean adds < 2.5 % at N = 40 tau / interval
    assert white**2 / n == pytest.approx(var_mean, rel=0.1)
    assert white > p.line_offset_sigma_px  # correlated offsets weigh more than white ones


@settings(max_examples=50, deadline=None)
@given(
    st.floats(0.0, 2.0, allow_nan=False),
    st.floats(0.5, 100.0, allow_nan=False),
    st.floats(0.05, 50.0, allow_nan=False),
    st.floats(0.1, 3.0, allow_nan=False),
)
def test_filter_sigma_adds_the_offset_in_quadrature(sig_b, tau, dt, sig_w):
    p = ImageLoopParams(line_offset_sigma_px=sig_b, line_offset_tau_s=tau)
    s = p.filter_line_sigma_px(sig_w, dt)
    assert s == pytest.approx(math.hypot(sig_w, p.line_offset_white_px(dt)), rel=1e-12)
    assert s >= sig_w
    # sparser updates decorrelate the offset: the added noise shrinks toward sigma_b
    assert p.line_offset_white_px(2 * dt) <= p.line_offset_white_px(dt) + 1e-12
    assert p.line_offset_white_px(1e6 * tau) == pytest.approx(sig_b, abs=1e-9)


def test_an_explicit_filter_sigma_wins_and_zero_is_off():
    assert ImageLoopParams(filter_sigma_px=1.2).filter_line_sigma_px(1.0, 1.0) == 1.2
    assert ImageLoopParams(line_offset_sigma_px=0.0).filter_line_sigma_px(1.0, 1.0) == 1.0
    with pytest.raises(InputError, match="line_offset"):
        ImageLoopParams(line_offset_sigma_px=-0.1)
    with pytest.raises(InputError, match="line_offset"):
        ImageLoopParams(line_offset_tau_s=0.0)


def test_nis_at_another_sigma_is_the_filters_innovation_test():
    """`Association.nis_at(s)`: the lines' NIS at end-point noise s (the filter's line noise)
    against the distances of the detected end-points to each match's own model line projected
    here, with and without a pose covariance; at the association's own sigma it is its `nis`."""
    from spacepose.camera import load_camera
    from spacepose.models import load_wireframe
    from spacepose.rotations import dcm_from_quat
    from spacepose.vision.tracking import TrackParams, associate, model_lines
    from test_images_loop import Q_C_T, T_C

    cam, model = load_camera("prisma"), load_wireframe("tango")
    R = dcm_from_quat(Q_C_T)
    p = TrackParams(refine_iterations=0, thin_edges="axis")
    ml = model_lines(model, cam, R, T_C)
    thick = np.asarray(model.edge_radius)[ml.edge_index] == 0
    d = ml.uv2 - ml.uv1
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
    off1, off2 = np.random.default_rng(3).uniform(-1.5, 1.5, (2, len(ml)))
    a, b = ml.uv1 + off1[:, None] * n, ml.uv2 + off2[:, None] * n
    seg = np.hstack([a + 0.1 * (b - a), b - 0.1 * (b - a)])[thick]
    for P in (None, np.diag([1e-6] * 3 + [1e-5] * 3)):
        A = associate(seg, model, cam, Q_C_T, T_C, P, p)
        assert len(A) >= 0.8 * len(seg)
        np.testing.assert_allclose(A.nis_at(p.sigma_px), A.nis, rtol=1e-12)
        u1 = cam.project(A.model_p1_t @ R.T + T_C)
        u2 = cam.project(A.model_p2_t @ R.T + T_C)
        dd = (u2 - u1) / np.linalg.norm(u2 - u1, axis=1)[:, None]
        nn = np.column_stack([-dd[:, 1], dd[:, 0]])
        e1, e2 = np.sum((A.uv1 - u1) * nn, axis=1), np.sum((A.uv2 - u1) * nn, axis=1)
        assert np.abs(e1).max() > 0.5  # the offsets are there
        s1, s2 = A.pred_sigma1_px, A.pred_sigma2_px
        for s in (0.5, 1.86):
            want = 0.5 * (e1**2 / (s**2 + s1**2) + e2**2 / (s**2 + s2**2))
            np.testing.assert_allclose(A.nis_at(s), want, rtol=1e-6, atol=1e-9)
        if P is None:
            assert np.all(s1 == 0) and np.all(s2 == 0)
        else:
            assert np.all(s1 > 0) and np.all(s2 > 0)
            assert np.all(A.nis_at(1.86) < A.nis)


def test_the_nis_test_weighs_one_frames_line_noise():
    """The navigator's time-averaged NIS test takes each line at one frame's end-point noise,
    hypot(TrackParams.sigma_px, line_offset_sigma_px): the variance of a single innovation. Not
    the update's white-equivalent level (1.86 px at 1 Hz with the offset model on), which holds
    for the mean of many frames: at that level the test let a wrong initiation (both
    hypotheses ~130 deg off, lines at 2-5 px RMS) track 11 s longer on fresh seeds."""
    from types import SimpleNamespace

    from spacepose.navigation.image_nav import ImageNavigator
    from spacepose.vision.tracking import Association

    d1, d2 = np.array([1.0, -2.0, 0.5]), np.array([0.5, 1.5, -1.0])
    sg = np.array([0.3, 0.4, 0.2])
    z = np.zeros(3)
    a = Association(
        np.arange(3), np.arange(3), np.zeros(3, int), np.zeros((3, 2)), np.zeros((3, 2)),
        np.zeros((3, 3)), np.zeros((3, 3)), z, z, z, 3, 3, extra_px=z,
        d1_px=d1, d2_px=d2, pred_sigma1_px=sg, pred_sigma2_px=sg,
    )  # fmt: skip
    for off, s in ((0.0, 1.0), (0.35, math.hypot(1.0, 0.35))):
        p = ImageLoopParams(line_offset_sigma_px=off)
        nav = SimpleNamespace(p=p, tp=p.tracker, interval_s=1.0)
        n, _, total, dof = ImageNavigator._nis_epoch(nav, a)
        want = np.sum(d1**2 / (s**2 + sg**2) + d2**2 / (s**2 + sg**2))
        assert (n, dof) == (3, 6)
        assert total == pytest.approx(want, rel=1e-12)
        # the update weighs the same lines at the white-equivalent level: much more noise
        assert p.filter_line_sigma_px(1.0, 1.0) >= s
        if off:
            assert p.filter_line_sigma_px(1.0, 1.0) == pytest.approx(1.86, abs=0.01)
