"""SLAB's SPEED+ score (`vision.evaluate.speed_score`) against hand-computed values at and
around the thresholds (0.169 deg, 2.173e-3), and its q/-q invariance."""

import numpy as np
import pytest

from spacepose.vision.evaluate import (
    SPEED_ROTATION_THRESHOLD_DEG,
    SPEED_TRANSLATION_THRESHOLD,
    speed_score,
)


def _q_about_z(angle_deg):
    h = np.deg2rad(angle_deg) / 2.0
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


T_TRUE = np.array([0.0, 0.0, 10.0])
Q_TRUE = np.array([1.0, 0.0, 0.0, 0.0])


def test_thresholds_are_the_benchmarks():
    assert SPEED_ROTATION_THRESHOLD_DEG == 0.169
    assert SPEED_TRANSLATION_THRESHOLD == 2.173e-3


def test_exact_pose_scores_zero():
    assert speed_score(Q_TRUE, T_TRUE, Q_TRUE, T_TRUE) == (0.0, 0.0, 0.0)


def test_hand_computed_values_above_thresholds():
    # 1 deg about z, 5 cm along x at 10 m: e_q = 2 acos(cos(0.5 deg)) = 1 deg = 0.0174533 rad,
    # e_t = 0.05 / 10 = 0.005
    st, sq, s = speed_score(_q_about_z(1.0), T_TRUE + [0.05, 0, 0], Q_TRUE, T_TRUE)
    assert st == pytest.approx(0.005, abs=1e-12)
    assert sq == pytest.approx(0.017453292519943295, rel=1e-9)
    assert s == pytest.approx(0.022453292519943295, rel=1e-9)
    # 90 deg and a 1 m error at 5 m (t_true = [3, 0, 4])
    st, sq, s = speed_score(_q_about_z(90.0), [3.0, 1.0, 4.0], Q_TRUE, [3.0, 0.0, 4.0])
    assert (st, sq) == pytest.approx((0.2, np.pi / 2), rel=1e-9)


@pytest.mark.parametrize(
    "angle_deg, zeroed", [(0.168, True), (0.1689, True), (0.1691, False), (0.17, False)]
)
def test_rotation_threshold(angle_deg, zeroed):
    _, sq, s = speed_score(_q_about_z(angle_deg), T_TRUE, Q_TRUE, T_TRUE)
    expected = 0.0 if zeroed else np.deg2rad(angle_deg)
    assert sq == pytest.approx(expected, rel=1e-6, abs=1e-12)
    assert s == pytest.approx(expected, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize(
    "frac, zeroed", [(2.0e-3, True), (2.172e-3, True), (2.174e-3, False), (3.0e-3, False)]
)
def test_translation_threshold(frac, zeroed):
    t = T_TRUE + np.array([0.0, frac * 10.0, 0.0])
    st, sq, s = speed_score(Q_TRUE, t, Q_TRUE, T_TRUE)
    assert sq == 0.0
    assert st == pytest.approx(0.0 if zeroed else frac, rel=1e-9, abs=1e-15)


def test_terms_are_thresholded_independently():
    # rotation under its threshold, translation over it: only e_t counts (SLAB's code zeroes
    # each term separately, not the sum)
    st, sq, s = speed_score(_q_about_z(0.1), T_TRUE + [0.1, 0, 0], Q_TRUE, T_TRUE)
    assert sq == 0.0 and st == pytest.approx(0.01) and s == pytest.approx(0.01)
    st, sq, s = speed_score(_q_about_z(2.0), T_TRUE + [0.001, 0, 0], Q_TRUE, T_TRUE)
    assert st == 0.0 and sq == pytest.approx(np.deg2rad(2.0)) and s == pytest.approx(sq)


def test_sign_of_quaternion_and_no_threshold():
    q = _q_about_z(3.0)
    assert speed_score(-q, T_TRUE, Q_TRUE, T_TRUE) == pytest.approx(
        speed_score(q, T_TRUE, Q_TRUE, T_TRUE)
    )
    _, sq, _ = speed_score(_q_about_z(0.1), T_TRUE, Q_TRUE, T_TRUE, apply_threshold=False)
    assert sq == pytest.approx(np.deg2rad(0.1), rel=1e-6)
