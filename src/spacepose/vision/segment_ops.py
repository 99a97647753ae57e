"""Line segments of the pose initialization's image processing (`edges.detect_segments`, steps 4
and 5): the probabilistic Hough transform, merging of duplicate / collinear segments, the
sub-pixel refit across the gradient, extension along it, the quiet-side texture test and the
interior lines of regular parallel families (solar-cell grids)."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def side_texture(seg: np.ndarray, smooth: np.ndarray, offset_px: float) -> np.ndarray:
    """Intensity std (N,) along the quieter side of each segment (samples `offset_px` to either
    side over the central 70 % of its length): low for an edge of a uniform face or against
    space, high for a cloud boundary (texture on both sides)."""
    if len(seg) == 0:
        return np.zeros(0)
    dirs, _ = _seg_geometry(seg)
    nrm = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    fr = np.linspace(0.15, 0.85, 9)
    P = seg[:, None, :2] + fr[None, :, None] * (seg[:, None, 2:] - seg[:, None, :2])
    off = offset_px * nrm[:, None, :]
    sm = smooth.astype(np.float32)
    side_a = _bilinear(sm, (P + off)[..., 0], (P + off)[..., 1])
    side_b = _bilinear(sm, (P - off)[..., 0], (P - off)[..., 1])
    return np.minimum(side_a.std(axis=1), side_b.std(axis=1))


def _hough(binary: np.ndarray, min_len: float, max_gap: float, offset) -> np.ndarray:
    votes = int(max(6, round(0.5 * min_len)))
    lines = cv2.HoughLinesP(
        binary, 1.0, np.pi / 360.0, votes, minLineLength=float(min_len), maxLineGap=float(max_gap)
    )
    if lines is None:
        return np.zeros((0, 4))
    seg = lines.reshape(-1, 4).astype(float)
    seg[:, [0, 2]] += offset[0]
    seg[:, [1, 3]] += offset[1]
    return seg


def _seg_geometry(seg: np.ndarray):
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    dirs = d / np.maximum(length, 1e-12)[:, None]
    return dirs, length


def merge_segments(
    seg: np.ndarray, angle_tol_rad: float, dist_tol_px: float, gap_tol_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Merge duplicate / overlapping / collinear segments (N, 4).

    Two segments are linked when their directions differ by less than `angle_tol_rad`, every
    end-point of each lies within `dist_tol_px` of the other's line, and the gap between their
    extents along the line is below `gap_tol_px`. Linked components (transitively) are replaced
    by one segment: the length-weighted mean line, spanning the extreme end-point projections.
    Returns (merged segments (M, 4), component label (N,) of every input segment).
    """
    n = len(seg)
    if n <= 1:
        return seg.copy(), np.zeros(n, int)
    dirs, length = _seg_geometry(seg)
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    p1, p2 = seg[:, :2], seg[:, 2:]
    cos = np.abs(dirs @ dirs.T)
    # distance of j's end-points to line i: |n_i . (p_j - p1_i)|
    off1 = np.abs(np.einsum("ik,ijk->ij", normals, p1[None, :, :] - p1[:, None, :]))
    off2 = np.abs(np.einsum("ik,ijk->ij", normals, p2[None, :, :] - p1[:, None, :]))
    dist = np.maximum(off1, off2)  # [i, j]: j's end-points to line i
    # the shorter segment's end-points against the longer one's line (a short fragment's own
    # line is too uncertain to test the long segment's far end against)
    dist = np.where(length[:, None] >= length[None, :], dist, dist.T)
    # extents along the direction of the longer of the two
    a1 = np.einsum("ik,ijk->ij", dirs, p1[None, :, :] - p1[:, None, :])
    a2 = np.einsum("ik,ijk->ij", dirs, p2[None, :, :] - p1[:, None, :])
    lo_j, hi_j = np.minimum(a1, a2), np.maximum(a1, a2)
    gap_i = np.maximum(lo_j - length[:, None], -hi_j)  # gap between [0, L_i] and [lo_j, hi_j]
    longer = length[:, None] >= length[None, :]
    gap = np.where(longer, gap_i, gap_i.T)
    short = np.minimum(length[:, None], length[None, :])
    tol = np.maximum(angle_tol_rad, 2.0 * np.arctan(dist_tol_px / np.maximum(short, 1e-9)))
    link = (cos > np.cos(np.minimum(tol, np.deg2rad(10.0)))) & (dist < dist_tol_px)
    link &= gap < gap_tol_px
    np.fill_diagonal(link, False)
    ncomp, labels = connected_components(coo_matrix(link), directed=False)
    if ncomp == n:
        return seg.copy(), labels
    # component lines: total least squares through all member end-points (weighted by length)
    wsum = np.bincount(labels, 2.0 * length, ncomp)
    P = np.vstack([p1, p2])
    lab2 = np.concatenate([labels, labels])
    w2 = np.concatenate([length, length])
    cmid = (
        np.column_stack(
            [np.bincount(lab2, w2 * P[:, 0], ncomp), np.bincount(lab2, w2 * P[:, 1], ncomp)]
        )
        / np.maximum(wsum, 1e-12)[:, None]
    )
    dP = P - cmid[lab2]
    cxx = np.bincount(lab2, w2 * dP[:, 0] ** 2, ncomp)
    cyy = np.bincount(lab2, w2 * dP[:, 1] ** 2, ncomp)
    cxy = np.bincount(lab2, w2 * dP[:, 0] * dP[:, 1], ncomp)
    theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    cdir = np.column_stack([np.cos(theta), np.sin(theta)])
    d_lab = cdir[labels]
    t1 = np.sum((p1 - cmid[labels]) * d_lab, axis=1)
    t2 = np.sum((p2 - cmid[labels]) * d_lab, axis=1)
    tmin = np.full(ncomp, np.inf)
    tmax = np.full(ncomp, -np.inf)
    np.minimum.at(tmin, labels, np.minimum(t1, t2))
    np.maximum.at(tmax, labels, np.maximum(t1, t2))
    out = np.column_stack([cmid + cdir * tmin[:, None], cmid + cdir * tmax[:, None]])
    return out, labels


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = img.shape
    u = np.clip(u, 0.0, w - 1.001)
    v = np.clip(v, 0.0, h - 1.001)
    u0 = u.astype(np.int32)
    v0 = v.astype(np.int32)
    fu = u - u0
    fv = v - v0
    a = img[v0, u0]
    b = img[v0, u0 + 1]
    c = img[v0 + 1, u0]
    d = img[v0 + 1, u0 + 1]
    return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv


