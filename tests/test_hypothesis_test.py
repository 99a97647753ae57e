"""The resolution rule of the image loop's parallel filters (navigation.image_nav): the line
log-likelihood and the edge evidence must agree (ImageLoopParams.llr_threshold, edge_margin,
edge_veto, edge_min_px). One row per case: the chains' log-likelihoods, each rival's edge
margin over the lead (None: not measured), and the expected winner (index) and test."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from spacepose.navigation.image_nav import ImageLoopParams, ImageNavigator, _Chain

P = ImageLoopParams()
T = P.llr_threshold


def _chains(lls, margins):
    out = [_Chain([], ll=lls[0])]
    for ll, m in zip(lls[1:], margins, strict=True):
        c = _Chain([], ll=ll)
        if m is not None:
            c.edge_w = 2 * P.edge_min_px
            c.edge_net = m * c.edge_w
        out.append(c)
    return out


CASES = [
    # lls (lead first), rival edge margins over the lead, winner index, by
    ((0.0,), (), 0, "alone"),
    ((T + 1, 0.0), (None,), 0, "lines"),  # edges do not tell them apart: the lines decide
    ((0.0, T + 1), (None,), 1, "lines"),
    ((T + 1, 0.0), (0.05,), 0, "lines"),  # inside the indifference zone: no veto
    ((T + 1, 0.0), (0.15,), None, ""),  # the lead leads on the lines, is behind on the edges
    ((0.0, T + 20), (-0.15,), None, ""),  # a flip explains the lines better, the edges say no
    ((0.0, 1.0), (0.3,), 1, "edges"),  # the edges decide what the lines cannot
    ((1.0, 0.0), (-0.3,), 0, "edges"),
    ((T + 10, 0.0), (0.3,), None, ""),  # decisive edges, contradicted by the lines
    ((0.0, 1.0, 2.0), (0.3, None), None, ""),  # a rival not measured: the edges cannot decide
    ((0.0, T + 2, 1.0), (0.25, 0.0), 1, "lines"),
    ((0.0, 0.5, 1.0), (-0.3, -0.25), 0, "edges"),
]


@pytest.mark.parametrize("lls, margins, winner, by", CASES)
def test_the_two_tests_must_agree(lls, margins, winner, by):
    chains = _chains(lls, margins)
    nav = SimpleNamespace(p=P)
    win, how = ImageNavigator._agreed_winner(nav, chains)
    assert (None if win is None else chains.index(win)) == winner
    assert how == by


def test_edge_margin_needs_enough_discriminative_length():
    c = _Chain([], ll=1.0, edge_net=0.25 * P.edge_min_px, edge_w=P.edge_min_px / 2)
    lead = _Chain([], ll=0.0)
    win, how = ImageNavigator._agreed_winner(SimpleNamespace(p=P), [lead, c])
    assert math.isclose(c.edge_margin, 0.5)
    assert win is None and how == ""  # margin 0.5 on too little length: nothing decided
    c.edge_w = P.edge_min_px
    c.edge_net = 0.5 * c.edge_w
    win, how = ImageNavigator._agreed_winner(SimpleNamespace(p=P), [lead, c])
    assert win is c and how == "edges"
    assert P.edge_veto < P.edge_margin
