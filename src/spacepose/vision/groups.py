"""Feature groups (perceptual groupings of line segments) in the image and in the 3D model.

Sharma, Ventura & D'Amico (JSR 2018): detected edges are synthesised into local geometric
constellations that also exist in the wireframe model, which cuts the correspondence search from
all point combinations to pairs of groups of the same kind. Kinds (`GROUP_KINDS`):

- ``parallel``: two (nearly) parallel, side-by-side segments. Points: [a1, a2, b1, b2], both
  segments oriented the same way.
- ``proximity``: a short segment (antenna) with one end near a longer segment (its mount).
  Points: [near end, far end, mount end nearest to it, other mount end].
- ``triad_open`` / ``tetrad_open``: 3 / 4 segments joined end to end (L-junctions), not closed.
  Points: [free end of the first, junction corners..., free end of the last].
- ``triad_closed`` / ``tetrad_closed``: closed polygons (triangle / quadrilateral). Points: the
  junction corners in order.

Image junction corners are the intersections of the two segments' lines (robust to truncated
end-points); model corners are the shared vertices. Collinear model edges that continue each
other are first merged into straight model lines (an image segment cannot see the split).
The ordering ambiguities (which image end matches which model end) are enumerated by
`orderings(kind)`; they are applied by `pose_init`.

Model groups depend only on the model: `model_groups(model)` computes them once and caches them.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

GROUP_KINDS = (
    "parallel",
    "proximity",
    "triad_open",
    "triad_closed",
    "tetrad_open",
    "tetrad_closed",
)

N_POINTS = {
    "parallel": 4,
    "proximity": 4,
    "triad_open": 4,
    "triad_closed": 3,
    "tetrad_open": 5,
    "tetrad_closed": 4,
}


def orderings(kind: str) -> np.ndarray:
    """Permutations (P, k) of a group's points that may map the image group onto a model group.

    parallel: identity, swap the segments, flip both, swap+flip; proximity: identity only (the
    antenna's near end is its base); open chains: identity and reversed; closed polygons: every
    cyclic rotation in both directions.
    """
    if kind == "parallel":
        return np.array([[0, 1, 2, 3], [2, 3, 0, 1], [1, 0, 3, 2], [3, 2, 1, 0]])
    if kind == "proximity":
        return np.array([[0, 1, 2, 3]])
    if kind in ("triad_open", "tetrad_open"):
        k = N_POINTS[kind]
        return np.array([list(range(k)), list(range(k))[::-1]])
    if kind in ("triad_closed", "tetrad_closed"):
        k = N_POINTS[kind]
        rot = [[(s + i) % k for i in range(k)] for s in range(k)]
        rev = [[(s - i) % k for i in range(k)] for s in range(k)]
        return np.array(rot + rev)
    raise InputError(f"unknown group kind {kind!r}, use one of {GROUP_KINDS}")


@dataclass(frozen=True)
class GroupSet:
    """Groups of one kind: points (G, k, 2|3), member segment/line indices (G, m), planar (G,)
    (model groups: all points in one plane), extent (G,) max point distance (px or m) and
    second principal extent (G,) (0 for collinear point sets)."""

    kind: str
    points: np.ndarray
    members: np.ndarray
    planar: np.ndarray
    extent: np.ndarray
    extent2: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class FeatureGroups:
    """All groups of an image or a model, by kind."""

    sets: dict = field(default_factory=dict)

    def __getitem__(self, kind: str) -> GroupSet:
        return self.sets[kind]

    def counts(self) -> dict[str, int]:
        return {k: len(v) for k, v in self.sets.items()}

    @property
    def total(self) -> int:
        return int(sum(len(v) for v in self.sets.values()))


def _extents(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(max pairwise distance, second principal extent, planarity residual) per group."""
    if len(points) == 0:
        z = np.zeros(0)
        return z, z, z
    diff = points[:, :, None, :] - points[:, None, :, :]
    extent = np.sqrt((diff**2).sum(-1)).max(axis=(1, 2))
    c = points - points.mean(axis=1, keepdims=True)
    s = np.linalg.svd(c, compute_uv=False)  # (G, min(k, d))
    k = points.shape[1]
    scale = 2.0 / np.sqrt(k)  # ~ full extent of k points spread along an axis
    e2 = s[:, 1] * scale if s.shape[1] > 1 else np.zeros(len(points))
    planar_res = s[:, 2] * scale if s.shape[1] > 2 else np.zeros(len(points))
    return extent, e2, planar_res


def _make_set(kind: str, pts: list, members: list, dim: int, planar_tol: float = 0.0) -> GroupSet:
    k = N_POINTS[kind]
    if pts:
        P = np.asarray(pts, dtype=float).reshape(-1, k, dim)
        M = np.asarray(members, dtype=np.int64).reshape(len(P), -1)
    else:
        P = np.zeros((0, k, dim))
        M = np.zeros((0, 2), np.int64)
    extent, e2, res = _extents(P)
    planar = res <= planar_tol * np.maximum(extent, 1e-12) if dim == 3 else np.zeros(len(P), bool)
    return GroupSet(kind, P, M, planar, extent, e2)


# ---------------------------------------------------------------------------------------------
# generic chain building from junctions


def _chains(n_lines: int, junctions: list[tuple[int, int, int, int]]):
    """Open/closed chains of 3 and 4 lines from L-junctions (i, end_i, j, end_j).

    Returns dict kind -> list of (line sequence, junction index sequence). A chain enters each
    middle line at one end and leaves at the other end.
    """
    at = [[[], []] for _ in range(n_lines)]  # at[line][end] -> list of (other, other_end, junc)
    for jn, (i, ei, j, ej) in enumerate(junctions):
        at[i][ei].append((j, ej, jn))
        at[j][ej].append((i, ei, jn))
    out = {"triad_open": [], "triad_closed": [], "tetrad_open": [], "tetrad_closed": []}
    seen_tri: set = set()
    seen_tet: set = set()
    for b in range(n_lines):
        for a, ea, jab in at[b][0]:
            for c, ec, jbc in at[b][1]:
                if a == c:
                    continue
                # a enters b at b's end 0 (a's end ea); c leaves b's end 1 (c's end ec)
                closed_j = [jn for (o, eo, jn) in at[c][1 - ec] if o == a and eo == 1 - ea]
                if closed_j:
                    key = frozenset((a, b, c))
                    if key not in seen_tri:
                        seen_tri.add(key)
                        out["triad_closed"].append(((a, b, c), (jab, jbc, closed_j[0])))
                else:
                    key = (a, b, c) if a < c else (c, b, a)
                    if key not in seen_tri:
                        seen_tri.add(key)
                        out["triad_open"].append(((a, ea, b, c, ec), (jab, jbc)))
                # extend to tetrads: d leaves c at its other end
                for d, ed, jcd in at[c][1 - ec]:
                    if d in (a, b):
                        continue
                    closed = [jn for (o, eo, jn) in at[d][1 - ed] if o == a and eo == 1 - ea]
                    if closed:
                        key = frozenset((a, b, c, d))
                        if key not in seen_tet:
                            seen_tet.add(key)
                            out["tetrad_closed"].append(((a, b, c, d), (jab, jbc, jcd, closed[0])))
                    else:
                        key = (a, b, c, d) if a < d else (d, c, b, a)
                        if key not in seen_tet:
                            seen_tet.add(key)
                            out["tetrad_open"].append(((a, ea, b, c, d, ed), (jab, jbc, jcd)))
    return out


def _chain_sets(ends: np.ndarray, corners: np.ndarray, chains: dict, dim: int, planar_tol: float):
    """GroupSets of chains. ends: (L, 2, dim) line end-points; corners: (J, dim)."""
    sets = {}
    pts, mem = [], []
    for (a, ea, b, c, ec), (jab, jbc) in chains["triad_open"]:
        pts.append([ends[a, 1 - ea], corners[jab], corners[jbc], ends[c, 1 - ec]])
        mem.append([a, b, c])
    sets["triad_open"] = _make_set("triad_open", pts, mem, dim, planar_tol)
    pts, mem = [], []
    for (a, b, c), js in chains["triad_closed"]:
        pts.append([corners[js[2]], corners[js[0]], corners[js[1]]])
        mem.append([a, b, c])
    sets["triad_closed"] = _make_set("triad_closed", pts, mem, dim, planar_tol)
    pts, mem = [], []
    for (a, ea, b, c, d, ed), js in chains["tetrad_open"]:
        pts.append(
            [ends[a, 1 - ea], corners[js[0]], corners[js[1]], corners[js[2]], ends[d, 1 - ed]]
        )
        mem.append([a, b, c, d])
    sets["tetrad_open"] = _make_set("tetrad_open", pts, mem, dim, planar_tol)
    pts, mem = [], []
    for (a, b, c, d), js in chains["tetrad_closed"]:
        pts.append([corners[js[3]], corners[js[0]], corners[js[1]], corners[js[2]]])
        mem.append([a, b, c, d])
    sets["tetrad_closed"] = _make_set("tetrad_closed", pts, mem, dim, planar_tol)
    return sets


# ---------------------------------------------------------------------------------------------
# image groups


@dataclass(frozen=True)
class ImageGroupParams:
    """Tolerances of the image grouping (px at the reference diagonal, or fractions).

    junction_gap_px / junction_gap_frac: max distance from a line intersection to each segment's
    nearest end-point (absolute floor, and fraction of the segment length, whichever is larger,
    capped at `junction_gap_max_frac` of the ROI diagonal).
    min_junction_angle_deg: the two lines of a junction must differ by more than this.
    parallel_angle_deg: max angle of a parallel pair (perspective makes 3D-parallel edges
    converge). parallel_min_sep: min separation (fraction of the shorter segment).
    parallel_min_overlap: min overlap of the two extents (fraction of the shorter).
    proximity_max_ratio: the antenna is at most this fraction of the mount's length.
    max_per_kind: cap of groups per kind (longest groups first).
    """

    junction_gap_px: float = 5.0
    junction_gap_frac: float = 0.2
    junction_gap_max_frac: float = 0.06
    min_junction_angle_deg: float = 20.0
    parallel_angle_deg: float = 6.0
    parallel_min_sep: float = 0.1
    parallel_min_overlap: float = 0.4
    proximity_max_ratio: float = 0.8
    proximity_min_angle_deg: float = 20.0
    max_segments: int = 40
    max_per_kind: int = 60


def image_groups(segments, params: ImageGroupParams = ImageGroupParams(), scale: float = 1.0):
    """FeatureGroups of detected segments (a `Segments` or (N, 4) end-points, pixels).

    Only the `params.max_segments` longest segments take part. `scale` multiplies pixel
    tolerances (image diagonal / reference diagonal).
    """
    ep = np.asarray(getattr(segments, "endpoints", segments), dtype=float).reshape(-1, 4)
    roi_diag = float(getattr(segments, "roi_diagonal_px", 0.0)) or float(
        np.hypot(*np.ptp(ep.reshape(-1, 2), axis=0)) if len(ep) else 1.0
    )
    lengths = np.hypot(ep[:, 2] - ep[:, 0], ep[:, 3] - ep[:, 1])
    order = np.argsort(-lengths)[: params.max_segments]
    ep, lengths = ep[order], lengths[order]
    n = len(ep)
    ends = ep.reshape(n, 2, 2)
    sets: dict[str, GroupSet] = {}
    if n < 2:
        for kind in GROUP_KINDS:
            sets[kind] = _make_set(kind, [], [], 2)
        return FeatureGroups(sets), order
    dirs = (ends[:, 1] - ends[:, 0]) / np.maximum(lengths, 1e-12)[:, None]
    np.column_stack([-dirs[:, 1], dirs[:, 0]])
    cross = dirs[:, None, 0] * dirs[None, :, 1] - dirs[:, None, 1] * dirs[None, :, 0]
    sin_ang = np.abs(cross)
    iu, ju = np.triu_indices(n, 1)

    # ---- junctions: intersection of the two lines near one end of each
    gap = np.minimum(
        np.maximum(params.junction_gap_px * scale, params.junction_gap_frac * lengths),
        params.junction_gap_max_frac * roi_diag + params.junction_gap_px * scale,
    )
    ok = sin_ang[iu, ju] > np.sin(np.deg2rad(params.min_junction_angle_deg))
    i, j = iu[ok], ju[ok]
    # p_i + s d_i = p_j + t d_j
    dp = ends[j, 0] - ends[i, 0]
    den = cross[i, j]
    s = (dp[:, 0] * dirs[j, 1] - dp[:, 1] * dirs[j, 0]) / den
    t = (dp[:, 0] * dirs[i, 1] - dp[:, 1] * dirs[i, 0]) / den
    X = ends[i, 0] + s[:, None] * dirs[i]
    di = np.stack([np.abs(s), np.abs(s - lengths[i])], axis=1)
    dj = np.stack([np.abs(t), np.abs(t - lengths[j])], axis=1)
    ei, ej = np.argmin(di, axis=1), np.argmin(dj, axis=1)
    # the corner must lie near an end (not in the middle: T-junctions are not L-junctions)
    in_i = di[np.arange(len(i)), ei] <= gap[i]
    in_j = dj[np.arange(len(j)), ej] <= gap[j]
    jm = in_i & in_j
    junc = [
        (int(a), int(b), int(c), int(d))
        for a, b, c, d in zip(i[jm], ei[jm], j[jm], ej[jm], strict=False)
    ]
    corners = X[jm]
    chains = _chains(n, junc)
    sets.update(_chain_sets(ends, corners if len(corners) else np.zeros((0, 2)), chains, 2, 0.0))

    # ---- parallel pairs
    ok = sin_ang[iu, ju] < np.sin(np.deg2rad(params.parallel_angle_deg))
    i, j = iu[ok], ju[ok]
    sgn = np.where(np.sum(dirs[i] * dirs[j], axis=1) < 0, -1, 1)
    d_mean = dirs[i] + sgn[:, None] * dirs[j]
    d_mean /= np.linalg.norm(d_mean, axis=1, keepdims=True)
    n_mean = np.column_stack([-d_mean[:, 1], d_mean[:, 0]])
    mid_i = ends[i].mean(axis=1)
    mid_j = ends[j].mean(axis=1)
    sep = np.abs(np.sum((mid_j - mid_i) * n_mean, axis=1))
    ai = np.einsum("gk,gek->ge", d_mean, ends[i] - mid_i[:, None])
    aj = np.einsum("gk,gek->ge", d_mean, ends[j] - mid_i[:, None])
    lo = np.maximum(ai.min(1), aj.min(1))
    hi = np.minimum(ai.max(1), aj.max(1))
    shorter = np.minimum(lengths[i], lengths[j])
    good = (sep > params.parallel_min_sep * shorter) & (sep > 3.0 * scale)
    good &= (hi - lo) > params.parallel_min_overlap * shorter
    i, j, sgn = i[good], j[good], sgn[good]
    if len(i) > params.max_per_kind:
        keep = np.argsort(-np.minimum(lengths[i], lengths[j]))[: params.max_per_kind]
        i, j, sgn = i[keep], j[keep], sgn[keep]
    bj = np.where(sgn[:, None, None] > 0, ends[j], ends[j][:, ::-1])
    pts = np.concatenate([ends[i], bj], axis=1) if len(i) else []
    sets["parallel"] = _make_set("parallel", list(pts), np.column_stack([i, j]).tolist(), 2)

    # ---- proximity pairs (antenna + mount)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    ok = (ii != jj) & (lengths[ii] <= params.proximity_max_ratio * lengths[jj])
    ok &= sin_ang[ii, jj] > np.sin(np.deg2rad(params.proximity_min_angle_deg))
    a, m = ii[ok], jj[ok]
    # distance of each antenna end to the mount's end-points
    dd = np.linalg.norm(ends[a][:, :, None, :] - ends[m][:, None, :, :], axis=-1)  # (P, 2, 2)
    flat = dd.reshape(len(a), 4).argmin(axis=1) if len(a) else np.zeros(0, int)
    ea, em = flat // 2, flat % 2
    dmin = dd.reshape(len(a), 4).min(axis=1) if len(a) else np.zeros(0)
    tol = np.maximum(params.junction_gap_px * scale, 0.25 * lengths[a])
    good = dmin <= tol
    a, m, ea, em = a[good], m[good], ea[good], em[good]
    if len(a) > params.max_per_kind:
        keep = np.argsort(-(lengths[a] + 0.25 * lengths[m]))[: params.max_per_kind]
        a, m, ea, em = a[keep], m[keep], ea[keep], em[keep]
    r = np.arange(len(a))
    pts = (
        np.stack([ends[a, ea], ends[a, 1 - ea], ends[m, em], ends[m, 1 - em]], axis=1)
        if len(a)
        else []
    )
    sets["proximity"] = _make_set("proximity", list(pts), np.column_stack([a, m]).tolist(), 2)
    del r

    # cap the chain kinds (longest total member length first)
    for kind in ("triad_open", "triad_closed", "tetrad_open", "tetrad_closed"):
        gs = sets[kind]
        if len(gs) > params.max_per_kind:
            tot = lengths[gs.members].sum(axis=1)
            keep = np.argsort(-tot)[: params.max_per_kind]
            sets[kind] = GroupSet(
                kind,
                gs.points[keep],
                gs.members[keep],
                gs.planar[keep],
                gs.extent[keep],
                gs.extent2[keep],
            )
    # member indices refer to the caller's segment order
    sets = {
        k: GroupSet(
            k,
            g.points,
            order[g.members] if g.members.size else g.members,
            g.planar,
            g.extent,
            g.extent2,
        )
        for k, g in sets.items()
    }
    return FeatureGroups(sets), order


# ---------------------------------------------------------------------------------------------
# model groups


@dataclass(frozen=True)
class ModelLines:
    """Straight model lines: collinear, end-to-end model edges merged.

    p (L, 2, 3) end-points (m); vertex (L, 2) vertex indices of the ends; edges: tuple of the model
    edge indices of each line; antenna (L,) bool (thin parts: tag "antenna" or a radius > 0).
    """

    p: np.ndarray
    vertex: np.ndarray
    edges: tuple
    antenna: np.ndarray

    def __len__(self) -> int:
        return len(self.p)


def model_lines(model, collinear_tol_deg: float = 1.0) -> ModelLines:
    """Merge chains of collinear model edges into straight lines."""
    V = np.asarray(model.vertices, float)
    E = np.asarray(model.edges, int)
    tags = list(getattr(model, "edge_tags", None) or ["body"] * len(E))
    radius = np.asarray(
        getattr(model, "edge_radius", None)
        if getattr(model, "edge_radius", None) is not None
        else np.zeros(len(E))
    )
    is_ant = np.array([t == "antenna" for t in tags]) | (radius > 0)
    d = V[E[:, 1]] - V[E[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cos_tol = np.cos(np.deg2rad(collinear_tol_deg))
    parent = list(range(len(E)))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    by_vertex: dict[int, list[int]] = {}
    for k, (a, b) in enumerate(E):
        by_vertex.setdefault(int(a), []).append(k)
        by_vertex.setdefault(int(b), []).append(k)
    for _vtx, ks in by_vertex.items():
        for k1, k2 in itertools.combinations(ks, 2):
            if is_ant[k1] != is_ant[k2]:
                continue
            if abs(d[k1] @ d[k2]) > cos_tol:
                # continuing each other (not overlapping): the shared vertex lies between
                o1 = E[k1][0] if E[k1][1] == _vtx else E[k1][1]
                o2 = E[k2][0] if E[k2][1] == _vtx else E[k2][1]
                if (V[o1] - V[_vtx]) @ (V[o2] - V[_vtx]) < 0:
                    parent[find(k1)] = find(k2)
    groups: dict[int, list[int]] = {}
    for k in range(len(E)):
        groups.setdefault(find(k), []).append(k)
    P, VX, members, ant = [], [], [], []
    for ks in groups.values():
        verts = np.unique(E[ks].ravel())
        ref = d[ks[0]]
        proj = (V[verts] - V[verts[0]]) @ ref
        lo, hi = verts[np.argmin(proj)], verts[np.argmax(proj)]
        P.append([V[lo], V[hi]])
        VX.append([lo, hi])
        members.append(tuple(ks))
        ant.append(bool(is_ant[ks[0]]))
    return ModelLines(
        np.array(P, float).reshape(-1, 2, 3),
        np.array(VX, int).reshape(-1, 2),
        tuple(members),
        np.array(ant, bool),
    )


@dataclass(frozen=True)
class ModelGroupParams:
    """Tolerances of the model grouping.

    min_line_fraction: lines shorter than this fraction of the model diameter take no part.
    min_junction_angle_deg: lines of a junction must differ by more than this.
    parallel_angle_deg: max angle of a parallel pair; parallel_min_sep: min separation
    (fraction of the shorter line); parallel_min_overlap: min overlap (fraction of the shorter).
    proximity_m: max distance from an antenna's base to its mount line (m).
    planar_tol: a group is planar when its out-of-plane extent < planar_tol * its extent.
    """

    min_line_fraction: float = 0.08
    min_junction_angle_deg: float = 20.0
    parallel_angle_deg: float = 2.0
    parallel_min_sep: float = 0.1
    parallel_min_overlap: float = 0.4
    proximity_m: float = 0.12
    planar_tol: float = 0.01


@dataclass(frozen=True)
class ModelFeatures:
    """Everything pose initialization precomputes per model."""

    lines: ModelLines
    groups: FeatureGroups
    diameter_m: float
    extent2_m: float
    centroid_m: np.ndarray
    symmetry_centre_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    symmetries: tuple = ()  # (A (3,3), proper) approximate self-maps x -> A (x - c) + c
    body_centre_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    body_rotations: tuple = ()  # (A (3,3),) rotations of the body alone (not in symmetries)

    @property
    def partial_mirrors(self) -> tuple:
        """The mirrors about the model's three axis planes that are not among `symmetries`:
        the whole model is not symmetric under them, but the lit part of a view may be (a face
        seen head-on, the body behind it in shadow), and then the weak-perspective Necker flip
        of a pose about a plane through that part explains the image as well."""
        out = []
        for k in range(3):
            M = np.eye(3)
            M[k, k] = -1.0
            if not any(np.allclose(M, A) for A, _ in self.symmetries):
                out.append(M)
        return tuple(out)


def _signed_permutations() -> list[np.ndarray]:
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            A = np.zeros((3, 3))
            A[np.arange(3), perm] = signs
            if not np.allclose(A, np.eye(3)):
                out.append(A)
    return out


def _solid_samples(model, samples: int):
    """Points sampled along the model's solid edges (antennae excluded), about the
    bounding-box centre c of their vertices: (c, P, a, d, diam) with the edges a -> a + d (all
    relative to c), or None with fewer than three solid edges."""
    V = np.asarray(model.vertices, float)
    E = np.asarray(model.edges, int)
    radius = np.asarray(getattr(model, "edge_radius", np.zeros(len(E))), float)
    tags = list(getattr(model, "edge_tags", ["body"] * len(E)))
    solid = np.array([(r == 0) and (t != "antenna") for r, t in zip(radius, tags, strict=False)])
    if solid.sum() < 3:
        return None
    Es = E[solid]
    used = np.unique(Es)
    c = 0.5 * (V[used].min(axis=0) + V[used].max(axis=0))
    a, b = V[Es[:, 0]] - c, V[Es[:, 1]] - c
    L = np.linalg.norm(b - a, axis=1)
    k = np.maximum(2, np.round(samples * L / L.sum())).astype(int)
    e = np.repeat(np.arange(len(Es)), k)
    st = np.concatenate([[0], np.cumsum(k)[:-1]])
    tt = (np.arange(e.size) - st[e] + 0.5) / k[e]
    P = a[e] + tt[:, None] * (b - a)[e]
    diam = float(np.linalg.norm(V[used].max(axis=0) - V[used].min(axis=0)))
    return c, P, a, b - a, diam


def _rms_under(A, P, a, d) -> float:
    """RMS distance (m) of the sample points mapped by A to the nearest model edge."""
    L2 = np.maximum((d**2).sum(1), 1e-18)
    rel = (P @ A.T)[:, None, :] - a[None]
    s = np.clip((rel * d[None]).sum(-1) / L2[None], 0, 1)
    dist = np.linalg.norm(rel - s[..., None] * d[None], axis=-1).min(axis=1)
    return float(np.sqrt(np.mean(dist**2)))


def model_symmetries(model, tol_fraction: float = 0.04, samples: int = 400):
    """Approximate symmetries of the model's solid part (antennae excluded): signed axis
    permutations A (about the bounding-box centre c of the non-antenna vertices) that map the
    sampled non-antenna edges within `tol_fraction` of the model diameter (RMS) of the edges.

    Returns (c, ((A, proper), ...)). Proper ones are rotations (pose alternatives R A); improper
    ones are mirrors (with a reflection along the line of sight they give the weak-perspective
    "Necker" alternatives of a pose). `symmetry_residual` says how far from exact each is.
    """
    got = _solid_samples(model, samples)
    if got is None:
        return np.zeros(3), ()
    c, P, a, d, diam = got
    out = []
    for A in _signed_permutations():
        if _rms_under(A, P, a, d) < tol_fraction * diam:
            out.append((A, bool(np.linalg.det(A) > 0)))
    return c, tuple(out)


def box_rotations(model, symmetries=(), tag: str = "body", tol_fraction: float = 0.04):
    """(c, (A, ...)): the rotations (signed axis permutations, det +1) of the bounding box of
    the edges tagged `tag` about its centre c that are not among `symmetries` ((A, proper)
    pairs): a box-like bus maps onto itself under 180 deg about each axis (and 90 deg about one
    with two equal sides), which the solar panel or the antennae break; when those parts are
    unlit, edge-on or small in the image, the bus's flip explains it as well. Empty without
    such edges."""
    V = np.asarray(model.vertices, float)
    E = np.asarray(model.edges, int)
    tags = np.asarray(list(getattr(model, "edge_tags", ["body"] * len(E))))
    used = np.unique(E[tags == tag]) if len(E) else np.zeros(0, int)
    if len(used) < 4:
        return np.zeros(3), ()
    lo, hi = V[used].min(axis=0), V[used].max(axis=0)
    ext = hi - lo
    tol = tol_fraction * float(ext.max())
    out = []
    for A in _signed_permutations():
        if np.linalg.det(A) < 0 or np.abs(np.abs(A) @ ext - ext).max() > tol:
            continue
        if not any(np.allclose(A, B) for B, _ in symmetries):
            out.append(A)
    return 0.5 * (lo + hi), tuple(out)


def symmetric_pose(R, t, A, proper: bool, c) -> tuple[np.ndarray, np.ndarray]:
    """The pose (R_a, t_a) of the alternative of pose (R, t) (x_c = R x + t) under the model map
    x -> A (x - c) + c: R A for a rotation A (`proper`); for a mirror the weak-perspective
    (Necker) flip F R A, F the reflection along the line of sight to the point c, which keeps
    the image of the mirror plane through c (exactly at c, to first order in the target's
    depth over its range elsewhere). The point c stays where it was: R_a c + t_a = R c + t."""
    R = np.asarray(R, float)
    c = np.asarray(c, float)
    centre = R @ c + np.asarray(t, float)
    if proper:
        Ra = R @ A
    else:
        v = centre / np.linalg.norm(centre)
        Ra = (np.eye(3) - 2.0 * np.outer(v, v)) @ R @ A
    return Ra, centre - Ra @ c


def symmetry_residual(model, A, samples: int = 400) -> tuple[float, float]:
    """(rms_m, radius_m): the RMS distance of the model's solid edges mapped by the
    `model_symmetries` map A to the nearest edge (0 for an exact symmetry), and the RMS
    distance of the samples from the centre (the lever arm that turns rms_m into an angle)."""
    got = _solid_samples(model, samples)
    if got is None:
        return 0.0, 0.0
    _, P, a, d, _ = got
    return _rms_under(np.asarray(A, float), P, a, d), float(np.sqrt(np.mean((P**2).sum(1))))


def _point_segment_distance(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-18), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _compute_model_features(model, params: ModelGroupParams) -> ModelFeatures:
    lines = model_lines(model)
    V = np.asarray(model.vertices, float)
    diffs = V[:, None, :] - V[None, :, :]
    diameter = float(np.sqrt((diffs**2).sum(-1)).max()) if len(V) > 1 else 1.0
    c = V - V.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    L = lines.p
    length = np.linalg.norm(L[:, 1] - L[:, 0], axis=1)
    use = length >= params.min_line_fraction * diameter
    idx = np.flatnonzero(use)
    ends = L[idx]
    vtx = lines.vertex[idx]
    ant = lines.antenna[idx]
    n = len(idx)
    dirs = (ends[:, 1] - ends[:, 0]) / length[idx][:, None]
    sets: dict[str, GroupSet] = {}
    # junctions: lines sharing an end vertex (or ends within 1 mm), not antennae
    junc, corners = [], []
    min_sin = np.sin(np.deg2rad(params.min_junction_angle_deg))
    for a in range(n):
        for b in range(a + 1, n):
            if ant[a] or ant[b]:
                continue
            if np.linalg.norm(np.cross(dirs[a], dirs[b])) < min_sin:
                continue
            for ea in (0, 1):
                for eb in (0, 1):
                    same = (
                        vtx[a, ea] == vtx[b, eb] or np.linalg.norm(ends[a, ea] - ends[b, eb]) < 1e-3
                    )
                    if same:
                        junc.append((a, ea, b, eb))
                        corners.append(ends[a, ea])
    chains = _chains(n, junc)
    sets.update(_chain_sets(ends, np.array(corners).reshape(-1, 3), chains, 3, params.planar_tol))
    # parallel pairs
    pts, mem = [], []
    cos_par = np.cos(np.deg2rad(params.parallel_angle_deg))
    for a in range(n):
        for b in range(a + 1, n):
            if ant[a] or ant[b]:
                continue
            cs = dirs[a] @ dirs[b]
            if abs(cs) < cos_par:
                continue
            eb = ends[b] if cs > 0 else ends[b][::-1]
            mid_a = ends[a].mean(axis=0)
            off = ends[b].mean(axis=0) - mid_a
            sep = np.linalg.norm(off - (off @ dirs[a]) * dirs[a])
            shorter = min(length[idx[a]], length[idx[b]])
            pa = (ends[a] - mid_a) @ dirs[a]
            pb = (ends[b] - mid_a) @ dirs[a]
            overlap = min(pa.max(), pb.max()) - max(pa.min(), pb.min())
            if (
                sep > params.parallel_min_sep * shorter
                and overlap > params.parallel_min_overlap * shorter
            ):
                pts.append([ends[a, 0], ends[a, 1], eb[0], eb[1]])
                mem.append([a, b])
    sets["parallel"] = _make_set("parallel", pts, mem, 3, params.planar_tol)
    # proximity pairs: antenna base near a mount line
    pts, mem = [], []
    body_c = V.mean(axis=0)
    for a in np.flatnonzero(ant):
        # the base is the antenna end nearer to the body centre
        base = int(np.argmin(np.linalg.norm(ends[a] - body_c, axis=1)))
        for m in range(n):
            if ant[m]:
                continue
            dist = _point_segment_distance(ends[a, base], ends[m, 0], ends[m, 1])
            if dist > params.proximity_m:
                continue
            em = int(np.argmin(np.linalg.norm(ends[m] - ends[a, base], axis=1)))
            pts.append([ends[a, base], ends[a, 1 - base], ends[m, em], ends[m, 1 - em]])
            mem.append([a, m])
    sets["proximity"] = _make_set("proximity", pts, mem, 3, params.planar_tol)
    # member indices -> model line indices
    sets = {
        k: GroupSet(
            k,
            g.points,
            idx[g.members] if g.members.size else g.members,
            g.planar,
            g.extent,
            g.extent2,
        )
        for k, g in sets.items()
    }
    scale = 2.0 / np.sqrt(len(V))
    sym_c, syms = model_symmetries(model)
    body_c, body_rot = box_rotations(model, syms)
    return ModelFeatures(
        lines=lines,
        groups=FeatureGroups(sets),
        diameter_m=diameter,
        extent2_m=float(sv[1] * scale) if len(sv) > 1 else 0.0,
        centroid_m=V.mean(axis=0),
        symmetry_centre_m=sym_c,
        symmetries=syms,
        body_centre_m=body_c,
        body_rotations=body_rot,
    )


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def model_features(model, params: ModelGroupParams = ModelGroupParams()) -> ModelFeatures:
    """Model lines and groups of `model` (a Wireframe), computed once per model and cached."""
    key = (id(model), params)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is model:
        _CACHE.move_to_end(key)
        return hit[1]
    feats = _compute_model_features(model, params)
    _CACHE[key] = (model, feats)
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return feats


def model_groups(model, params: ModelGroupParams = ModelGroupParams()) -> FeatureGroups:
    """Feature groups of the model (cached, see `model_features`)."""
    return model_features(model, params).groups
