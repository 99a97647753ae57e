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
