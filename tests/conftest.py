"""Shared fixtures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from spacepose.rotations import quat_from_dcm

TANGO_Q = quat_from_dcm(cv2.Rodrigues(np.array([0.9, -0.5, 0.3]))[0])
TANGO_T = np.array([0.15, -0.1, 8.0])
TANGO_SUN = np.array([0.3, -0.4, -0.85])


@pytest.fixture(scope="session")
def tango_frame():
    """The Tango at 8 m (PRISMA camera, lit from the camera's side), rendered once:
    (camera, wireframe, image); pose TANGO_Q, TANGO_T, Sun TANGO_SUN (camera axes)."""
    from spacepose.camera import load_camera
    from spacepose.models import load_mesh, load_wireframe
    from spacepose.render import render

    cam = load_camera("prisma")
    img = render(load_mesh("tango"), cam, TANGO_Q, TANGO_T, TANGO_SUN, rng=3).image
    return cam, load_wireframe("tango"), img
