"""Pose initialization's decision: the pairwise test on the edges where the winner and its close
rivals differ, the confidence (score and margin over the best different answer), and the
verdict that answers or refuses ("no pose" with the reason)."""

from __future__ import annotations

import numpy as np

from .init_params import InitParams
from .pose_estimate import FLIP_DEG, PoseCandidate, _pose_distance, alternative_dict
from .verify import discriminative_scores

MIRROR_SOURCE = "mirror"
"""PoseCandidate.source of a partial-mirror flip (`InitParams.mirror_partners`): a rival that
lowers the winner's confidence when it explains the image as well, never the answer itself (a
flip about the plane of the lit part fits exactly the edges the winner fits, so where it scores
higher that is the scoring's noise, not evidence; measured in docs/pose_init.md)."""
BODY_RIVAL_SOURCE = "body-rival"
"""PoseCandidate.source of a bus flip kept as a rival only (`InitParams.body_flips` "rival")."""
RIVAL_SOURCES = (MIRROR_SOURCE, BODY_RIVAL_SOURCE)


def _verdict(model, camera, ev, cands, params: InitParams):
    """The decision on verified candidates: (candidates with the winner first, its distinct
    alternatives, its rival, confidence, problems): the winner of the pairwise test on the
    distinguishing edges (`_pairwise_resolve`), its confidence and the reasons to refuse it
    (whole-image score, verification, confidence below their floors; none when the winner is
    not verified)."""
    pair_margin = None
    lead = next((c for c in cands if c.source not in RIVAL_SOURCES), cands[0])
    if lead is not cands[0]:  # a partial-mirror flip may not win (it is a rival only)
        cands = [lead] + [c for c in cands if c is not lead]
    if ev is not None and params.n_pairwise > 0:
        cands, pair_margin = _pairwise_resolve(model, camera, ev, cands, params)
    best = cands[0]
    alts = _distinct_alternatives(cands, params.n_alternatives_out)
    rival = _rival(best, alts)
    problems: list[str] = []
    if not np.isfinite(best.verification):
        return cands, alts, rival, float("nan"), problems
    conf = confidence(best, rival, params, pair_margin)
    if not best.silhouette_ok:
        what = []
        if np.isfinite(best.unexplained_bright):
            what.append(f"leaves {100 * best.unexplained_bright:.0f} % of the bright image outside")
        if np.isfinite(best.dark_where_lit):
            what.append(f"shows sunlit faces {100 * best.dark_where_lit:.0f} % dark")
        problems.append(
            "no candidate's silhouette agrees with the image (the best " + ", ".join(what) + ")"
        )
    if best.score < params.min_score_final:
        problems.append(
            f"whole-image score {best.score:.2f} (verification {best.verification:.2f}, "
            f"coverage {best.coverage:.2f}) below {params.min_score_final:.2f}"
        )
    if best.verification < params.min_verification:
        problems.append(
            f"whole-image verification {best.verification:.2f} below "
            f"{params.min_verification:.2f} (the model's edges are not in the image)"
        )
    if conf < params.min_confidence:
        alt = (
            f"; an alternative {alternative_dict(rival, best)['rotation_from_answer_deg']:.0f}"
            f" deg away scores {rival.score:.2f}"
            if rival is not None
            else ""
        )
        problems.append(f"confidence {conf:.2f} below {params.min_confidence:.2f}{alt}")
    return cands, alts, rival, conf, problems


def _different(a: PoseCandidate, b: PoseCandidate) -> bool:
    """Whether two poses are different answers (> 15 deg or > 10 % of the range apart; closer
    ones are the same answer within the success tolerance)."""
    ang, dt = _pose_distance(a.R_c_t, a.t_c, b.R_c_t, b.t_c)
    return ang > np.deg2rad(15.0) or dt > 0.1


def _passes_floors(c: PoseCandidate, params: InitParams) -> bool:
    """Whether a candidate could be an answer but for its confidence: silhouette consistent,
    whole-image score and verification at their floors."""
    return bool(
        c.silhouette_ok
        and c.score >= params.min_score_final
        and c.verification >= params.min_verification
    )


