"""Symmetric and partial-mirror (Necker) alternatives of pose initialization
(`vision.groups.symmetric_pose`, `ModelFeatures.partial_mirrors`, `InitParams.mirror_partners`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spacepose.camera import load_camera, project_ideal
from spacepose.errors import AmbiguousPose, InputError, NoPoseFound
from spacepose.models import load_mesh, load_wireframe
from spacepose.render import RenderSettings, render
from spacepose.render.realism import Realism, realistic_image
from spacepose.rotations import dcm_from_quat, quat_from_rotvec
from spacepose.vision import initialize_pose
from spacepose.vision.groups import model_features, symmetric_pose
from spacepose.vision.init_params import InitParams

MIRRORS = [np.diag(d) for d in ([-1.0, 1, 1], [1, -1.0, 1], [1, 1, -1.0])]


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


rotvecs = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(rotvecs, st.integers(0, 2), st.tuples(*[st.floats(-0.5, 0.5)] * 3).map(np.array))
def test_necker_flip_keeps_the_mirror_plane_in_the_image(rv, k, c):
    """A mirror's alternative is a proper rotation, keeps the point c in place and the image of
    the mirror plane through c (to first order in depth / range: 1.5 m target at 150 m)."""
    R = dcm_from_quat(quat_from_rotvec(rv))
    t = np.array([0.5, -0.3, 150.0])
    Ra, ta = symmetric_pose(R, t, MIRRORS[k], False, c)
    assert np.allclose(Ra @ Ra.T, np.eye(3), atol=1e-12) and np.linalg.det(Ra) > 0
    assert np.allclose(Ra @ c + ta, R @ c + t, atol=1e-12)
    rng = np.random.default_rng(k)
    P = c + rng.uniform(-0.75, 0.75, (20, 3))
    P[:, k] = c[k]  # points on the mirror plane
    K = np.array([[1000.0, 0, 0], [0, 1000.0, 0], [0, 0, 1]])
    d = project_ideal(K, P @ Ra.T + ta) - project_ideal(K, P @ R.T + t)
    # weak perspective: the flip moves plane points by ~ f * (size / range)^2 ~ 0.1 px
    assert np.abs(d).max() < 0.5


@given(rotvecs)
@settings(max_examples=30, deadline=None)
def test_rotation_symmetry_alternative_is_the_composition(rv):
    R = dcm_from_quat(quat_from_rotvec(rv))
    A = np.diag([-1.0, -1.0, 1.0])
    c = np.array([0.0, 0.0, 0.16])
    t = np.array([0.1, 0.2, 8.0])
    Ra, ta = symmetric_pose(R, t, A, True, c)
    assert np.allclose(Ra, R @ A) and np.allclose(Ra @ c + ta, R @ c + t)


def test_partial_mirrors_of_tango_are_the_non_symmetric_axis_planes():
    """Tango's body and panel are symmetric about its x and y planes (model symmetries), not
    about its z plane (the panel is on one side): that one is a partial mirror."""
    f = model_features(load_wireframe("tango-speed"))
    mirrors = [A for A, proper in f.symmetries if not proper]
    assert any(np.allclose(A, MIRRORS[0]) for A in mirrors)
    assert any(np.allclose(A, MIRRORS[1]) for A in mirrors)
    assert len(f.partial_mirrors) == 1 and np.allclose(f.partial_mirrors[0], MIRRORS[2])


@pytest.fixture(scope="module")
def face_on_image():
    """A realistic render (make_realistic_dataset seed 303, image 8: the body's square face seen
    almost head-on at 25.5 m, the body behind it in shadow): only a z-mirror-symmetric part of
    the target is lit."""
    cam = load_camera("prisma")
    q = np.array([0.027392379378734594, 0.7972019051616996, -0.5573153291881061, 0.2304743018])
    q /= np.linalg.norm(q)
    t = np.array([-0.8845934619229365, 1.5101187534563485, 25.501930586175494])
    sun = np.array([-0.05596857139698896, -0.9503117798438947, -0.30622710543926257])
    rng = np.random.default_rng([303, 8])
    res = render(load_mesh("tango-speed"), cam, q, t, sun, None, rng=rng)
    img, _ = realistic_image(res, cam, RenderSettings(), Realism(), rng)
    return img, cam, dcm_from_quat(q), t


def test_partial_mirror_turns_a_confident_wrong_answer_into_an_honest_one(face_on_image):
    """Without the partial mirrors (the default) this image gets a wrong answer (49 deg) at
    confidence ~1; with them the Necker flip about the lit face's plane (3-4 deg from the
    truth) is found and the answer is either right or refused, never the wrong one."""
    img, cam, R_true, t_true = face_on_image
    model = load_wireframe("tango-speed")
    try:
        est = initialize_pose(img, cam, model, InitParams())  # mirror_partners off (default)
        off = _angle_deg(est.R_c_t, R_true)
    except NoPoseFound:
        off = None
    assert off is not None and off > 20.0, (
        f"this image no longer fools the search without partial mirrors (answer {off} deg off):"
        " pick another case for this test"
    )
    params = replace(InitParams(), mirror_partners=True)
    try:
        est = initialize_pose(img, cam, model, params)
    except NoPoseFound as exc:
        assert "confidence" in str(exc)
        return
    assert _angle_deg(est.R_c_t, R_true) < 10.0
    assert np.linalg.norm(est.t_c - t_true) < 0.05 * np.linalg.norm(t_true)


def test_box_rotations_are_the_bus_flips_the_panel_breaks():
    """The bus of tango-speed is a 0.74 x 0.56 x 0.30 m box under a panel: 180 deg about its x
    and y axes map the box onto itself (not the model: the panel is on top); 180 deg about z is
    a model symmetry, so it is not repeated. The square-ish bus of `tango` (0.56 x 0.55 m) also
    has the 90 deg turns about z."""
    from spacepose.vision.groups import box_rotations

    speed = model_features(load_wireframe("tango-speed"))
    got = sorted(np.diag(A).tolist() for A in speed.body_rotations)
    assert got == [[-1.0, 1.0, -1.0], [1.0, -1.0, -1.0]]
    for A in speed.body_rotations:
        assert not any(np.allclose(A, B) for B, _ in speed.symmetries)
        assert np.linalg.det(A) == pytest.approx(1.0)
    m = load_wireframe("tango")
    tags = np.asarray(m.edge_tags)
    V = m.vertices[np.unique(m.edges[tags == "body"])]
    c, rots = box_rotations(m, model_features(m).symmetries)
    assert len(rots) == 6 and any(abs(A[0, 1]) == 1.0 for A in rots)  # 90 deg about z
    lo, hi = V.min(axis=0), V.max(axis=0)
    for A in rots:  # the box's corners map onto its corners (within the 4 % tolerance)
        W = (V - c) @ A.T + c
        assert np.all(W.min(axis=0) > lo - 0.04 * (hi - lo).max())
        assert np.all(W.max(axis=0) < hi + 0.04 * (hi - lo).max())
    assert box_rotations(m, tag="no-such-tag") == (pytest.approx(np.zeros(3)), ())
    with pytest.raises(InputError, match="body_flips"):
        InitParams(body_flips="maybe")


@pytest.fixture(scope="module")
def bus_flip_image():
    """A realistic render (make_realistic_dataset seed 303, image 36, 11.1 m, back-lit by the
    Sun 55 deg off the boresight): the answer without the bus flips was 179.6 deg off, turned
    about the bus's y axis, at confidence 1.00."""
    cam = load_camera("prisma")
    q = np.array([0.9827846572868988, 0.04212241901692212, 0.16142613978968023, -0.0793827475604])
    q /= np.linalg.norm(q)
    t = np.array([0.9649119561553199, -0.21543147670818313, 11.144999028484625])
    sun = np.array([0.4770178048922914, 0.6717824198754409, 0.5667119146109748])
    rng = np.random.default_rng([303, 36])
    res = render(load_mesh("tango-speed"), cam, q, t, sun, None, rng=rng)
    img, _ = realistic_image(res, cam, RenderSettings(), Realism(), rng)
    return img, cam, dcm_from_quat(q), t


