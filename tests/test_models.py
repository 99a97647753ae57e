"""Tests of spacepose.models: wireframe I/O, mesh import, bundled Tango models, visibility."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from spacepose.camera import Camera, load_camera
from spacepose.errors import ConfigError, InputError
from spacepose.models import (
    BUNDLED_MODELS,
    Mesh,
    VisibleSegments,
    Wireframe,
    builtin,
    load_mesh,
    load_wireframe,
    save_mesh,
    save_wireframe,
    visible_segments,
    wireframe_from_mesh,
)
from spacepose.rotations import dcm_from_quat, random_quaternion

# camera looking along -z_t at the panel (+z) face: x_c = x_t, y_c = -y_t, z_c = -z_t
R_TOP = np.diag([1.0, -1.0, -1.0])
# camera looking along -x_t at the +x face: z_c = -x_t, x_c = y_t, y_c = -z_t
R_PLUS_X = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
# camera looking along +y_t at the -y face: z_c = y_t, x_c = x_t, y_c = -z_t
R_MINUS_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@pytest.fixture(scope="module")
def tango():
    return load_wireframe("tango")


@pytest.fixture(scope="module")
def prisma():
    return load_camera("prisma")


def edges_tagged(model, tag):
    return {k for k, t in enumerate(model.edge_tags) if t == tag}


def edges_between(model, verts):
    """Edges whose two vertices are both in `verts`."""
    s = set(verts)
    return {k for k, (a, b) in enumerate(model.edges.tolist()) if a in s and b in s}


# ---- I/O ---------------------------------------------------------------------------------------
def test_json_round_trip(tmp_path, tango):
    path = tmp_path / "m.json"
    save_wireframe(tango, path)
    back = load_wireframe(path)
    assert back.name == tango.name
    np.testing.assert_array_equal(back.vertices, tango.vertices)
    np.testing.assert_array_equal(back.edges, tango.edges)
    assert len(back.faces) == len(tango.faces)
    for a, b in zip(back.faces, tango.faces, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.edge_tags == tango.edge_tags
    assert back.face_materials == tango.face_materials
    np.testing.assert_array_equal(back.edge_radius, tango.edge_radius)
    assert back.frame == tango.frame
    # and the minimal format (only the four required fields) loads with defaults
    d = {k: json.loads(path.read_text())[k] for k in ("name", "vertices", "edges", "faces")}
    minimal = Wireframe.from_dict(d)
    assert set(minimal.edge_tags) == {"body"} and set(minimal.face_materials) == {"body"}
    assert np.all(minimal.edge_radius == 0)


def test_antennae_field_appends_edges():
    d = {
        "name": "stick",
        "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1.5]],
        "edges": [[0, 1], [1, 2], [2, 0]],
        "faces": [[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]],
        "antennae": [{"edge": [3, 4], "radius": 0.01}],
    }
    m = Wireframe.from_dict(d)
    assert m.n_edges == 4 and m.edge_tags[3] == "antenna" and m.edge_radius[3] == 0.01
    assert m.is_closed
    again = Wireframe.from_dict(m.to_dict())
    np.testing.assert_array_equal(again.edges, m.edges)
    np.testing.assert_array_equal(again.edge_radius, m.edge_radius)


def test_bundled_files_match_builders():
    for name in BUNDLED_MODELS:
        shipped = load_wireframe(name)
        built = builtin.BUILDERS[name]()
        np.testing.assert_allclose(shipped.vertices, built.vertices, atol=1e-12)
        np.testing.assert_array_equal(shipped.edges, built.edges)
        assert shipped.edge_tags == built.edge_tags
        mesh = load_mesh(name)
        ref = shipped.triangles()
        np.testing.assert_allclose(mesh.vertices, ref.vertices, atol=1e-8)
        np.testing.assert_array_equal(mesh.triangles, ref.triangles)
        assert mesh.materials == ref.materials


@pytest.mark.parametrize("name", BUNDLED_MODELS)
def test_bundled_mesh_feature_edges_are_the_wireframe(name):
    model = load_wireframe(name)
    mesh = load_mesh(name)
    solid = mesh.material_array != "antenna"
    tm = trimesh.Trimesh(mesh.vertices, mesh.triangles[solid], process=False)
    from_mesh = wireframe_from_mesh(tm)
    assert from_mesh.is_closed and from_mesh.n_edges == 24
    want = {tuple(sorted(map(tuple, np.round(seg, 9)))) for seg in model.segments()[:24]}
    got = {tuple(sorted(map(tuple, np.round(seg, 9)))) for seg in from_mesh.segments()}
    assert got == want
    assert all(t != "antenna" for t in model.edge_tags[:24])


def test_unknown_and_missing(tmp_path):
    with pytest.raises(ConfigError, match="unknown model"):
        load_wireframe("envisat")
    with pytest.raises(ConfigError, match="not found"):
        load_wireframe(tmp_path / "nope.json")
    good = load_wireframe("tango").to_dict()
    for key in ("name", "vertices", "edges", "faces"):
        bad = dict(good)
        del bad[key]
        p = tmp_path / f"no_{key}.json"
        p.write_text(json.dumps(bad))
        with pytest.raises(ConfigError, match=f"missing the field '{key}'"):
            load_wireframe(p)
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="not readable JSON"):
        load_wireframe(p)


# ---- validation ---------------------------------------------------------------------------------
def tetra(**kw):
    d = dict(
        name="tet",
        vertices=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float),
        edges=np.array([[0, 1], [1, 2], [2, 0], [0, 3], [1, 3], [2, 3]]),
        faces=([0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]),
    )
    d.update(kw)
    return Wireframe(**d)


def test_validation_errors():
    assert tetra().is_closed
    with pytest.raises(InputError, match="out of range"):
        tetra(edges=np.array([[0, 1], [1, 7]]))
    with pytest.raises(InputError, match="out of range"):
        tetra(faces=([0, 2, 9],))
    v = tetra().vertices.copy()
    v[3] = v[0]
    with pytest.raises(InputError, match="zero length"):
        tetra(vertices=v)
    v = tetra().vertices.copy()
    v[2, 1] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        tetra(vertices=v)
    with pytest.raises(InputError, match="listed twice"):
        tetra(edges=np.array([[0, 1], [1, 0]]))
    with pytest.raises(InputError, match="integer"):
        tetra(edges=np.array([[0, 1.5]]))
    with pytest.raises(InputError, match="material"):
        tetra(face_materials=("body", "body", "gold", "body"))
    with pytest.raises(InputError, match="edge_tags"):
        tetra(edge_tags=("body",))
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.2], [0, 1, 0]], float)
    with pytest.raises(InputError, match="not planar"):
        Wireframe("q", quad, np.array([[0, 1]]), faces=([0, 1, 2, 3],))
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    with pytest.raises(InputError, match="degenerate"):
        Wireframe("q", line, np.array([[0, 1]]), faces=([0, 1, 2],))
    # a loaded file with a bad index is a ConfigError (an InputError) naming the file
    d = tetra().to_dict()
    d["edges"][0] = [0, 42]
    with pytest.raises(InputError, match="out of range"):
        Wireframe.from_dict(d, source="bad.json")


def test_nonconvex_face_triangulation():
    # an L-shaped (non-convex) prism: its L faces must triangulate inside the polygon
    L2 = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    v = np.vstack([np.column_stack([L2, np.zeros(6)]), np.column_stack([L2, np.ones(6)])])
    faces = [list(range(5, -1, -1)), list(range(6, 12))]
    faces += [[i, (i + 1) % 6, (i + 1) % 6 + 6, i + 6] for i in range(6)]
    edges = [[i, (i + 1) % 6] for i in range(6)] + [[i + 6, (i + 1) % 6 + 6] for i in range(6)]
    edges += [[i, i + 6] for i in range(6)]
    m = Wireframe("L", v, np.array(edges), faces=tuple(faces))
    assert m.is_closed
    tm = m.triangles().to_trimesh()
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume == pytest.approx(3.0)


# ---- meshes -------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".stl", ".obj"])
def test_box_mesh_gives_12_feature_edges(tmp_path, suffix):
    box = trimesh.creation.box(extents=(0.5, 0.4, 0.3))
    path = tmp_path / f"box{suffix}"
    box.export(str(path))
    m = wireframe_from_mesh(path)
    assert m.n_edges == 12
    assert sorted(np.round(m.edge_lengths(), 6)) == sorted([0.5] * 4 + [0.4] * 4 + [0.3] * 4)
    assert len(m.faces) == 12 and m.is_closed
    # faces are outward: a view of the +z face shows exactly its 4 edges
    vs = visible_segments(m, R_TOP, [0, 0, 5.0], load_camera("prisma"))
    top = {k for k, (a, b) in enumerate(m.edges) if m.vertices[a, 2] > 0 and m.vertices[b, 2] > 0}
    assert set(vs.edge_index.tolist()) == top
    # load_wireframe dispatches mesh files to wireframe_from_mesh; load_mesh reads them too
    assert load_wireframe(path).n_edges == 12
    assert len(load_mesh(path).triangles) == 12


def test_render_mesh_includes_antennae(tmp_path, tango):
    mesh = tango.triangles(antenna_sides=6)
    n_ant = int(np.sum(tango.edge_radius > 0))
    assert n_ant == 5
    n_face_tris = len(tango.face_triangles[0])
    assert len(mesh.triangles) == n_face_tris + n_ant * 4 * 6
    assert mesh.materials.count("antenna") == n_ant * 24
    assert {"body", "mli", "panel"} <= set(mesh.materials)
    tm = mesh.to_trimesh()
    assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0  # outward normals
    np.testing.assert_allclose(mesh.normals, tm.face_normals, atol=1e-9)
    path = tmp_path / "t.obj"
    save_mesh(mesh, path)
    back = load_mesh(path)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-8)
    assert back.materials == mesh.materials
    with pytest.raises(InputError):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]))  # degenerate triangle
    with pytest.raises(ConfigError, match="unknown mesh"):
        load_mesh("envisat")


# ---- bundled geometry ---------------------------------------------------------------------------
def test_tango_paper_dimensions(tango):
    v = tango.vertices
    body = v[:8]
    assert np.ptp(body, axis=0) == pytest.approx([0.56, 0.55, 0.30])
    panel_top = v[12:16]
    assert np.ptp(panel_top[:, :2], axis=0) == pytest.approx([0.56, 0.75])
    ant = np.flatnonzero(tango.edge_radius > 0)
    assert tango.edge_lengths()[ant] == pytest.approx([0.204] * 5, abs=1e-5)
    assert set(edges_tagged(tango, "antenna")) == set(ant.tolist())
    # origin at the centre of mass of the mass model (to the millimetre)
    cm, J = builtin.tango_mass_properties()
    np.testing.assert_allclose(builtin.tango_center_of_mass(), cm, atol=5e-4)
    # principal axes within 1 deg of the body axes (only the panel's y-offset couples y and z)
    w, vecs = np.linalg.eigh(J)
    assert np.all(np.abs(vecs).max(axis=0) > np.cos(np.radians(1.0)))
    assert tango.is_closed
    assert tango.triangles().to_trimesh().is_watertight


def test_tango_speed_matches_keypoints():
    m = load_wireframe("tango-speed")
    kp = np.array(
        [
            [-0.37, -0.385, 0.3215], [-0.37, 0.385, 0.3215], [0.37, 0.385, 0.3215],
            [0.37, -0.385, 0.3215], [-0.37, -0.264, 0.0], [-0.37, 0.304, 0.0],
            [0.37, 0.304, 0.0], [0.37, -0.264, 0.0], [-0.5427, 0.4877, 0.2535],
            [0.5427, 0.4877, 0.2591], [0.305, -0.579, 0.2515],
        ]
    )  # fmt: skip
    d = np.linalg.norm(m.vertices[None] - kp[:, None], axis=2).min(axis=1)
    assert d.max() < 1e-9  # every keypoint is a model vertex
    assert m.is_closed


# ---- visibility: known views -------------------------------------------------------------------
def test_top_view_shows_panel_outline(tango, prisma):
    vs = visible_segments(tango, R_TOP, [0.0, 0.0, 10.0], prisma)
    seen = set(vs.edge_index.tolist())
    panel_top = edges_between(tango, range(12, 16))
    assert len(panel_top) == 4 and panel_top <= seen
    assert np.all(vs.fraction[np.isin(vs.edge_index, list(panel_top))] == 1.0)
    bottom = edges_between(tango, range(0, 4))
    body_vertical = {k for k in edges_tagged(tango, "body")} - bottom
    assert not (bottom | body_vertical) & seen  # hidden under the panel
    assert edges_tagged(tango, "antenna") <= seen  # all five stick out beyond the panel
    # the panel outline projects to its pinhole image: 0.56 x 0.75 m at z = 10 - z_top
    depth = 10.0 - tango.vertices[12, 2]
    k = sorted(panel_top)
    L = np.linalg.norm(vs.uv2 - vs.uv1, axis=1)[np.isin(vs.edge_index, k)]
    expect = sorted([0.56 * prisma.fx / depth] * 2 + [0.75 * prisma.fy / depth] * 2)
    np.testing.assert_allclose(sorted(L), expect, rtol=0.02)
    assert isinstance(vs, VisibleSegments) and len(vs) == len(seen)


def test_bottom_view_hides_panel_top(tango, prisma):
    vs = visible_segments(tango, np.diag([1.0, 1.0, 1.0]), [0.0, 0.0, 10.0], prisma)
    seen = set(vs.edge_index.tolist())
    bottom = edges_between(tango, range(0, 4))
    assert bottom <= seen
    assert not edges_between(tango, range(12, 16)) & seen
    # the panel overhang underside edges (y = +-) are visible from below
    assert edges_between(tango, [8, 9]) <= seen and edges_between(tango, [10, 11]) <= seen


def test_side_view_plus_x(tango, prisma):
    vs = visible_segments(tango, R_PLUS_X, [0.0, 0.0, 10.0], prisma)
    seen = set(vs.edge_index.tolist())
    # the +x face is a T-shaped octagon (body side + panel rim): its 8 sides are seen in full
    outline = {k for k in range(tango.n_edges) if 3 in tango.edge_faces[k]}
    assert len(outline) == 8 and outline <= seen
    assert np.all(vs.fraction[np.isin(vs.edge_index, list(outline))] == 1.0)
    # nothing of the -x face but its two "shoulders" (the panel underside's sides, seen in
    # perspective through the gap under the overhang, partly hidden by the body)
    minus_x = {k for k in range(tango.n_edges) if 4 in tango.edge_faces[k]}
    shoulders = {k for k in minus_x if 8 in tango.edge_faces[k] or 9 in tango.edge_faces[k]}
    assert len(minus_x) == 8 and len(shoulders) == 2
    assert not (minus_x - shoulders) & seen
    frac = vs.fraction[np.isin(vs.edge_index, list(shoulders))]
    assert len(frac) == 2 and np.all((frac > 0.5) & (frac < 0.95))
    # the -x whip is behind the body; the +x whip points at the camera
    whip_plus, whip_minus = 27, 28
    assert np.all(tango.vertices[tango.edges[whip_minus], 0] < -0.27)
    assert whip_minus not in seen and whip_plus in seen


def test_antenna_in_front_or_behind(tango, prisma):
    stub11 = 26  # the stub pointing along -y
    assert tango.vertices[tango.edges[stub11][1], 1] < -0.5
    # looking at the -y side from 10 m, at an angle so the stub is not end-on
    ang = np.radians(40.0)
    Rz = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    vs = visible_segments(tango, R_MINUS_Y @ Rz, [0.0, 0.0, 10.0], prisma)
    k = np.flatnonzero(vs.edge_index == stub11)
    assert len(k) == 1 and vs.fraction[k[0]] > 0.9
    # from the +y side (target turned 180 deg about z) it is behind the body
    Rz180 = np.diag([-1.0, -1.0, 1.0])
    vs = visible_segments(tango, R_MINUS_Y @ Rz180, [0.0, 0.0, 10.0], prisma)
    assert stub11 not in vs.edge_index
    assert {24, 25} <= set(vs.edge_index.tolist())  # the two stubs on the +y corners are seen


def test_clipping_at_image_border(tango, prisma):
    # shift the target so that the image's right border (u = 751.5) cuts the panel
    depth = 10.0 - tango.vertices[12, 2]
    x_border = (prisma.width - 0.5 - prisma.K[0, 2]) / prisma.fx * depth
    vs = visible_segments(tango, R_TOP, [x_border, 0.0, 10.0], prisma)
    assert np.all(prisma.in_image(vs.uv1)) and np.all(prisma.in_image(vs.uv2))
    panel_top = edges_between(tango, range(12, 16))
    along_x = [k for k in panel_top if abs(np.ptp(tango.vertices[tango.edges[k], 0])) > 0.1]
    for k in along_x:  # the two panel edges along x are cut in half at the border
        j = np.flatnonzero(vs.edge_index == k)[0]
        assert vs.fraction[j] == pytest.approx(0.5, abs=0.01)
        u_max = max(vs.uv1[j, 0], vs.uv2[j, 0])
        assert u_max == pytest.approx(prisma.width - 0.5, abs=0.2)
    # the far-side edge (x = +0.28, beyond the border) is not in the result
    beyond = [k for k in panel_top if np.all(tango.vertices[tango.edges[k], 0] > 0.2)]
    assert not set(beyond) & set(vs.edge_index.tolist())


def test_near_plane_clipping(prisma):
    # a thin bar along the boresight, from 5 m behind the camera to 5 m in front of it
    x0, x1, y0, y1 = 0.01, 0.03, -0.01, 0.01
    v = np.array(
        [[x, y, z] for z in (-5.0, 5.0) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
    )
    faces = ([0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                      [0, 4], [1, 5], [2, 6], [3, 7]])  # fmt: skip
    bar = Wireframe("bar", v, edges, faces=faces)
    assert bar.is_closed
    vs = visible_segments(bar, np.eye(3), np.zeros(3), prisma, near=0.5)
    # the inner long edges (x = 0.01, facing the optical axis) are seen from z = 0.5 m on
    assert {8, 11} <= set(vs.edge_index.tolist())
    z = np.concatenate([vs.p1_c[:, 2], vs.p2_c[:, 2]])
    assert z.min() >= 0.5 and z.min() == pytest.approx(0.5, abs=2e-3)
    assert np.all(prisma.in_image(vs.uv1)) and np.all(prisma.in_image(vs.uv2))
    long_edges = np.isin(vs.edge_index, [8, 9, 10, 11])
    np.testing.assert_allclose(vs.fraction[long_edges], 0.45, atol=2e-3)


def test_behind_camera_and_bad_poses(tango, prisma):
    vs = visible_segments(tango, R_TOP, [0.0, 0.0, -10.0], prisma)
    assert len(vs) == 0 and vs.uv1.shape == (0, 2) and vs.p1_c.shape == (0, 3)
    with pytest.raises(InputError, match="non-finite"):
        visible_segments(tango, R_TOP, [0.0, np.nan, 10.0], prisma)
    with pytest.raises(InputError, match="non-finite"):
        visible_segments(tango, np.full((3, 3), np.inf), [0.0, 0.0, 10.0], prisma)
    with pytest.raises(InputError, match="rotation"):
        visible_segments(tango, 2 * np.eye(3), [0.0, 0.0, 10.0], prisma)
    with pytest.raises(InputError, match="shape"):
        visible_segments(tango, R_TOP, [0.0, 10.0], prisma)
    lines = Wireframe("lines", tango.vertices, tango.edges)
    with pytest.raises(InputError, match="model has no faces: visibility needs faces"):
        visible_segments(lines, R_TOP, [0.0, 0.0, 10.0], prisma)


def test_min_length_filter(tango, prisma):
    R = dcm_from_quat([0.9, 0.3, -0.2, 0.25] / np.linalg.norm([0.9, 0.3, -0.2, 0.25]))
    full = visible_segments(tango, R, [0.1, -0.1, 12.0], prisma)
    cut = visible_segments(tango, R, [0.1, -0.1, 12.0], prisma, min_length_px=30.0)
    assert np.all(cut.length_px >= 30.0)
    assert set(cut.edge_index.tolist()) == set(full.edge_index[full.length_px >= 30.0].tolist())


# ---- visibility vs a brute-force reference ------------------------------------------------------
def _ray_hits_any_triangle(P, tris, tol=1e-6):
    """Moller-Trumbore, one sample against every triangle (T,3,3): does the segment from the
    origin to P cross a triangle before P?"""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    e1, e2 = b - a, c - a
    h = np.cross(P, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-15
    f = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = -a
    u = f * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = f * (q @ P)
    t = f * np.einsum("ij,ij->i", e2, q)
    eps = 1e-12
    hit = ok & (u >= -eps) & (u <= 1 + eps) & (v >= -eps) & (u + v <= 1 + eps)
    return bool(np.any(hit & (t > 0) & (t < 1 - tol)))


def _brute_force_visible(model, R, t, camera, n=32, near=1e-3):
    """Per-sample loop over every triangle (front and back faces): {edge: visible mask}."""
    tri_idx, _ = model.face_triangles
    tris = model.vertices[tri_idx] @ R.T + t
    out = {}
    for k, (i, j) in enumerate(model.edges.tolist()):
        faces = [f for f in model.edge_faces[k] if f >= 0]
        if len(faces) >= 2:
            front = []
            for f in faces:
                nrm = R @ model.face_normals[f]
                p = R @ model.vertices[model.faces[f][0]] + t
                front.append(nrm @ p < 0)
            if not any(front):
                continue
        p1 = R @ model.vertices[i] + t
        p2 = R @ model.vertices[j] + t
        mask = np.zeros(n, bool)
        for m, s in enumerate(np.linspace(0, 1, n)):
            P = p1 + s * (p2 - p1)
            if P[2] <= near:
                continue
            if not camera.in_image(camera.project(P[None]))[0]:
                continue
            mask[m] = not _ray_hits_any_triangle(P, tris)
        out[k] = mask
    return out


def _longest(mask):
    best, cur, start, best_run = 0, 0, 0, None
    for m, v in enumerate(mask):
        if v:
            if cur == 0:
                start = m
            cur += 1
            if cur > best:
                best, best_run = cur, (start, m)
        else:
            cur = 0
    return best_run


@pytest.mark.parametrize(
    ("name", "cam_name", "seed"), [("tango", "prisma", 7), ("tango-speed", "speedplus", 8)]
)
def test_hidden_lines_match_brute_force(name, cam_name, seed):
    model = load_wireframe(name)
    cam = load_camera(cam_name)
    rng = np.random.default_rng(seed)
    n = 32
    s = np.linspace(0, 1, n)
    checked = 0
    for _ in range(25):
        R = dcm_from_quat(random_quaternion(rng))
        t = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5), rng.uniform(3.0, 9.0)])
        ref = _brute_force_visible(model, R, t, cam, n=n)
        vs = visible_segments(model, R, t, cam, n_samples=n)
        ref_runs = {k: _longest(m) for k, m in ref.items() if m.any()}
        assert set(vs.edge_index.tolist()) == set(ref_runs)
        for j, k in enumerate(vs.edge_index.tolist()):
            k0, k1 = ref_runs[k]
            p1 = R @ model.vertices[model.edges[k, 0]] + t
            d = R @ model.vertices[model.edges[k, 1]] + t - p1
            lo = (vs.p1_c[j] - p1) @ d / (d @ d)
            hi = (vs.p2_c[j] - p1) @ d / (d @ d)
            # the refined run contains the sampled run and stops before the next hidden sample
            assert lo <= s[k0] + 1e-12 and hi >= s[k1] - 1e-12
            if k0 > 0:
                assert lo > s[k0 - 1]
            if k1 < n - 1:
                assert hi < s[k1 + 1]
            assert vs.fraction[j] == pytest.approx(hi - lo, abs=1e-9)
            np.testing.assert_allclose(vs.uv1[j], cam.project(vs.p1_c[j][None])[0])
            checked += 1
    assert checked > 100


# ---- SPEED+ images (shared data, skipped when absent) --------------------------------------------
def _speedplus_dir() -> Path | None:
    here = Path(__file__).resolve().parents[1]
    for cand in (
        here.parent / "shared" / "data" / "speedplus",
        Path("/work/shared/data/speedplus"),
    ):
        if (cand / "labels.json").exists():
            return cand
    return None


def _speed_dcm(q):
    """The SPEED+ label formula (labels.json `dcm_of_q`)."""
    q0, q1, q2, q3 = q
    return np.array(
        [
            [2 * q0**2 - 1 + 2 * q1**2, 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
            [2 * (q1 * q2 - q0 * q3), 2 * q0**2 - 1 + 2 * q2**2, 2 * (q2 * q3 + q0 * q1)],
            [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), 2 * q0**2 - 1 + 2 * q3**2],
        ]
    )


def _edge_fit(img, model, R, t, cam: Camera, edges=None):
    """Distances (px) of samples (every ~2 px) of the visible model edges to the nearest Canny
    edge of the image (distance transform)."""
    import cv2

    e = cv2.Canny(cv2.GaussianBlur(img, (5, 5), 1.2), 30, 90)
    dt = cv2.distanceTransform((e == 0).astype(np.uint8), cv2.DIST_L2, 5)
    vs = visible_segments(model, R, t, cam)
    dists = []
    for j, k in enumerate(vs.edge_index.tolist()):
        if edges is not None and k not in edges:
            continue
        n = max(int(np.linalg.norm(vs.uv2[j] - vs.uv1[j]) / 2), 2)
        s = np.linspace(0, 1, n)[:, None]
        uv = cam.project(vs.p1_c[j] + s * (vs.p2_c[j] - vs.p1_c[j]))
        ij = np.round(uv).astype(int)
        dists.append(dt[ij[:, 1], ij[:, 0]])
    return np.concatenate(dists)


@pytest.mark.shared
def test_tango_speed_fits_speedplus_images():
    import cv2

    root = _speedplus_dir()
    if root is None:
        pytest.skip("shared SPEED+ data (../shared/data/speedplus) not available")
    cam = load_camera(root / "camera.json")
    labels = json.loads((root / "labels.json").read_text())["images"]
    model = load_wireframe("tango-speed")
    solid = {k for k, tag in enumerate(model.edge_tags) if tag != "antenna"}
    outline = edges_between(model, range(12, 16))
    for name in ("img000001.jpg", "img000002.jpg"):
        img = cv2.imread(str(root / name), cv2.IMREAD_GRAYSCALE)
        lab = labels[name]
        R = _speed_dcm(lab["q_vbs2tango_true"]).T
        # the SPEED passive dcm^T is the active Hamilton R(q) of spacepose.rotations
        np.testing.assert_allclose(R, dcm_from_quat(lab["q_vbs2tango_true"]), atol=1e-6)
        t = np.array(lab["r_Vo2To_vbs_true"])
        d = _edge_fit(img, model, R, t, cam, solid)
        d_outline = _edge_fit(img, model, R, t, cam, outline)
        # measured: median 1.0 px both; within 3 px 81 % / 70 %; panel outline mean 1.4 / 0.7 px
        assert np.median(d) <= 1.5, name
        assert np.mean(d <= 3.0) >= 0.65, name
        assert np.mean(d_outline) <= 2.5, name
        # control: the same check with the pose shifted 2 cm sideways fails clearly
        d_off = _edge_fit(img, model, R, t + [0.0, 0.02, 0.0], cam, outline)
        assert np.mean(d_off) > 1.8 * np.mean(d_outline), name