def pair_candidate(best: PoseCandidate, alts, conf: float, params: InitParams):
    """(the flip, the confidence of the pair against every other answer: `confidence` with the
    best alternative different from both as the runner-up) when the winner is refused only
    for its confidence, its rival is its flip (> FLIP_DEG away) and the flip passes the same
    floors; else None. The pair is the answer (`AmbiguousPose`) at `pair_min_confidence` or
    more."""
    if not (_passes_floors(best, params) and conf < params.min_confidence):
        return None
    flip = _rival(best, alts)
    if flip is None or not _passes_floors(flip, params):
        return None
    ang, _ = _pose_distance(best.R_c_t, best.t_c, flip.R_c_t, flip.t_c)
    if np.rad2deg(ang) <= FLIP_DEG:
        return None
    other = next((c for c in alts if _different(c, best) and _different(c, flip)), None)
    return flip, confidence(best, other, params)


def _undetermined(best: PoseCandidate, params: InitParams) -> list[str]:
    """Why the winner's own fit does not fix it within the success tolerance: the 1-sigma of
    its dense fit's covariance (`PoseCandidate.covariance`, [dt, dw] in camera axes) along the
    line of sight above `max_sigma_range_fraction` of the range, or about its worst axis above
    `max_sigma_att_deg` (a lit sliver or one face: the image leaves the range or a rotation
    free), or a covariance that is not finite; [] when it does, or without a covariance."""
    if best.covariance is None:
        return []
    C = np.asarray(best.covariance, float)
    if not np.all(np.isfinite(C)):
        on = params.max_sigma_range_fraction > 0 or params.max_sigma_att_deg > 0
        return ["the fit's covariance is not finite"] if on else []
    t = np.asarray(best.t_c, float)
    range_m = max(float(np.linalg.norm(t)), 1e-12)
    los = t / range_m
    s_los = float(np.sqrt(max(los @ C[:3, :3] @ los, 0.0))) / range_m
    s_att = float(np.rad2deg(np.sqrt(max(np.linalg.eigvalsh(C[3:, 3:]).max(), 0.0))))
    out = []
    if params.max_sigma_range_fraction > 0 and s_los > params.max_sigma_range_fraction:
        out.append(
            f"the fit leaves the range free: 1-sigma {100 * s_los:.1f} % of it along the line of "
            f"sight (> {100 * params.max_sigma_range_fraction:.1f} %)"
        )
    if params.max_sigma_att_deg > 0 and s_att > params.max_sigma_att_deg:
        out.append(
            f"the fit leaves the attitude free: 1-sigma {s_att:.1f} deg about its worst axis "
            f"(> {params.max_sigma_att_deg:.1f} deg)"
        )
    return out


def refusal_reasons(best: PoseCandidate, problems: list, params: InitParams, scale: float) -> list:
    """Every reason to refuse the winner `best` (the target in the frame): `_verdict`'s
    `problems` for a verified winner, or where they are none its own fit's looseness
    (`_undetermined`); for an unverified one (`n_verify` = 0) the paper's floors on the segment
    scores (reprojection error at `scale` times the reference, inliers, coverage, fit score)."""
    if np.isfinite(best.verification):
        return list(problems) or _undetermined(best, params)
    out = []
    if not best.reprojection_error_px <= params.max_reprojection_error_px * scale:
        out.append(f"reprojection error {best.reprojection_error_px:.2f} px")
    if best.inlier_fraction < params.min_inlier_fraction:
        out.append(f"model edge inlier fraction {best.inlier_fraction:.2f}")
    if best.coverage < params.min_coverage:
        out.append(f"image edge coverage {best.coverage:.2f}")
    if best.fit_score < params.min_score:
        out.append(f"edge fit score {best.fit_score:.2f}")
    return out


