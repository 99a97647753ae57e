"""Pose initialization from a single image (Sharma & D'Amico, "Pose initialization"; Sharma,
Ventura & D'Amico, JSR 2018): image processing -> feature groups -> hypotheses -> PnP ->
scoring -> refinement of the best few -> selection by score.

    from spacepose.vision import initialize_pose
    est = initialize_pose(image, load_camera("prisma"), load_wireframe("tango"))
    est.q_c_t, est.t_c, est.reprojection_error_px, est.timings

Pipeline (image quantities in ideal pixels: the image is rectified first when the camera has
distortion):

1. `edges.detect_segments`: WGE, ROI, Sobel/Hough + Canny/Hough streams, merging, refit.
2. `groups.image_groups` and the cached `groups.model_features` (groups, symmetries).
3. Hypotheses: every image group is paired with every model group of the same kind, in every
   admissible end-point ordering (`groups.orderings`), after a size test against the range prior
   (`InitParams.range_m`): an image group is too large/small for a model group when no range in
   the prior can project it at that size. Each hypothesis is solved on undistorted normalised
   points with IPPE (planar model groups, both solutions), SQPnP (4 points) or EPnP (5 points).
   Solutions outside the range prior or whose model centre projects outside the ROI are dropped.
4. Ranking, vectorised over all solutions: (A) oriented chamfer cost of the back-face-culled
   model edges in orientation-binned distance transforms of the detected segments; (B) for the
   best `n_prescreen`, a light coverage of the detected segments near the projected target;
   (C) for the best `n_coverage`, the F1 of chamfer fit and a texture-aware coverage (detected
   edges inside the projected target that no model edge explains are surface texture and do
   not count). Near-duplicate poses are suppressed.
5. The best `n_refine` (the paper refines five; 8 by default) are refined by Gauss-Newton /
   Levenberg-Marquardt (Huber weights) on point-to-line distances of the visible model edges
   (hidden-line removal: `models.visible_segments`; antennae as their two silhouette lines) to
   the associated detected lines, with a shrinking association gate (pose steps [dt, dw], left
   perturbation in camera axes: docs/conventions.md). The best `n_alternatives`
   are also re-tried under the model's approximate symmetries and the weak-perspective mirror
   flip. Each candidate is scored (`score_pose`): F1 of the visible-model-edge inlier fraction
   and the coverage, RMS reprojection error. The highest score wins.
6. Whole-image verification (`verify`, docs/pose_init.md): the best refined candidates are
   fitted by a robust (Tukey) LM to all Canny edge pixels near the projected model and scored
   on the whole image (oriented dense-edge evidence minus clutter probes) times the segment
   coverage; multi-starts and symmetric alternatives are verified too. When that gives no
   answer (it would be refused), or always with space behind the target
   (`InitParams.view_check_dark`: the scan's poses are the answer's rivals), the view-sphere
   scan (`view_scan`: 2880 rotations scanned over a few target centres and depths on a coarse
   level) adds candidates to the verified pool. The winner carries a
   confidence (score and margin over the best different answer), the 6x6 covariance of the
   dense fit and the ranked alternatives (flips flagged).
7. NoPoseFound when the image is blank, saturated or noise, the target runs out of the frame,
   there are too few segments/groups, no candidate survives, or the winner is not credible
   (score, verification or confidence below the thresholds; its own fit's covariance looser
   than the success tolerance; with `n_verify = 0` the paper's thresholds on reprojection
   error, inlier fraction, coverage, F1: `init_decision.refusal_reasons`). `AmbiguousPose` (a
   NoPoseFound) when the winner and its flip score alike and the pair is confident against
   every other pose (`InitParams.pair_min_confidence`).

This module holds the search and the verification (steps 1-6 put together); the parts are
`init_params` (InitParams), `init_features` (model samples, distance transforms, chamfer and
coverage scores), `init_refine` (PnP, the segment refinement, `score_pose`, the dense fit),
`view_scan` (the view-sphere fallback), `init_decision` (pairwise test, confidence, verdict)
and `pose_estimate` (PoseCandidate, PoseEstimate).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import threadpool_limits

from ..camera import Camera, project_ideal
from ..errors import AmbiguousPose, InputError, NoPoseFound
from ..models import Wireframe
from .edges import (
    REF_DIAG_PX,
    ImageSizeError,
    Segments,
    check_image_size,
    detect_segments,
    load_image,
)
from .groups import image_groups, model_features, symmetric_pose
from .image_io import stretch_dark
from .init_decision import (
    BODY_RIVAL_SOURCE,
    MIRROR_SOURCE,
    _fallback_accepted,
    _verdict,
    pair_candidate,
    refusal_reasons,
)
from .init_features import (
    _cheap_scores,
    _coverage,
    _coverage_lite,
    _culled_projected_edges,
    _f_beta,
    _image_data,
    _ImageData,
    _interior_mask,
    _model_samples,
    _region_inhomogeneity,
)
from .init_params import InitParams
from .init_refine import (
    _axis_rotation,
    _dense_candidate,
    _final_score,
    _generate,
    _refine,
    _solve_hypotheses,
    score_pose,
)
from .pose_estimate import PoseCandidate, PoseEstimate, _pose_distance, alternative_dict
from .silhouette import bright_region, dark_where_lit, major_components, unexplained_bright
from .silhouette_scan import border_dark
from .verify import (
    EdgeEvidence,
    _sample_evidence,
    build_evidence,
    refine_dense,
    verification_score,
)
from .view_scan import _view_scan_candidates

__all__ = [
    "ImageSizeError",
    "InitParams",
    "PoseCandidate",
    "PoseEstimate",
    "initialize_pose",
]


def _dim_target_present(img: np.ndarray, params: InitParams) -> bool:
    """A dim (back-lit, far, short exposure) target in an otherwise dark frame: enough pixels
    stand `dim_sigma` noise sigmas (MAD of the frame) above the median, in a compact region
    (the global intensity spread of such a frame is tiny, yet the target is there)."""
    sub = img[::2, ::2]
    med = float(np.median(sub))
    sig = max(1.4826 * float(np.median(np.abs(sub - med))), 0.5)
    bright = img > med + params.dim_sigma * sig
    n = int(np.count_nonzero(bright))
    scale2 = img.size / (752.0 * 580.0)
    if n < params.dim_min_pixels * scale2:
        return False
    vv, uu = np.nonzero(bright)
    box = (np.percentile(uu, 95) - np.percentile(uu, 5) + 1) * (
        np.percentile(vv, 95) - np.percentile(vv, 5) + 1
    )
    return bool(box < 0.25 * img.size)


def _check_image(img: np.ndarray, segments: Segments, params: InitParams):
    st = segments.stats
    if st["saturated_fraction"] > params.saturated_fraction:
        raise NoPoseFound(
            f"saturated image: {100 * st['saturated_fraction']:.0f}% of the pixels at >= 250"
        )
    if st["gradient_max"] < 4.0 or (
        st["intensity_std"] < params.blank_std and not _dim_target_present(img, params)
    ):
        raise NoPoseFound(
            f"blank image: intensity std {st['intensity_std']:.2f}, max gradient "
            f"{st['gradient_max']:.1f} (no target visible)"
        )
    if st.get("occupancy_high", 0.0) > params.noise_occupancy:
        raise NoPoseFound(
            f"no compact target: strong gradients spread over {100 * st['occupancy_high']:.0f}% "
            "of the image (noise or texture everywhere)"
        )
    if st.get("border_contact", 0.0) > params.max_border_contact:
        if st.get("roi_mode") == "straight":  # a cluttered frame (`edges.detect_segments`)
            raise NoPoseFound(
                "target not isolated from the background: the straight-line evidence of a "
                f"cluttered frame reaches {round(4 * st['border_contact'])} sides of the image "
                "(the Earth behind the target, or a target larger than the frame)"
            )
        raise NoPoseFound(
            f"target extends beyond the frame: the region of interest runs along the image border "
            f"over {100 * st['border_contact']:.0f}% of its perimeter"
        )
    if len(segments) < params.min_segments:
        raise NoPoseFound(
            f"too few line segments: {len(segments)} detected (need {params.min_segments})"
        )


@dataclass
class _Search:
    """Intermediate results of one search (exposed for diagnostics and tests)."""

    segments: Segments
    groups: object
    image: _ImageData
    R: np.ndarray  # (H, 3, 3) admissible hypothesis poses
    t: np.ndarray  # (H, 3)
    kind: list  # (H,) group kind
    cheap: np.ndarray  # (H,) chamfer cost (lower is better)
    top: np.ndarray  # indices re-scored with coverage
    combined: np.ndarray  # their combined cheap score (higher is better)
    chosen: list  # indices refined
    candidates: list  # refined PoseCandidates (best first)
    hypotheses_tried: int
    timings: dict
    evidence: EdgeEvidence | None = None  # dense edge evidence of the verification


def _search(img: np.ndarray, camera: Camera, model: Wireframe, params: InitParams) -> _Search:
    t_start = time.perf_counter()
    h, w = img.shape
    scale = float(np.hypot(w, h)) / REF_DIAG_PX

    # ---- 1. image processing
    segments = detect_segments(img, camera, params.edges)
    _check_image(img, segments, params)
    groups, _ = image_groups(segments, params.image_groups, scale)
    feats = model_features(model, params.model_groups)
    imd = _image_data(segments, camera, params, scale)
    t_img = time.perf_counter()

    # ---- 2. hypotheses
    blocks = _generate(groups, feats, imd, params, camera.fx)
    if not blocks:
        raise NoPoseFound(
            f"no feature-group hypotheses: image groups {groups.counts()} "
            f"(segments: {len(segments)})"
        )
    pri = np.concatenate([b[4] for b in blocks])
    n_total = len(pri)
    order = np.argsort(-pri, kind="stable")[: params.max_hypotheses]
    offs = np.concatenate([[0], np.cumsum([len(b[1]) for b in blocks])])
    Kinv = np.linalg.inv(camera.K)
    Rs, ts, hk = [], [], []
    for bi, (_kind, ipts, mpts, planar, _pri) in enumerate(blocks):
        sel = order[(order >= offs[bi]) & (order < offs[bi + 1])] - offs[bi]
        if len(sel) == 0:
            continue
        xn = np.einsum("ij,hkj->hki", Kinv[:2, :2], ipts[sel]) + Kinv[:2, 2]
        R, t, _ = _solve_hypotheses(
            np.ascontiguousarray(xn), np.ascontiguousarray(mpts[sel]), planar[sel]
        )
        Rs.append(R)
        ts.append(t)
        hk.append(np.full(len(R), bi))
    R = np.concatenate(Rs)
    t = np.concatenate(ts)
    kind_of = np.concatenate(hk)
    tried = int(min(n_total, params.max_hypotheses))
    # admissibility: range prior, model centre inside the (padded) ROI
    zlo = params.range_m[0] * (1.0 - params.range_slack)
    zhi = params.range_m[1] * (1.0 + params.range_slack)
    ok = (t[:, 2] > zlo) & (t[:, 2] < zhi)
    c_uv = project_ideal(camera.K, np.einsum("hij,j->hi", R, feats.centroid_m) + t)
    u0, v0, u1, v1 = segments.roi
    mu, mv = 0.15 * (u1 - u0), 0.15 * (v1 - v0)
    ok &= (c_uv[:, 0] > u0 - mu) & (c_uv[:, 0] < u1 + mu)
    ok &= (c_uv[:, 1] > v0 - mv) & (c_uv[:, 1] < v1 + mv)
    R, t, kind_of = R[ok], t[ok], kind_of[ok]
    if len(R) == 0:
        raise NoPoseFound(
            f"no admissible hypothesis among {tried} (range prior {params.range_m} m, "
            f"ROI {segments.roi})"
        )
    ms = _model_samples(model, params.n_model_samples)
    cheap = _cheap_scores(ms, imd, R, t)
    # stage B: a light, vectorised image->model coverage for the best of the chamfer ranking
    pre = np.argsort(cheap)[: params.n_prescreen]
    cov_lite = _coverage_lite(ms, imd, R[pre], t[pre], params.inlier_px * scale * 1.5)
    fit = 1.0 - cheap[pre]
    f1 = _f_beta(fit, cov_lite, imd.beta)
    # stage C: coverage with the target's interior (texture) left out, for the best of stage B
    top = pre[np.argsort(-f1)[: params.n_coverage]]
    comb = np.empty(len(top))
    tol_cov = params.inlier_px * scale * 1.5
    for n, k in enumerate(top):
        e1, e2 = _culled_projected_edges(ms, camera.K, R[k], t[k])
        interior = _interior_mask(model, camera.K, R[k], t[k], imd, 2.0 * tol_cov)
        cov = _coverage(imd, e1, e2, tol_cov, interior, params.outside_penalty)
        fit = 1.0 - cheap[k]
        comb[n] = _f_beta(fit, cov, imd.beta)
        if params.region_weight > 0 and params.region_in_ranking:
            comb[n] *= 1.0 - params.region_weight * _region_inhomogeneity(
                model, imd, R[k], t[k], 4.0 * scale
            )
    ranked = top[np.argsort(-comb)]
    # non-maximum suppression of near-identical poses
    chosen: list[int] = []
    for k in ranked:
        dists = [_pose_distance(R[k], t[k], R[c], t[c]) for c in chosen]
        if all(a > np.deg2rad(8.0) or d > 0.08 for a, d in dists):
            chosen.append(int(k))
        if len(chosen) >= params.n_refine:
            break
    t_hyp = time.perf_counter()

    # ---- 3. refinement of the best few
    cands = []
    for k in chosen:
        Rr, tr, _ = _refine(model, camera, imd, R[k].copy(), t[k].copy(), params)
        if not (np.all(np.isfinite(Rr)) and np.all(np.isfinite(tr)) and zlo <= tr[2] <= zhi):
            continue
        cands.append(
            score_pose(model, camera, imd, Rr, tr, params, blocks[kind_of[k]][0], cheap[k])
        )
    cands.sort(key=lambda c: (-c.score, c.reprojection_error_px))
    # symmetric alternatives of the best few: the body and panel look (nearly) the same under the
    # model's symmetries, and under weak perspective a mirror-symmetric solid has a second pose
    # with the same image (depth reflection about the line of sight + model mirror)
    if feats.symmetries and params.n_alternatives > 0:
        c_t = feats.symmetry_centre_m
        extra = []
        for cand in cands[: params.n_alternatives]:
            for A, proper in feats.symmetries:
                Ra, ta = symmetric_pose(cand.R_c_t, cand.t_c, A, proper, c_t)
                known = cands + extra
                if any(
                    (lambda d: d[0] < np.deg2rad(5.0) and d[1] < 0.05)(
                        _pose_distance(Ra, ta, c.R_c_t, c.t_c)
                    )
                    for c in known
                ):
                    continue
                Rr, tr, _ = _refine(model, camera, imd, Ra, ta, params)
                if np.all(np.isfinite(Rr)) and np.all(np.isfinite(tr)) and zlo <= tr[2] <= zhi:
                    extra.append(score_pose(model, camera, imd, Rr, tr, params, cand.kind + "+sym"))
        cands = sorted(cands + extra, key=lambda c: (-c.score, c.reprojection_error_px))
    t_ref = time.perf_counter()
    ev = None
    t_view = 0.0
    if params.n_verify > 0 and cands:
        smooth = segments.debug["smooth"]
        ev = build_evidence(
            smooth, camera.K, imd.crop, scale, params.verify, max_scale=params.verify_max_scale
        )
        cands = _verify_candidates(model, camera, imd, ev, cands, feats, params)
        bright = None
        if params.dark_background or params.sun_c is not None:
            bright = bright_region(smooth, scale, params.verify.dark_fraction)
            cands = _silhouette_consistent(model, camera, bright, cands, params, scale)
        ev_full = None
        if cands and scale > params.verify_max_scale:
            # fine level: polish the winner on the full-resolution edges (pose, covariance)
            ev_full = build_evidence(
                smooth, camera.K, imd.crop, scale, params.verify, with_dt=False
            )
            cands[0] = _polish(model, camera, imd, ev, ev_full, cands[0], params)
        space_behind = params.dark_background or border_dark(img)
        if params.n_view_refine > 0 and (
            not cands
            or cands[0].score < params.view_fallback_below
            or (params.view_check_dark and space_behind)
            or _verdict(model, camera, ev, cands, params)[4]
        ):
            # the feature groups gave no answer (it would be refused), or space is behind the
            # target and the scan's poses are the answer's rivals: search the view sphere
            t_v = time.perf_counter()
            first = cands[0] if cands else None
            dark_sky = params.n_silhouette_refine > 0 and space_behind
            view = _view_scan_candidates(
                model, camera, segments, imd, ev, feats, cands, params, dark_sky
            )
            if view:
                pool = _verify_candidates(model, camera, imd, ev, view, feats, params, cands)
                if bright is not None:
                    pool = _silhouette_consistent(model, camera, bright, pool, params, scale)
                if pool and _fallback_accepted(model, camera, ev, pool, cands, params):
                    cands = pool
            if cands and cands[0] is not first and scale > params.verify_max_scale:
                if ev_full is None:
                    ev_full = build_evidence(
                        smooth, camera.K, imd.crop, scale, params.verify, with_dt=False
                    )
                cands[0] = _polish(model, camera, imd, ev, ev_full, cands[0], params)
            t_view = time.perf_counter() - t_v
        if cands and params.border_dark_veto and not params.dark_background and space_behind:
            major = major_components(bright_region(smooth, scale, params.verify.dark_fraction))
            cands = _silhouette_consistent(model, camera, major, cands, params, scale, True)
    t_ver = time.perf_counter()
    timings = {
        "image_processing": t_img - t_start,
        "hypotheses": t_hyp - t_img,
        "refinement": t_ref - t_hyp,
        "verification": t_ver - t_ref - t_view,
        "view_sphere": t_view,
    }
    kinds = [blocks[b][0] for b in kind_of]
    return _Search(
        segments, groups, imd, R, t, kinds, cheap, top, comb, chosen, cands, tried, timings, ev
    )


def _polish(model, camera, imd, ev_coarse, ev_full, c: PoseCandidate, params: InitParams):
    """Final dense fit of one candidate at full resolution (small search ranges); its
    verification stays measured on the coarse level (comparable across image sizes)."""
    fine = replace(params.verify, search_px=params.polish_search_px)
    fit = refine_dense(model, camera, ev_full, c.R_c_t, c.t_c, fine)
    if not (np.all(np.isfinite(fit.R)) and np.all(np.isfinite(fit.t)) and fit.n_matched >= 8):
        return c
    v, parts = verification_score(model, camera, ev_coarse, fit.R, fit.t, params.verify)
    if v < c.verification - 0.05:  # the fine fit slid off: keep the coarse pose
        return c
    sc = score_pose(model, camera, imd, fit.R, fit.t, params, c.kind)
    return replace(
        sc, verification=v, verification_parts=parts, dense_rms_px=fit.rms_px,
        covariance=fit.covariance, source=c.source, score=_final_score(v, sc, params),
    )  # fmt: skip


def _silhouette_consistent(
    model, camera, bright, cands, params: InitParams, scale: float, veto: bool = False
):
    """The verified candidates, each with its `unexplained_bright` (with `dark_background`) and
    `dark_where_lit` (with `sun_c`) (`vision.silhouette`) and `silhouette_ok`: False beyond
    `max_unexplained_bright` or `max_dark_where_lit`. Those are put last (order kept
    otherwise) but stay in the list: they may not win, and as rivals they still lower the
    winner's confidence (an image that wrong poses fit nearly as well is no clearer for their
    being wrong). A quantity measured already is kept (a verified candidate merged into the
    fallback's pool).

    veto (`border_dark_veto`: the image's border band is dark, so space is behind the target):
    the unexplained test on the verified candidates without one yet, `bright` the region's
    major components, and the order kept: a veto, not a ranking (ranking by it favours the
    larger silhouettes, docs/pose_init.md)."""
    grow = params.silhouette_grow_px * scale
    unexplained = veto or params.dark_background
    sun = None if veto else params.sun_c
    out = []
    for c in cands:
        u, m, ok = c.unexplained_bright, c.dark_where_lit, c.silhouette_ok
        if veto and not np.isfinite(c.verification):
            out.append(c)
            continue
        if unexplained and np.isnan(u):
            u = unexplained_bright(bright, model, camera, c.R_c_t, c.t_c, grow)
            ok = ok and u <= params.max_unexplained_bright
        if sun is not None and np.isnan(m):
            m = dark_where_lit(bright, model, camera, c.R_c_t, c.t_c, sun, grow)
            ok = ok and m <= params.max_dark_where_lit
        out.append(replace(c, unexplained_bright=u, dark_where_lit=m, silhouette_ok=ok))
    if veto:
        return out
    return [c for c in out if c.silhouette_ok] + [c for c in out if not c.silhouette_ok]


def _verify_candidates(model, camera, imd, ev, cands, feats, params: InitParams, done=()):
    """Re-rank refined candidates by the whole-image verification after a dense robust fit;
    add multi-start perturbations and symmetric alternatives of the best few. `done`: already
    verified candidates to merge with (not re-fitted)."""
    out: list[PoseCandidate] = list(done)

    def known(R, t, tol_deg=3.0, tol_t=0.02):
        """Whether a candidate of `out` is within tol_deg and tol_t (of the range) of (R, t)."""
        if not out:
            return False
        Rs = np.stack([c.R_c_t for c in out])
        ts = np.stack([c.t_c for c in out])
        cos = (np.einsum("ij,kij->k", R, Rs) - 1.0) / 2.0  # trace(R Rk^T)
        near_t = np.linalg.norm(ts - t, axis=1) < tol_t * max(float(np.linalg.norm(t)), 1e-9)
        return bool(np.any(near_t & (cos > np.cos(np.deg2rad(tol_deg)))))

    def add(R, t, kind, source):
        if known(R, t):
            return
        c = _dense_candidate(model, camera, imd, ev, R, t, params, kind, source)
        if c is not None and not known(c.R_c_t, c.t_c):
            out.append(c)

    for c in cands[: params.n_verify]:
        add(c.R_c_t, c.t_c, c.kind, c.source or "groups")
    out.sort(key=lambda c: -c.score)
    # multi-start: the basin of the edge fit is ~10 deg; rotate the best few about the camera
    # axes and refit (recovers hypotheses that PnP put 10-25 deg off)
    ang = np.deg2rad(params.perturb_deg)
    seen = {id(c) for c in done}
    fresh = [c for c in out if id(c) not in seen]
    if not out or out[0].score >= params.perturb_below:
        fresh_perturb = []  # a credible winner: no multi-start needed
    else:
        fresh_perturb = fresh[: params.n_perturb]
    for c in fresh_perturb:
        R0, t0 = c.R_c_t, c.t_c
        centre = R0 @ feats.centroid_m + t0
        for axis in range(2):  # out-of-plane: where PnP on few points errs
            for sgn in (-1.0, 1.0):
                Rp = _axis_rotation(axis, sgn * ang) @ R0
                add(Rp, centre - Rp @ feats.centroid_m, c.kind, "perturbed")
    out.sort(key=lambda c: -c.score)
    # symmetric alternatives of the best few (model symmetries, weak-perspective mirror)
    partial = feats.partial_mirrors if params.mirror_partners else ()
    body = feats.body_rotations if params.body_flips != "off" else ()
    body_source = BODY_RIVAL_SOURCE if params.body_flips == "rival" else "body"
    if feats.symmetries or partial or body:
        c_t = feats.symmetry_centre_m
        for c in [c for c in out if id(c) not in seen][: params.n_alternatives]:
            Rb, tb = c.R_c_t, c.t_c
            maps = [(A, proper, c_t, "symmetric") for A, proper in feats.symmetries]
            if partial:
                c_lit = _lit_centre(model, camera, ev, Rb, tb, params)
                if c_lit is not None:  # rivals only (init_decision.MIRROR_SOURCE)
                    maps += [(M, False, c_lit, MIRROR_SOURCE) for M in partial]
            maps += [(A, True, feats.body_centre_m, body_source) for A in body]
            for A, proper, c0, source in maps:
                add(*symmetric_pose(Rb, tb, A, proper, c0), c.kind, source)
    out.sort(key=lambda c: (-c.score, c.reprojection_error_px))
    return out


def _lit_centre(model, camera, ev: EdgeEvidence, R, t, params: InitParams):
    """Centre (target frame) of the model edge samples of pose (R, t) that match lit image
    edges (observable, evidence > 0.5): the part of the target the image shows; None when
    fewer than 8 samples match. The plane of a partial mirror goes through it."""
    se = _sample_evidence(model, camera, ev, R, t, params.verify)
    if se is None:
        return None
    m = se.obs & (se.evid > 0.5)
    if int(m.sum()) < 8:
        return None
    w = se.S.w[m]
    return (se.S.X[m] * w[:, None]).sum(axis=0) / max(float(w.sum()), 1e-12)


def initialize_pose(
    image, camera: Camera, model: Wireframe, params: InitParams = InitParams()
) -> PoseEstimate:
    """Pose of `model` in `image` (uint8 (H, W) array or image file) seen by `camera`.

    Returns a PoseEstimate; raises NoPoseFound (with the reason) for a blank, saturated or noise
    image, a target running out of the frame, too few segments/groups, or an untrustworthy best
    pose; ImageSizeError (a NoPoseFound and an InputError) when the image size is not the
    camera's; InputError for unreadable/malformed images or a wrong camera/model type.
    """
    t_start = time.perf_counter()
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    if not isinstance(model, Wireframe):
        raise InputError(f"model must be a Wireframe, got {type(model).__name__}")
    img = load_image(image)
    check_image_size(img, camera)
    # BLAS on one thread: the search's matrix products are small and many, and OpenBLAS's
    # threads spin between them (measured: twice the CPU time of the products on 2 cores)
    with threadpool_limits(1):
        return _initialize_with_retry(img, camera, model, params, t_start)


def _initialize_with_retry(img, camera, model, params: InitParams, t_start: float):
    """`_initialize_on`, and with `dark_background` again on the dark-end stretched image."""
    try:
        return _initialize_on(img, camera, model, params, t_start)
    except NoPoseFound as exc:
        if not (params.dark_background and params.dark_stretch_dn > 0):
            raise
        first = exc
    # space behind the target: again with the shadowed faces stretched up from the sky
    try:
        return _initialize_on(
            stretch_dark(img, params.dark_stretch_dn), camera, model, params, t_start
        )
    except NoPoseFound as exc:
        if isinstance(first, AmbiguousPose):  # two poses beat none
            raise first from None
        if isinstance(exc, AmbiguousPose):
            msg = f"{first}; with the dark end stretched: {exc}"
            raise AmbiguousPose(msg, exc.hypotheses) from None
        raise NoPoseFound(f"{first}; with the dark end stretched: {exc}") from None


def _initialize_on(img, camera, model, params: InitParams, t_start: float) -> PoseEstimate:
    scale = float(np.hypot(*img.shape)) / REF_DIAG_PX
    sr = _search(img, camera, model, params)
    cands = sr.candidates
    if not cands:
        raise NoPoseFound(
            "no candidate left after refinement (diverged or outside the range prior "
            f"{params.range_m} m)"
        )
    verdict = _verdict(model, camera, sr.evidence, cands, params)
    cands, alts, rival, conf, problems = verdict
    best = cands[0]
    runner = alts[0] if alts else None
    if best.outside_fraction > params.max_outside_fraction:
        raise NoPoseFound(
            f"target mostly outside the frame: {100 * best.outside_fraction:.0f}% of the model "
            "vertices project outside the image"
        )
    problems = refusal_reasons(best, problems, params, scale)
    if problems:
        why = (
            "best hypothesis is not trustworthy: "
            + ", ".join(problems)
            + f" (after {sr.hypotheses_tried} hypotheses)"
        )
        pair = pair_candidate(best, alts, conf, params) if np.isfinite(best.verification) else None
        if pair is not None:
            flip, pair_conf = pair
            hyp = [alternative_dict(best), alternative_dict(flip, best)]
            away = hyp[1]["rotation_from_answer_deg"]
            if pair_conf >= params.pair_min_confidence:
                raise AmbiguousPose(
                    f"ambiguous: the best pose or its flip {away:.0f} deg away (scores "
                    f"{best.score:.2f} and {flip.score:.2f}); against any other pose confidence "
                    f"{pair_conf:.2f} ({why})",
                    hyp,
                )
            why += (
                f"; with its flip {away:.0f} deg away no pair either: confidence "
                f"{pair_conf:.2f} against any other pose, below {params.pair_min_confidence:g}"
            )
        raise NoPoseFound(why)
    return PoseEstimate(
        q_c_t=best.q_c_t,
        t_c=best.t_c,
        reprojection_error_px=best.reprojection_error_px,
        score=best.score,
        hypotheses_tried=sr.hypotheses_tried,
        runtime_s=time.perf_counter() - t_start,
        runner_up=runner,
        candidates=tuple(cands),
        timings=sr.timings,
        inlier_fraction=best.inlier_fraction,
        coverage=best.coverage,
        segments=sr.segments,
        group_counts=sr.groups.counts(),
        confidence=conf,
        verification=best.verification,
        dense_rms_px=best.dense_rms_px,
        covariance=best.covariance,
        alternatives=tuple(alts),
    )
