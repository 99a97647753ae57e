"""Silhouette consistency (`vision.silhouette`) and its use in pose initialization: a pose whose
projected target leaves the image's bright pixels unexplained is dropped."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import TANGO_Q, TANGO_SUN, TANGO_T
from spacepose.camera import load_camera
from spacepose.errors import InputError, NoPoseFound
from spacepose.models import load_mesh, load_wireframe
from spacepose.render import render
from spacepose.rotations import dcm_from_quat, quat_from_dcm
from spacepose.vision import initialize_pose, pose_init
from spacepose.vision.pose_init import InitParams, PoseCandidate, _silhouette_consistent
from spacepose.vision.silhouette import (
    BrightRegion,
    bright_region,
    major_components,
    silhouette_mask,
    unexplained_bright,
)
from spacepose.vision.tracker import TrackerParams

Q, T = TANGO_Q, TANGO_T


@pytest.fixture(scope="module")
def scene(tango_frame):
    return tango_frame


def test_silhouette_mask_covers_the_rendered_target(scene):
    """The projected faces (and thin parts) cover the rendered target's pixels: the true pose
    leaves almost no bright pixel unexplained; the mask is not the whole frame."""
    cam, model, img = scene
    region = bright_region(img)
    assert region.count > 50
    R = dcm_from_quat(Q)
    u = unexplained_bright(region, model, cam, R, T)
    assert u < 0.03, u
    sil = silhouette_mask(model, cam, R, T, region.mask.shape, region.factor)
    assert 0 < sil.sum() < 0.5 * sil.size
    # undilated, at full resolution: the mask holds the rendered bright pixels too
    full = silhouette_mask(model, cam, R, T, img.shape, 1)
    bright = img > 30
    assert np.count_nonzero(bright & (full == 0)) < 0.05 * np.count_nonzero(bright)


@pytest.mark.parametrize(
    "how, expect_min",
    [("farther", 0.3), ("shifted", 0.5)],
)
def test_wrong_poses_leave_bright_pixels_unexplained(scene, how, expect_min):
    """A pose at 1.6x the range (a smaller silhouette inside the target) or shifted by the
    target's size leaves much of the lit target outside its silhouette."""
    cam, model, img = scene
    region = bright_region(img)
    R = dcm_from_quat(Q)
    t = T * 1.6 if how == "farther" else T + np.array([1.5, 0.0, 0.0])
    assert unexplained_bright(region, model, cam, R, t) > expect_min


def test_edge_cases():
    cam = load_camera("prisma")
    model = load_wireframe("tango")
    blank = np.zeros((580, 752), np.uint8)
    region = bright_region(blank)
    assert region.count == 0
    assert unexplained_bright(region, model, cam, np.eye(3), np.array([0, 0, 8.0])) == 0.0
    half = np.zeros((580, 752), np.uint8)
    half[:, 376:] = 200
    lit = bright_region(half)
    assert lit.count > 0
    # a pose with the target behind the camera explains nothing
    assert unexplained_bright(lit, model, cam, np.eye(3), np.array([0, 0, -8.0])) == 1.0
    assert silhouette_mask(model, cam, np.eye(3), np.array([0, 0, -8.0]), (10, 10), 4) is None


def test_major_components_drop_small_separate_blobs():
    """A target-sized blob and its 8-connected appendix stay; blobs under 5 % of the largest
    (faint clouds, stars) go; an empty region is returned as it is."""
    m = np.zeros((60, 80), bool)
    m[10:40, 10:40] = True  # the target: 900 px
    m[40, 40] = True  # touches it diagonally: the same component
    m[5:8, 60:63] = True  # 9 px, 1 % of the target
    m[45:55, 60:70] = True  # 100 px, 11 %
    out = major_components(BrightRegion(m, 4, int(m.sum())))
    assert out.factor == 4 and out.count == 900 + 1 + 100
    assert out.mask[40, 40] and not out.mask[6, 61] and out.mask[50, 65]
    empty = BrightRegion(np.zeros((5, 5), bool), 4, 0)
    assert major_components(empty) is empty