def _fallback_accepted(model, camera, ev, pool, before, params: InitParams) -> bool:
    """Whether the candidates after the view-sphere fallback (`pool`) may replace those
    before it: always when they still give no answer (they are reported as alternatives) or
    the answer is one of the earlier candidates; a new answer only if its winner is not
    behind any other candidate that is a different answer on the edges where the two differ
    (`_discriminative_margin` >= view_min_margin): a flip that the fallback found and that
    scores higher on the whole image, while another pose has the evidence where they differ,
    is no answer."""
    ranked, _, _, _, problems = _verdict(model, camera, ev, pool, params)
    if problems or any(c is ranked[0] for c in before):
        return True
    win = ranked[0]
    for c in ranked[1:]:
        if not _different(win, c):
            continue
        m = _discriminative_margin(model, camera, ev, win, c, params)
        if m is not None and m < params.view_min_margin:
            return False
    return True


def _distinct_alternatives(cands, n: int) -> list:
    """The best candidates that differ from the winner and from each other (> 5 deg or > 5 %
    of the range), best first."""
    out: list = []
    best = cands[0]
    for c in cands[1:]:
        if all(
            (lambda d: d[0] > np.deg2rad(5.0) or d[1] > 0.05)(
                _pose_distance(c.R_c_t, c.t_c, o.R_c_t, o.t_c)
            )
            for o in [best, *out]
        ):
            out.append(c)
        if len(out) >= n:
            break
    return out


def _rival(best: PoseCandidate, alts) -> PoseCandidate | None:
    """The best alternative that is a different answer (> 15 deg or > 10 % of the range away;
    closer ones are the same answer within the success tolerance)."""
    return next((c for c in alts if _different(best, c)), None)


def _discriminative_margin(model, camera, ev, a: PoseCandidate, b: PoseCandidate, params):
    """Margin (-1..1) of pose a over pose b on the edges where they differ: each pose's net
    evidence there (matched minus unmatched observable length, `verify.discriminative_scores`)
    over the two poses' discriminative length; None when the poses have fewer than
    `pairwise_min_px` of such edges together (they look the same). An edge that one pose
    predicts and the image shows, and that the other pose lacks, decides a flip."""
    sa, sb, wa, wb = discriminative_scores(
        model, camera, ev, (a.R_c_t, a.t_c), (b.R_c_t, b.t_c), params.verify
    )
    if wa + wb < params.pairwise_min_px * ev.scale:
        return None
    return (wa * (2.0 * sa - 1.0) - wb * (2.0 * sb - 1.0)) / (wa + wb)


def _pairwise_resolve(model, camera, ev, cands, params: InitParams):
    """Winner by pairwise comparison on the distinguishing edges (`InitParams.n_pairwise`):
    returns the candidates with the winner first and the discriminative margin of the winner
    over its rival (None if not measurable)."""
    best, lead = cands[0], -params.pairwise_margin
    for c in _distinct_alternatives(cands, params.n_pairwise):
        if c.score < params.pairwise_within * cands[0].score:
            break
        if not c.silhouette_ok or c.source in RIVAL_SOURCES:
            continue
        m = _discriminative_margin(model, camera, ev, cands[0], c, params)
        if m is not None and m < lead:
            best, lead = c, m
    if best is not cands[0]:
        cands = [best] + [c for c in cands if c is not best]
    rival = _rival(best, _distinct_alternatives(cands, params.n_alternatives_out))
    if rival is None:
        return cands, None
    return cands, _discriminative_margin(model, camera, ev, best, rival, params)


def confidence(
    best: PoseCandidate,
    runner: PoseCandidate | None,
    params: InitParams,
    pair_margin: float | None = None,
) -> float:
    """Confidence (0..1) of the winner: a logistic function of its whole-image score and of its
    margin over the best distinct alternative (`InitParams.confidence_coefficients`: bias,
    score and margin-ratio weights, and b3 that of `pair_margin`, the discriminative margin
    over the rival of `_pairwise_resolve` (0 when not measured); fitted on rendered images, see
    docs/pose_init.md)."""
    b0, b1, b2, *b3 = params.confidence_coefficients
    s2 = runner.score if runner is not None else 0.0
    ratio = (best.score - s2) / max(best.score, 1e-9)
    z = b0 + b1 * best.score + b2 * ratio
    if b3 and pair_margin is not None:
        z += b3[0] * pair_margin
    return float(1.0 / (1.0 + np.exp(-np.clip(z, -50.0, 50.0))))
