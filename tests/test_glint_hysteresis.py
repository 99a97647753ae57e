"""The clutter test of the image loop with hysteresis (`navigation.track_manager.cluttered`,
`ImageLoopParams.clutter_release_factor`, used by `ImageNavigator._cluttered`).

On roe3 (black sky, seeds 1001 and 1201, 1500 s) a glint on the solar cells floods the
target's box with 50-150 detected segments per visible model line; its tail then stays at
35-49 for 2-11 frames (at 1124-1134 s a weak glint at 36-37 for 10 frames), under the factor
50 but with lines 2.6-7 px off their true edges that pulled the attitude 1 deg off under a
0.1 deg sigma. Away from the glints (5 s before to 20 s after excluded) the ratio has a median
of 11-12 and a 90th percentile of 28.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from spacepose.errors import InputError
from spacepose.navigation.image_loop_params import ImageLoopParams
from spacepose.navigation.image_nav import ImageNavigator
from spacepose.navigation.track_manager import cluttered


def _run(ratios, factor=50.0, release=30.0):
    was, out = False, []
    for r in ratios:
        was = cluttered(r, was, factor, release)
        out.append(was)
    return out


def test_a_glint_tail_stays_cluttered_until_the_release_level():
    # the tail after the weak glint of seed 1001 at 1123 s (frames.csv), then the clean frames
    tail = [63, 47, 45, 38, 37, 37, 37, 36, 35, 33, 3, 3]
    assert _run(tail) == [True] * 10 + [False] * 2
    # without the hysteresis only the frame above the factor is cluttered
    assert _run(tail, release=50.0) == [True] + [False] * 11


def test_an_ordinary_busy_frame_is_not_cluttered():
    # 40-49 segments per line without a glint before: used (busy MLI texture, the Earth)
    assert _run([12, 44, 49, 41, 20]) == [False] * 5
    # and the state clears: a later busy frame after the release is used again
    assert _run([80, 25, 44]) == [True, False, False]


def test_off_and_release_above_the_factor():
    assert _run([500, 60], factor=0.0) == [False, False]
    # a release above the factor is the factor (no hysteresis the wrong way round)
    assert _run([60, 55, 45], release=80.0) == [True, True, False]


@pytest.mark.parametrize("field", ["clutter_factor", "clutter_release_factor"])
def test_negative_or_nan_factors_are_refused(field):
    for bad in (-1.0, float("nan")):
        with pytest.raises(InputError, match="clutter"):
            ImageLoopParams(**{field: bad})


def test_default_release_is_below_the_factor():
    p = ImageLoopParams()
    assert 0 < p.clutter_release_factor < p.clutter_factor


def _navigator_verdicts(ratios, bank):
    """`ImageNavigator._cluttered` frame by frame on a stand-in holding only what it reads
    (the parameters, the open hypothesis set or None, the last verdict, the baseline ratios)."""
    nav = SimpleNamespace(p=ImageLoopParams(), bank=bank, _in_glint=False, _ratios=[])
    return [ImageNavigator._cluttered(nav, r) for r in ratios]


def test_the_navigator_coasts_the_tail_of_a_confirmed_track_only():
    tail = [63, 47, 45, 38, 33, 3]
    # a confirmed track (no open set): the tail is coasted down to the release level
    assert _navigator_verdicts(tail, bank=None) == [True] * 5 + [False]
    # parallel hypotheses open: only the frame above the factor, the tail feeds the set's score
    assert _navigator_verdicts(tail, bank=object()) == [True] + [False] * 5


def test_a_jump_over_the_tracks_baseline_is_cluttered_below_the_factor():
    """roe2's glint: ~1.7 segments per model line, then 35-47 for 35 s (under the factor 50):
    with the jump test the flood is cluttered from its first frame to the release level."""
    quiet, flood = [1.7, 1.6, 1.8, 1.7, 1.9, 1.7], [35.5, 45.4, 47.2, 44.0, 31.0, 14.3, 2.1]
    base = float(np.median(quiet))
    verdicts, was = [], False
    for r in flood:
        was = cluttered(r, was, 50.0, 30.0, base, 4.0)
        verdicts.append(was)
    assert verdicts == [True] * 5 + [False] * 2
    # without the jump test (or before a baseline exists) none of them is
    assert not any(cluttered(r, False, 50.0, 30.0) for r in flood)
    assert not any(cluttered(r, False, 50.0, 30.0, None, 4.0) for r in flood)


def test_roe3s_busy_ordinary_frames_are_not_a_jump():
    """MLI texture at 3.75 m: ordinary ratios 10-40 around a median of ~20 stay usable."""
    base = 20.0
    assert not any(cluttered(r, False, 50.0, 30.0, base, 4.0) for r in (10, 25, 33, 40, 49))


def test_the_navigator_builds_its_baseline_from_ordinary_frames():
    nav = SimpleNamespace(p=ImageLoopParams(), bank=None, _in_glint=False, _ratios=[])
    out = [ImageNavigator._cluttered(nav, r) for r in [1.7] * 6 + [35.0, 40.0, 20.0, 1.8]]
    assert out == [False] * 6 + [True, True, False, False]
    assert nav._ratios[-2:] == [20.0, 1.8] and 35.0 not in nav._ratios


def test_the_hold_keeps_a_flood_whose_lines_grow_cluttered():
    """roe2 seed 2204 at 1100-1130 s: the flood stays at ~300 segments while the visible model
    lines rise from 8 to 12, so the ratio falls from 35 to 26.5 under the release level 30 at
    16x the baseline of 1.7; with clutter_hold_jump = 8 those frames stay cluttered until the
    ratio is back under 8x the baseline, with 0 (off) they are used."""
    base = 1.7
    flood = [35.0, 37.5, 26.5, 25.0, 24.0, 12.0, 2.0]
    verdicts, was = [], False
    for r in flood:
        was = cluttered(r, was, 50.0, 30.0, base, 4.0, 8.0)
        verdicts.append(was)
    assert verdicts == [True] * 5 + [False] * 2
    was, off = False, []
    for r in flood:
        was = cluttered(r, was, 50.0, 30.0, base, 4.0)
        off.append(was)
    assert off == [True, True] + [False] * 5
    # the hold never starts a glint, and needs a baseline
    assert not cluttered(26.5, False, 50.0, 30.0, base, 4.0, 8.0)
    assert not cluttered(26.5, True, 50.0, 30.0, None, 4.0, 8.0)
    with pytest.raises(InputError, match="clutter_hold_jump"):
        ImageLoopParams(clutter_hold_jump=-1.0)
