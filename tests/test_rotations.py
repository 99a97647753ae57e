"""Quaternion / DCM / MRP / Euler-error identities; scipy's Rotation is the independent truth."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spacepose import rotations as rot
from spacepose.errors import InputError

quats = (
    st.lists(st.floats(-1, 1), min_size=4, max_size=4)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: np.asarray(v) / np.linalg.norm(v))
)
small_vecs = st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3).map(np.asarray)


def scipy_R(q):
    return Rotation.from_quat(q, scalar_first=True).as_matrix()


@given(quats)
def test_dcm_matches_scipy_and_round_trips(q):
    R = rot.dcm_from_quat(q)
    np.testing.assert_allclose(R, scipy_R(q), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    q2 = rot.quat_from_dcm(R)
    assert abs(abs(q2 @ q) - 1.0) < 1e-10


@given(quats, quats)
def test_hamilton_product_composes_rotations(p, q):
    np.testing.assert_allclose(
        rot.dcm_from_quat(rot.quat_multiply(p, q)),
        rot.dcm_from_quat(p) @ rot.dcm_from_quat(q),
        atol=1e-12,
    )
    np.testing.assert_allclose(rot.quat_multiply(q, rot.quat_conj(q)), [1, 0, 0, 0], atol=1e-12)


def test_hamilton_ijk():
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_allclose(rot.quat_multiply(i, j), k)


@given(quats)
def test_rotvec_round_trip_and_scipy(q):
    phi = rot.rotvec_from_quat(q)
    np.testing.assert_allclose(rot.dcm_from_quat(rot.quat_from_rotvec(phi)), scipy_R(q), atol=1e-10)
    ref = Rotation.from_quat(q, scalar_first=True).as_rotvec()
    assert np.allclose(phi, ref, atol=1e-8) or np.isclose(np.linalg.norm(phi), np.pi, atol=1e-6)


rotvecs = st.tuples(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
    st.sampled_from([0.0, 1e-12, 1e-7, 1e-3, 0.5, 2.0, np.pi - 1e-7, np.pi]) | st.floats(0, np.pi),
).map(lambda va: np.asarray(va[0]) / np.linalg.norm(va[0]) * va[1])


@given(rotvecs)
def test_exp_and_log_maps_match_scipy_near_zero_and_pi(w):
    R = rot.rot_exp(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    back = rot.rot_log(R)
    np.testing.assert_allclose(rot.rot_exp(back), R, atol=1e-12)
    if np.linalg.norm(w) < np.pi - 1e-6:  # unique below pi (at pi, w and -w are one rotation)
        np.testing.assert_allclose(back, w, atol=1e-12)


def test_exp_and_log_maps_are_vectorised():
    w = np.random.default_rng(3).normal(size=(4, 5, 3))
    R = rot.rot_exp(w)
    assert R.shape == (4, 5, 3, 3) and rot.rot_log(R).shape == (4, 5, 3)
    np.testing.assert_allclose(R[2, 3], rot.rot_exp(w[2, 3]), atol=0)
    wn = (
        w
        / np.linalg.norm(w, axis=-1, keepdims=True)
        * np.mod(np.linalg.norm(w, axis=-1), 3)[..., None]
    )
    np.testing.assert_allclose(rot.rot_log(rot.rot_exp(wn)), wn, atol=1e-12)


@given(quats)
def test_mrp_round_trip(q):
    a = rot.mrp_from_quat(q)
    assert np.linalg.norm(a) <= 4.0 + 1e-12
    q2 = rot.quat_from_mrp(a)
    assert abs(abs(q2 @ q) - 1.0) < 1e-10


@given(small_vecs)
def test_mrp_is_rotation_vector_to_first_order(phi):
    a = rot.mrp_from_quat(rot.quat_from_rotvec(phi))
    # a = 4 tan(theta/4) axis  ->  |a - phi| = O(theta^3)
    assert np.linalg.norm(a - phi) <= 0.03 * np.linalg.norm(phi) ** 3 + 1e-12
    np.testing.assert_allclose(np.linalg.norm(a), 4 * np.tan(np.linalg.norm(phi) / 4), atol=1e-12)


@given(st.lists(st.floats(-1.2, 1.2), min_size=3, max_size=3))
def test_euler_error_matches_scipy_extrinsic_xyz(angles):
    R = Rotation.from_euler("xyz", angles).as_matrix()
    np.testing.assert_allclose(rot.euler_xyz_from_dcm(R), angles, atol=1e-9)


def test_attitude_error_is_about_camera_axes():
    rng = np.random.default_rng(3)
    q_true = rot.random_quaternion(rng)
    err = np.deg2rad([0.5, -1.0, 7.0])
    # R_est = R3(g) R2(b) R1(a) R_true: rotations about the camera axes C1..C3
    q_diff = Rotation.from_euler("xyz", err).as_quat(scalar_first=True)
    q_est = rot.quat_multiply(q_diff, q_true)
    np.testing.assert_allclose(rot.attitude_error_euler(q_est, q_true), err, atol=1e-12)
    # and for small errors the angles are the rotation vector in camera axes
    small = np.deg2rad([0.2, -0.1, 0.3])
    q_est = rot.quat_multiply(rot.quat_from_rotvec(small), q_true)
    # second-order difference: |E_R - phi| <= |phi|^2
    err2 = rot.attitude_error_euler(q_est, q_true) - small
    assert np.linalg.norm(err2) <= np.linalg.norm(small) ** 2
    batch = rot.attitude_error_euler(np.stack([q_est, q_true]), np.stack([q_true, q_true]))
    np.testing.assert_allclose(batch[1], 0, atol=1e-12)


def test_quat_integrate_constant_rate():
    w = np.deg2rad([3.0, 0.0, 0.0])
    q = rot.quat_integrate([1, 0, 0, 0], w, 30.0)
    np.testing.assert_allclose(rot.rotation_angle(q), np.deg2rad(90.0), atol=1e-12)


@settings(max_examples=20)
@given(quats)
def test_batch_shapes(q):
    qs = np.stack([q, -q, q])
    assert rot.dcm_from_quat(qs).shape == (3, 3, 3)
    assert rot.quat_from_dcm(rot.dcm_from_quat(qs)).shape == (3, 4)


def test_bad_input():
    with pytest.raises(InputError, match="zero norm"):
        rot.quat_normalize([0, 0, 0, 0])
    with pytest.raises(InputError, match="non-finite"):
        rot.quat_normalize([np.nan, 0, 0, 1])
    with pytest.raises(InputError, match="shape"):
        rot.quat_normalize([1, 0, 0])
    with pytest.raises(InputError, match="unit norm"):
        rot.check_unit_quaternion([2, 0, 0, 0])
    with pytest.raises(InputError):
        rot.quat_from_dcm(np.full((3, 3), np.inf))
