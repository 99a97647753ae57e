"""The silhouette scan (`vision.silhouette_scan`): the target's mask against a dark sky, the
border test, and view-sphere poses from the mask's shape, area and centroid."""

from __future__ import annotations

import cv2
import numpy as np

from conftest import TANGO_Q, TANGO_T
from spacepose.camera import project_ideal
from spacepose.rotations import dcm_from_quat, rot_exp
from spacepose.vision.silhouette_scan import border_dark, silhouette_poses, target_mask
from spacepose.vision.view_scan import view_sphere_rotations


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def _filled(model, K, R, t, shape=(580, 752), dn=40):
    """The model's faces filled at pose (R, t) over a noisy dark sky (sigma 2 DN)."""
    img = np.random.default_rng(0).normal(10, 2, shape).clip(0, 255)
    uv = project_ideal(K, np.asarray(model.vertices) @ R.T + t)
    mask = np.zeros(shape, np.uint8)
    for f in model.faces:
        cv2.fillPoly(mask, [np.rint(uv[list(f)] * 4).astype(np.int32)], 1, shift=2)
    return (img + dn * mask).clip(0, 255).astype(np.uint8), mask


def test_target_mask_is_the_target_on_a_render(tango_frame):
    cam, model, img = tango_frame
    sm = target_mask(img)
    assert sm is not None
    R, t = dcm_from_quat(TANGO_Q), np.asarray(TANGO_T, float)
    _, truth = _filled(model, cam.K, R, t)
    inter = float((sm.mask.astype(bool) & truth.astype(bool)).sum())
    union = float((sm.mask.astype(bool) | truth.astype(bool)).sum())
    assert inter / union > 0.7  # the rendered target, shadowed faces included
    assert border_dark(img)


def test_no_target_and_bright_border():
    sky = np.random.default_rng(1).normal(8, 1.5, (580, 752)).clip(0, 255).astype(np.uint8)
    assert target_mask(sky) is None
    assert border_dark(sky)
    earth = sky.copy()
    earth[:, :400] = np.linspace(60, 200, 400).astype(np.uint8)[None, :]  # a lit limb
    earth[:, :400] = earth[:, :400] + np.random.default_rng(2).integers(0, 40, (580, 400))
    assert not border_dark(earth)


def test_silhouette_poses_find_the_view_its_depth_and_place(tango_frame):
    cam, model, _ = tango_frame
    centroid = np.asarray(model.vertices, float).mean(axis=0)
    rots = view_sphere_rotations(160, 18)
    rng = np.random.default_rng(4)
    hits = 0
    for _ in range(6):
        R = rot_exp(rng.normal(size=3))
        t = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), rng.uniform(6, 20)])
        img, _ = _filled(model, cam.K, R, t)
        sm = target_mask(img)
        poses = silhouette_poses(sm, cam.K, model, rots, centroid, 6)
        assert len(poses) == 6 and all(0 <= p[2] <= 1 for p in poses)
        assert poses[0][2] >= poses[-1][2]  # best first
        c_true = R @ centroid + t
        best = min(poses, key=lambda p: _angle_deg(p[0], R))
        if _angle_deg(best[0], R) < 20:
            hits += 1
            c = best[0] @ centroid + best[1]
            assert abs(c[2] - c_true[2]) < 0.15 * c_true[2]  # depth from the area
            uv, uv_true = project_ideal(cam.K, c[None])[0], project_ideal(cam.K, c_true[None])[0]
            assert np.linalg.norm(uv - uv_true) < 0.15 * np.sqrt(sm.area)  # place
    # a silhouette does not tell a pose from its mirror flips: most views, not all
    assert hits >= 4


def test_the_fallback_takes_silhouette_poses_against_a_dark_sky_only(tango_frame, monkeypatch):
    """With n_silhouette_refine > 0 the view-sphere fallback (forced here) asks the silhouette
    scan for poses when the border is dark, not over a bright one, and not when it is off."""
    import spacepose.vision.view_scan as view_scan
    from spacepose.errors import NoPoseFound
    from spacepose.vision import initialize_pose
    from spacepose.vision.init_params import InitParams

    cam, model, img = tango_frame
    calls = []
    real = view_scan.silhouette_poses

    def spy(*a, **k):
        out = real(*a, **k)
        calls.append(len(out))
        return out

    monkeypatch.setattr(view_scan, "silhouette_poses", spy)
    forced = dict(view_fallback_below=1.1)  # the fallback runs whatever the groups found
    est = initialize_pose(img, cam, model, InitParams(n_silhouette_refine=4, **forced))
    assert calls == [4]
    R = dcm_from_quat(TANGO_Q)
    assert _angle_deg(est.R_c_t, R) < 3.0  # still the right answer
    calls.clear()
    initialize_pose(img, cam, model, InitParams(n_silhouette_refine=0, **forced))
    assert calls == []
    bright = img.copy()
    bright[:, :60] = 180  # a bright band on the left border: not a dark sky
    try:
        initialize_pose(bright, cam, model, InitParams(n_silhouette_refine=4, **forced))
    except NoPoseFound:
        pass
    assert calls == []


def test_bad_images_are_named():
    import pytest

    from spacepose.errors import InputError

    for bad in (np.zeros((5, 5), np.uint8), np.zeros((100, 100, 3), np.uint8)):
        with pytest.raises(InputError, match="grayscale image"):
            border_dark(bad)
        with pytest.raises(InputError, match="grayscale image"):
            target_mask(bad)