def _cand(R, t, score):
    return PoseCandidate(
        q_c_t=quat_from_dcm(R), t_c=np.asarray(t, float), reprojection_error_px=1.0,
        inlier_fraction=0.5, coverage=0.5, score=score, kind="test",
    )  # fmt: skip


def test_inconsistent_candidates_may_not_win(scene):
    """With space behind the target, a candidate whose silhouette leaves the lit target outside
    it is flagged and put last (it stays as a rival); the true pose and a close one keep their
    order; on the Earth-like bright background the true pose leaves much unexplained too,
    which is why the test is only made when the background is known to be dark."""
    cam, model, img = scene
    region = bright_region(img)
    R = dcm_from_quat(Q)
    wrong = _cand(R, T + np.array([1.5, 0.0, 0.0]), 0.9)
    true = _cand(R, T, 0.6)
    near = _cand(R, T + np.array([0.02, 0.0, 0.0]), 0.5)
    params = InitParams(dark_background=True)
    out = _silhouette_consistent(model, cam, region, [wrong, true, near], params, 1.0)
    assert [c.score for c in out] == [0.6, 0.5, 0.9]
    assert [c.silhouette_ok for c in out] == [True, True, False]
    assert all(np.isfinite(c.unexplained_bright) for c in out)
    earth = img.copy()
    earth[:, :200] = 180
    assert unexplained_bright(bright_region(earth), model, cam, R, T) > 0.5


def test_initialize_pose_refuses_or_replaces_an_inconsistent_winner(scene, monkeypatch):
    """End to end: a wrong candidate (shifted by the target's size) forced to the top of the
    verified pool loses to the true pose when the background is known to be dark; when it is
    not, the dark border band vetoes it (first still, but refused: a veto, not a ranking), and
    without that veto it wins; alone in the pool, it is refused with the reason."""
    cam, model, img = scene
    orig = pose_init._verify_candidates
    mode = {"alone": False}

    def rigged(model_, camera, imd, ev, cands, feats, params, done=()):
        out = orig(model_, camera, imd, ev, cands, feats, params, done)
        if not out:
            return out
        fake = pose_init.replace(out[0], t_c=out[0].t_c + [1.5, 0, 0], score=out[0].score + 0.2)
        return [fake] if mode["alone"] else [fake, *out]

    monkeypatch.setattr(pose_init, "_verify_candidates", rigged)
    dark = InitParams(n_view_refine=0, dark_background=True)
    sr = pose_init._search(img, cam, model, dark)
    assert np.linalg.norm(sr.candidates[0].t_c - T) < 0.3
    assert not sr.candidates[-1].silhouette_ok
    veto = pose_init._search(img, cam, model, InitParams(n_view_refine=0))
    assert np.linalg.norm(veto.candidates[0].t_c - T) > 1.0
    assert not veto.candidates[0].silhouette_ok and veto.candidates[1].silhouette_ok
    assert np.isfinite(veto.candidates[0].unexplained_bright)
    with pytest.raises(NoPoseFound, match="silhouette agrees"):
        pose_init.initialize_pose(img, cam, model, InitParams(n_view_refine=0))
    off = InitParams(n_view_refine=0, border_dark_veto=False)
    assert np.linalg.norm(pose_init._search(img, cam, model, off).candidates[0].t_c - T) > 1.0
    assert np.linalg.norm(pose_init.initialize_pose(img, cam, model, off).t_c - T) > 1.0
    earth = img.copy()  # a bright border band (the Earth's): no veto is made
    earth[:, :60] = 150
    first = pose_init._search(earth, cam, model, InitParams(n_view_refine=0)).candidates[0]
    assert np.isnan(first.unexplained_bright) and first.silhouette_ok
    mode["alone"] = True
    with pytest.raises(NoPoseFound, match="silhouette"):
        pose_init.initialize_pose(img, cam, model, dark)