def refine_segments(
    seg: np.ndarray,
    mag: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    level: float,
    radius_px: float,
    step_px: float = 1.0,
    max_samples: int = 160,
    return_rms: bool = False,
):
    """Sub-pixel refit of segments (N, 4) to the gradient maximum across them.

    Samples along each segment; at each sample the gradient magnitude is searched across the
    segment within +-radius_px (bilinear, parabolic peak); samples whose peak is below `level`
    or whose gradient is not across the segment are rejected. A weighted total-least-squares
    line through the accepted peaks replaces the segment's line (end-points projected on it).
    Returns (refined segments, support fraction (N,), mean peak gradient (N,)) and, with
    `return_rms`, the RMS distance (N,) of the accepted peaks to the fitted line (straightness).
    """
    n = len(seg)
    if n == 0:
        return seg.copy(), np.zeros(0), np.zeros(0)
    dirs, length = _seg_geometry(seg)
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    ns = np.clip(np.ceil(length / step_px).astype(int), 3, max_samples)
    sid = np.repeat(np.arange(n), ns)
    start = np.concatenate([[0], np.cumsum(ns)[:-1]])
    k = np.arange(sid.size) - start[sid]
    frac = (k + 0.5) / ns[sid]
    base = seg[sid, :2] + (seg[sid, 2:] - seg[sid, :2]) * frac[:, None]
    offs = np.arange(-radius_px, radius_px + 1e-9, 0.5)
    nrm = normals[sid]
    pu = base[:, 0:1] + nrm[:, 0:1] * offs[None, :]
    pv = base[:, 1:2] + nrm[:, 1:2] * offs[None, :]
    # signed derivative across the segment: one polarity per segment (a thin bright line has
    # two edges of opposite polarity; a straight edge has one)
    dn = _bilinear(gx, pu, pv) * nrm[:, 0:1] + _bilinear(gy, pu, pv) * nrm[:, 1:2]  # (S, O)
    pos = dn.max(axis=1)
    neg = (-dn).max(axis=1)
    pol = np.where(np.bincount(sid, pos, n) >= np.bincount(sid, neg, n), 1.0, -1.0)
    prof = np.maximum(dn * pol[sid][:, None], 0.0)
    j = np.argmax(prof, axis=1)
    jc = np.clip(j, 1, len(offs) - 2)
    rows = np.arange(len(j))
    fm, f0, fp = prof[rows, jc - 1], prof[rows, jc], prof[rows, jc + 1]
    denom = fm - 2 * f0 + fp
    delta = np.where(np.abs(denom) > 1e-9, 0.5 * (fm - fp) / np.where(denom == 0, 1, denom), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    interior = (j > 0) & (j < len(offs) - 1)
    off = offs[jc] + delta * 0.5
    peak = prof[rows, j]
    pts = base + nrm * off[:, None]
    gxs = _bilinear(gx, pts[:, 0], pts[:, 1])
    gys = _bilinear(gy, pts[:, 0], pts[:, 1])
    gn = np.hypot(gxs, gys)
    across = np.abs(gxs * nrm[:, 0] + gys * nrm[:, 1]) > 0.8 * np.maximum(gn, 1e-9)
    ok = interior & (peak >= level) & across
    # trim every segment to its longest supported run (gaps up to ~8% of its samples): Hough
    # lines with large gap tolerance can bridge separate structures
    first = np.zeros(n, int)
    last = ns - 1
    for i in range(n):
        oki = np.flatnonzero(ok[start[i] : start[i] + ns[i]])
        if len(oki) < 2:
            continue
        brk = np.flatnonzero(np.diff(oki) > max(2, int(np.ceil(0.08 * ns[i]))))
        lo = np.r_[0, brk + 1]
        hi = np.r_[brk, len(oki) - 1]
        b = int(np.argmax(oki[hi] - oki[lo]))
        first[i], last[i] = oki[lo[b]], oki[hi[b]]
    inrun = (k >= first[sid]) & (k <= last[sid])
    span = (last - first + 1).astype(float)
    ok &= inrun
    wgt = np.where(ok, peak, 0.0)
    support = np.bincount(sid, ok.astype(float), n) / span
    strength = np.bincount(sid, wgt, n) / np.maximum(np.bincount(sid, ok.astype(float), n), 1)
    # weighted TLS per segment
    sw = np.bincount(sid, wgt, n)
    good = (sw > 0) & (np.bincount(sid, ok.astype(float), n) >= 3)
    sw_safe = np.where(sw > 0, sw, 1.0)
    mu = np.column_stack(
        [np.bincount(sid, wgt * pts[:, 0], n), np.bincount(sid, wgt * pts[:, 1], n)]
    )
    mu /= sw_safe[:, None]
    d = pts - mu[sid]
    cxx = np.bincount(sid, wgt * d[:, 0] ** 2, n)
    cyy = np.bincount(sid, wgt * d[:, 1] ** 2, n)
    cxy = np.bincount(sid, wgt * d[:, 0] * d[:, 1], n)
    theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # principal direction
    # residual across the fitted line (smallest principal variance): straightness
    tr_ = cxx + cyy
    det_ = cxx * cyy - cxy**2
    lam_min = 0.5 * tr_ - np.sqrt(np.maximum(0.25 * tr_**2 - det_, 0.0))
    rms = np.sqrt(np.maximum(lam_min, 0.0) / sw_safe)
    ndir = np.column_stack([np.cos(theta), np.sin(theta)])
    ndir *= np.where(np.sum(ndir * dirs, axis=1) < 0, -1.0, 1.0)[:, None]
    a_end = seg[:, :2] + (seg[:, 2:] - seg[:, :2]) * (first / ns)[:, None]
    b_end = seg[:, :2] + (seg[:, 2:] - seg[:, :2]) * ((last + 1) / ns)[:, None]
    t1 = np.sum((a_end - mu) * ndir, axis=1)
    t2 = np.sum((b_end - mu) * ndir, axis=1)
    new = np.column_stack([mu + ndir * t1[:, None], mu + ndir * t2[:, None]])
    # do not let a refit swing a segment far from its Hough line
    moved = np.maximum(
        np.hypot(*(new[:, :2] - seg[:, :2]).T), np.hypot(*(new[:, 2:] - seg[:, 2:]).T)
    )
    trimmed = (first > 0) | (last < ns - 1)
    moved_line = np.abs(np.sum((new[:, :2] - seg[:, :2]) * normals, axis=1))
    moved_line = np.maximum(moved_line, np.abs(np.sum((new[:, 2:] - seg[:, :2]) * normals, axis=1)))
    accept = good & (np.where(trimmed, moved_line, moved) < 2.0 * radius_px + 1.0)
    out = np.where(accept[:, None], new, seg)
    rms = np.where(good, rms, np.inf)
    if return_rms:
        return out, support, strength, rms
    return out, support, strength


def extend_segments(
    seg: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    level: float,
    max_px: float,
    radius_px: float = 1.5,
    cos_across: float = 0.5,
) -> np.ndarray:
    """Extend segments (N, 4) at both ends along their lines while the gradient across the line
    (same polarity as the segment's middle, above `level`, within +-radius_px) continues, by at
    most `max_px` (blur and Hough rounding shorten edges near corners)."""
    n = len(seg)
    if n == 0 or max_px < 1:
        return seg.copy()
    dirs, length = _seg_geometry(seg)
    nrm = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    g_mid = _bilinear(gx, mid[:, 0], mid[:, 1]) * nrm[:, 0]
    g_mid += _bilinear(gy, mid[:, 0], mid[:, 1]) * nrm[:, 1]
    pol = np.sign(g_mid)
    pol[pol == 0] = 1.0
    steps = np.arange(1.0, max_px + 1e-9, 1.0)
    offs = np.arange(-radius_px, radius_px + 1e-9, 0.5)
    out = seg.copy()
    for end, sgn in ((0, -1.0), (1, 1.0)):
        base = seg[:, 2 * end : 2 * end + 2]
        P = base[:, None, :] + sgn * steps[None, :, None] * dirs[:, None, :]  # (N, S, 2)
        Q = P[:, :, None, :] + offs[None, None, :, None] * nrm[:, None, None, :]  # (N, S, O, 2)
        gxs = _bilinear(gx, Q[..., 0], Q[..., 1])
        gys = _bilinear(gy, Q[..., 0], Q[..., 1])
        dn = (gxs * nrm[:, None, None, 0] + gys * nrm[:, None, None, 1]) * pol[:, None, None]
        gn = np.hypot(gxs, gys)
        ok = ((dn >= level) & (dn >= cos_across * gn)).any(axis=2)  # (N, S)
        run = np.cumprod(ok, axis=1).sum(axis=1)  # consecutive steps from the end
        out[:, 2 * end : 2 * end + 2] = base + sgn * run[:, None] * dirs
    return out


def texture_families(
    seg: np.ndarray,
    angle_tol_rad: float,
    max_spacing_px: float,
    min_run: int = 5,
    max_ratio: float = 1.7,
    same_px: float = 2.0,
) -> np.ndarray:
    """Mask (N,) of segments inside a regular family of parallel lines (solar-cell grids).

    For each segment, the segments within `angle_tol_rad` of its direction that overlap it
    side by side are ordered by their offset across it (offsets within `same_px` are one line).
    A run of at least `min_run` lines whose consecutive spacings are below `max_spacing_px` and
    within a factor `max_ratio` of each other is a texture family: its interior lines are
    flagged, the two outermost lines (the boundary of the textured area) are kept.
    """
    n = len(seg)
    flag = np.zeros(n, bool)
    if n < min_run:
        return flag
    dirs, length = _seg_geometry(seg)
    normals = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    cos = np.abs(dirs @ dirs.T)
    par = cos > np.cos(angle_tol_rad)
    for i in range(n):
        js = np.flatnonzero(par[i])
        if len(js) < min_run:
            continue
        # overlap along the direction with segment i
        a1 = (seg[js, :2] - mid[i]) @ dirs[i]
        a2 = (seg[js, 2:] - mid[i]) @ dirs[i]
        lo = np.maximum(np.minimum(a1, a2), -0.5 * length[i])
        hi = np.minimum(np.maximum(a1, a2), 0.5 * length[i])
        js = js[(hi - lo) > 0.3 * np.minimum(length[js], length[i])]
        if len(js) < min_run:
            continue
        off = (mid[js] - mid[i]) @ normals[i]
        order = np.argsort(off)
        off_s = off[order]
        # unique offsets (lines), with the segments of each
        line_id = np.concatenate([[0], np.cumsum(np.diff(off_s) > same_px)])
        starts = np.flatnonzero(np.r_[True, np.diff(line_id) > 0])
        lines_off = off_s[starts]
        if len(lines_off) < min_run:
            continue
        gaps = np.diff(lines_off)
        ok_gap = gaps < max_spacing_px
        ratio = np.maximum(gaps[1:], gaps[:-1]) / np.maximum(np.minimum(gaps[1:], gaps[:-1]), 1e-9)
        regular = ok_gap[1:] & ok_gap[:-1] & (ratio < max_ratio)  # interior line k+1 regular
        # runs of regular interior lines: a run of r interior lines spans r + 2 lines
        run = np.zeros(len(lines_off), bool)
        k = 0
        while k < len(regular):
            if not regular[k]:
                k += 1
                continue
            e = k
            while e + 1 < len(regular) and regular[e + 1]:
                e += 1
            if (e - k + 1) + 2 >= min_run:
                run[k + 1 : e + 2] = True  # interior lines of the family
            k = e + 1
        my_line = line_id[np.flatnonzero(js[order] == i)[0]]
        if run[my_line]:
            flag[i] = True
    return flag


# ---------------------------------------------------------------------------------------------
# the detector


def _or_by_label(flags: np.ndarray, labels: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n, np.int64)
    np.bitwise_or.at(out, labels, flags.astype(np.int64))
    return out
