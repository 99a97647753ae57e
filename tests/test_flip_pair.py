"""The ambiguous answer (`init_decision.pair_candidate`, `errors.AmbiguousPose`): a winner
refused only because its flip scores alike becomes "one of these two" when every other pose is
excluded (at `InitParams.pair_min_confidence`), and stays "no pose" otherwise; `init-eval`
counts it apart."""

from __future__ import annotations

import numpy as np

from spacepose.errors import AmbiguousPose, NoPoseFound
from spacepose.rotations import quat_from_dcm, rot_exp
from spacepose.vision.init_decision import confidence, pair_candidate
from spacepose.vision.init_params import InitParams
from spacepose.vision.pose_estimate import PoseCandidate

P = InitParams()
T = np.array([0.1, -0.2, 12.0])


def _cand(rotvec, score, verification=0.6, t=T, ok=True):
    q = quat_from_dcm(rot_exp(np.asarray(rotvec, float)))
    return PoseCandidate(
        q, np.asarray(t, float), 0.8, 0.7, 0.6, score, "k", verification=verification,
        silhouette_ok=ok,
    )  # fmt: skip


BEST = _cand([0.2, 0.1, 0.0], 0.55)
FLIP = _cand([0.2 + np.pi, 0.1, 0.0], 0.53)  # ~180 deg away


def _conf(best, alts):
    return confidence(best, alts[0] if alts else None, P)


def test_a_tie_with_the_flip_alone_is_a_pair():
    alts = [FLIP, _cand([0.9, -0.6, 0.4], 0.20)]  # the next different pose scores far lower
    conf = _conf(BEST, alts)
    assert conf < P.min_confidence  # refused as one pose
    flip, pair = pair_candidate(BEST, alts, conf, P)
    assert flip is FLIP and pair >= P.pair_min_confidence  # an answer: AmbiguousPose


def test_a_pair_needs_near_certainty_against_the_other_poses():
    """A third pose that scores well below the two but not far below gives a pair confidence
    between min_confidence and pair_min_confidence: a candidate pair that is no answer (on
    fresh renders such pairs held the truth 5 times in 18, docs/pose_init.md); where the
    threshold is applied, `tests/test_vision_mirrors.py` shows on a render."""
    alts = [FLIP, _cand([0.9, -0.6, 0.4], 0.42)]
    flip, pair = pair_candidate(BEST, alts, _conf(BEST, alts), P)
    assert flip is FLIP and P.min_confidence <= pair < P.pair_min_confidence


def test_no_pair_when_a_third_pose_competes_or_the_rival_is_no_flip():
    conf = _conf(BEST, [FLIP])
    flip, pair = pair_candidate(BEST, [FLIP, _cand([0.9, -0.6, 0.4], 0.54)], conf, P)
    assert flip is FLIP and pair < P.min_confidence  # the third pose scores alike
    near = _cand([0.9, 0.1, 0.0], 0.54)  # 40 deg away: a different pose, not a flip
    assert pair_candidate(BEST, [near], _conf(BEST, [near]), P) is None


def test_no_pair_when_either_fails_its_floors_or_the_winner_is_confident():
    conf = _conf(BEST, [FLIP])
    weak_flip = _cand([0.2 + np.pi, 0.1, 0.0], 0.25)  # below min_score_final
    assert pair_candidate(BEST, [weak_flip], conf, P) is None
    dark_flip = _cand([0.2 + np.pi, 0.1, 0.0], 0.53, ok=False)  # its silhouette disagrees
    assert pair_candidate(BEST, [dark_flip], conf, P) is None
    weak_best = _cand([0.2, 0.1, 0.0], 0.25)
    assert pair_candidate(weak_best, [FLIP], _conf(weak_best, [FLIP]), P) is None
    unverified = _cand([0.2, 0.1, 0.0], 0.55, verification=0.1)
    assert pair_candidate(unverified, [FLIP], conf, P) is None
    assert pair_candidate(BEST, [FLIP], 0.95, P) is None  # confident: an answer, no pair


def test_ambiguous_pose_is_a_no_pose_with_its_hypotheses():
    exc = AmbiguousPose("ambiguous: ...", ({"q_c_t": [1, 0, 0, 0]}, {"q_c_t": [0, 1, 0, 0]}))
    assert isinstance(exc, NoPoseFound) and len(exc.hypotheses) == 2