def test_sunlit_faces_must_look_bright(scene):
    """With the Sun direction known, the true pose shows its sunlit faces bright; the same pose
    on an image where those faces are in shadow is found out. Solar-cell faces (dark
    material) are not tested."""
    from spacepose.vision.silhouette import dark_where_lit, lit_face_mask

    cam, model, img = scene
    sun = TANGO_SUN
    region = bright_region(img)
    R = dcm_from_quat(Q)
    assert dark_where_lit(region, model, cam, R, T, sun) < 0.1
    lit = lit_face_mask(model, cam, R, T, sun, img.shape, 1)
    assert 0 < lit.sum() < 0.3 * lit.size
    # the same pose on an image where those faces are black (in shadow): found out
    shadowed = img.copy()
    shadowed[lit] = 0
    assert dark_where_lit(bright_region(shadowed), model, cam, R, T, sun) > 0.9
    # behind the camera: no answer can be checked, count it as failing
    assert dark_where_lit(region, model, cam, R, -T, sun) == 1.0
    panel = [k for k, m in enumerate(model.face_materials) if m == "panel"]
    assert panel  # the Tango's solar panel face is of the dark material


def test_sun_direction_is_validated():
    with pytest.raises(Exception, match="sun_c"):
        InitParams(sun_c=(0.0, 0.0, 0.0))
    with pytest.raises(Exception, match="sun_c"):
        InitParams(sun_c=(1.0, float("nan"), 0.0))
    assert InitParams(sun_c=(0.0, 0.0, -1.0)).sun_c == (0.0, 0.0, -1.0)


# nutating_spin at 1 s: the Sun 78 deg off the boresight lights one square face; the rest of
# the target is 4-6 DN above the black sky
_Q_BACKLIT = np.array([0.58699787720763, -0.28291660591727, 0.50749197879868, 0.56377617695766])
_T_BACKLIT = np.array([-0.17316442691799777, -0.09918805034488329, 5.859427024873211])
_SUN_BACKLIT = np.array([0.978927183660035, -0.1946036934854238, -0.06189484286484398])


def test_the_dark_end_stretch_finds_a_back_lit_target():
    """With space behind the target known, an image that gets no answer is tried again with its
    dark end stretched (InitParams.dark_stretch_dn): the shadowed faces' outline then fixes the
    pose that the one lit face leaves ambiguous."""
    from spacepose.vision.image_io import stretch_dark

    cam, model = load_camera("prisma"), load_wireframe("tango")
    img = render(load_mesh("tango"), cam, _Q_BACKLIT, _T_BACKLIT, _SUN_BACKLIT, rng=3).image
    params = replace(TrackerParams().init, dark_background=True)  # the loop's: stretch on
    assert InitParams().dark_stretch_dn == 0.0 and params.dark_stretch_dn > 0
    with pytest.raises(NoPoseFound):
        initialize_pose(img, cam, model, replace(params, dark_stretch_dn=0.0))
    est = initialize_pose(img, cam, model, params)
    R_true = dcm_from_quat(_Q_BACKLIT)
    err = np.degrees(np.arccos(np.clip((np.trace(est.R_c_t @ R_true.T) - 1) / 2, -1, 1)))
    assert err < 3.0 and np.linalg.norm(est.t_c - _T_BACKLIT) < 0.03 * 5.86
    # the map: the sky stays black, the shadowed body's contrast to it grows ~10x, the lit
    # face stays the brightest
    s = stretch_dark(img, 8.0)
    sky = float(np.median(img))
    body, space = (img > sky + 3) & (img < sky + 8), img <= sky
    raw = np.median(img[body]) - np.median(img[space])
    assert np.median(s[space]) < 5 and np.median(s[body]) - np.median(s[space]) > 5 * raw
    assert s.max() >= 200 and s.dtype == np.uint8
    with pytest.raises(InputError, match="dark_stretch_dn"):
        InitParams(dark_stretch_dn=-1.0)
    # an unknown background: no second try (the median need not be the sky)
    with pytest.raises(NoPoseFound) as exc:
        initialize_pose(img, cam, model, replace(params, dark_background=False))
    assert "stretched" not in str(exc.value)