def test_bus_flip_rivals_refuse_a_confident_flip(bus_flip_image):
    """With the bus's flips as rivals (InitParams.body_flips "rival", the default) the flip is
    refused or the answer is right; with them off the same image gets the flip, confidently."""
    img, cam, R_true, t_true = bus_flip_image
    model = load_wireframe("tango-speed")
    est = initialize_pose(img, cam, model, replace(InitParams(), body_flips="off"))
    assert _angle_deg(est.R_c_t, R_true) > 170.0 and est.confidence > 0.9, (
        "this image no longer fools the search without the bus flips: pick another case"
    )
    try:
        est = initialize_pose(img, cam, model, InitParams())
    except NoPoseFound as exc:
        assert "confidence" in str(exc)
        return
    assert _angle_deg(est.R_c_t, R_true) < 10.0


def test_a_flip_that_ties_is_an_ambiguous_pair_with_the_truth_in_it(bus_flip_image):
    """The refusal of that image: the best pose and the bus flip 176 deg away score alike and
    the truth is one of the two, but the pair's confidence against every other pose (0.75) is
    below the default pair_min_confidence, so "no pose" naming the pair; at 0.7 (the image
    loop's) an AmbiguousPose with both."""
    img, cam, R_true, t_true = bus_flip_image
    model = load_wireframe("tango-speed")
    with pytest.raises(NoPoseFound) as plain:  # the pair's confidence 0.75 is below 0.99
        initialize_pose(img, cam, model, InitParams())
    assert not isinstance(plain.value, AmbiguousPose)
    assert "no pair either" in str(plain.value) and "below 0.99" in str(plain.value)
    with pytest.raises(AmbiguousPose) as info:
        initialize_pose(img, cam, model, InitParams(pair_min_confidence=0.7))
    hyp = info.value.hypotheses
    assert len(hyp) == 2 and hyp[1]["flip"] and hyp[1]["rotation_from_answer_deg"] > 120
    errs = [_angle_deg(dcm_from_quat(np.array(h["q_c_t"])), R_true) for h in hyp]
    assert min(errs) < 10.0 and max(errs) > 120.0
    near = [np.linalg.norm(np.array(h["t_c_m"]) - t_true) / np.linalg.norm(t_true) for h in hyp]
    assert min(near) < 0.05
    assert "ambiguous" in str(info.value) and "against any other pose" in str(info.value)


def test_cli_gives_the_two_hypotheses_of_an_ambiguous_image(bus_flip_image, tmp_path):
    """`spacepose init` on that image: exit 1 (no single pose); the pose file (`--out`), or
    stdout without it, says "ambiguous" and holds the two hypotheses."""
    import json

    import cv2
    from typer.testing import CliRunner

    from spacepose.cli import app

    img, _, _, _ = bus_flip_image
    path = tmp_path / "flip.png"
    cv2.imwrite(str(path), img)
    out = tmp_path / "pose.json"
    args = ["init", str(path), "--model", "tango-speed", "--pair-confidence", "0.7"]
    to_file = CliRunner().invoke(app, [*args, "--out", str(out)])
    to_stdout = CliRunner().invoke(app, args)
    for res, text in ((to_file, out.read_text()), (to_stdout, to_stdout.stdout)):
        assert res.exit_code == 1
        doc = json.loads(text)
        assert doc["status"] == "ambiguous" and len(doc["hypotheses"]) == 2
        assert all(len(h["q_c_t"]) == 4 and len(h["t_c_m"]) == 3 for h in doc["hypotheses"])
