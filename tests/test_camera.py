"""Camera projection round trips, distortion against OpenCV, presets and file errors."""

import json

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spacepose.camera import Camera, camera_presets, load_camera
from spacepose.errors import ConfigError, InputError


def test_prisma_preset_matches_paper():
    cam = load_camera("prisma")
    assert (cam.width, cam.height) == (752, 580)
    np.testing.assert_allclose(cam.fx, 20.187e-3 / 8.6e-6)
    np.testing.assert_allclose(cam.fy, 20.187e-3 / 8.3e-6)
    np.testing.assert_allclose(cam.K[:2, 2], [376, 290])
    assert set(camera_presets()) >= {"prisma", "speedplus"}


@pytest.mark.parametrize("name", ["prisma", "speedplus"])
def test_projection_matches_opencv(name):
    cam = load_camera(name)
    rng = np.random.default_rng(0)
    p = np.column_stack(
        [rng.uniform(-1, 1, 50), rng.uniform(-0.7, 0.7, 50), rng.uniform(4, 12, 50)]
    )
    ref = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist)[0].reshape(-1, 2)
    np.testing.assert_allclose(cam.project(p), ref, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.15, 0.15), st.floats(-0.1, 0.1), st.floats(2, 40))
def test_backproject_round_trip_with_distortion(x, y, z):
    cam = load_camera("speedplus")
    p = np.array([[x * z, y * z, z]])
    ray = cam.backproject(cam.project(p))
    np.testing.assert_allclose(ray[0], p[0] / np.linalg.norm(p[0]), atol=1e-9)


def test_project_ideal_is_the_cameras_pinhole():
    """camera.project_ideal (the vision hot loops' projection; K or a Camera) equals
    Camera.project without distortion, batched over leading axes."""
    from spacepose.camera import project_ideal, projection_jacobian

    cam = load_camera("prisma")
    p = np.array([[0.4, -0.3, 5.0], [-0.6, 0.5, 6.0], [0.0, 0.1, 9.0]])
    np.testing.assert_allclose(project_ideal(cam, p), cam.project(p), atol=1e-9)
    np.testing.assert_allclose(project_ideal(cam.K, p[None])[0], cam.project(p), atol=1e-9)
    assert projection_jacobian(cam, p[None]).shape == (1, 3, 2, 3)


def test_undistort_pixels_is_ideal_pinhole():
    cam = load_camera("speedplus")
    p = np.array([[0.4, -0.3, 5.0], [-0.6, 0.5, 6.0]])
    ideal = Camera(K=cam.K, width=cam.width, height=cam.height).project(p)
    np.testing.assert_allclose(cam.undistort_pixels(cam.project(p)), ideal, atol=1e-6)


def test_json_round_trip(tmp_path):
    cam = load_camera("speedplus")
    f = tmp_path / "cam.json"
    cam.save(f)
    cam2 = load_camera(f)
    np.testing.assert_allclose(cam2.K, cam.K)
    np.testing.assert_allclose(cam2.dist, cam.dist)
    assert (cam2.width, cam2.height) == (cam.width, cam.height)


def test_from_focal_length_and_scaled():
    cam = Camera.from_focal_length(0.02, 1e-5, 640, 480)
    assert cam.fx == pytest.approx(2000)
    half = cam.scaled(0.5)
    p = np.array([[0.1, 0.2, 3.0]])
    np.testing.assert_allclose((cam.project(p) + 0.5) * 0.5 - 0.5, half.project(p), atol=1e-9)


def test_bad_camera_inputs(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"width": 100, "K": np.eye(3).tolist()}))
    with pytest.raises(ConfigError, match="height"):
        load_camera(f)
    f.write_text(json.dumps({"width": 100, "height": 100}))
    with pytest.raises(ConfigError, match="'K'"):
        load_camera(f)
    f.write_text("{not json")
    with pytest.raises(ConfigError, match="JSON"):
        load_camera(f)
    with pytest.raises(ConfigError, match="unknown camera"):
        load_camera("hubble")
    with pytest.raises(ConfigError, match="not found"):
        load_camera(tmp_path / "missing.json")
    cam = load_camera("prisma")
    with pytest.raises(InputError, match="behind"):
        cam.project(np.array([[0.0, 0.0, -1.0]]))
    with pytest.raises(InputError):
        Camera(K=np.full((3, 3), np.nan), width=10, height=10)
