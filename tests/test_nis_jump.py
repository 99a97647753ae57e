"""The NIS-jump test of the image loop (`navigation.track_manager.nis_jump`,
`ImageLoopParams.nis_jump_*`, used by `ImageNavigator._nis_jump`).

On tumble_c (black sky, seeds 3703 and 3704, frames.csv) the lines' mean NIS at the prediction
sat at 0.08-0.10 for the frames 98-105 s, then 1.24, 0.92, 0.89 at 106-108 s (the onset of a
glint, 1.0-1.2 px RMS) and 1.65 at 111 s, while the segments per model line stayed at 40-44,
under the clutter factor of 50. Those updates pulled the attitude about C1 from 0.08 to
0.41 deg under a 0.15-0.20 deg sigma before the glint (112-134 s) was coasted.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from spacepose.errors import InputError
from spacepose.navigation.image_loop_params import ImageLoopParams
from spacepose.navigation.image_nav import ImageNavigator
from spacepose.navigation.track_manager import ManagerParams, nis_jump

QUIET = [0.08, 0.10, 0.08, 0.09, 0.12, 0.10, 0.08, 0.09]


def test_a_jump_over_the_tracks_own_level_is_suspect():
    base = float(np.median(QUIET))
    assert nis_jump(1.24, base, 5.0, 0.5)
    # the same NIS on a track whose ordinary frames sit near it is not
    assert not nis_jump(1.24, 0.9, 5.0, 0.5)
    # under the floor a large ratio over a tiny baseline is ordinary noise
    assert not nis_jump(0.45, base, 5.0, 0.5)


def test_off_and_without_a_baseline():
    assert not nis_jump(3.0, 0.1, 0.0, 0.5)  # factor 0: off
    assert not nis_jump(3.0, None, 5.0, 0.5)  # no baseline yet
    assert not nis_jump(float("nan"), 0.1, 5.0, 0.5)


def _nav(bank=None):
    """A stand-in holding only what `ImageNavigator._nis_jump` reads and writes."""
    return SimpleNamespace(
        p=ImageLoopParams(), mp=ManagerParams(), bank=bank, _nis=[], _nis_run=0, _prev_used=True
    )


class _A:
    def __init__(self, nis, n=9):
        self.mean_nis, self._n = nis, n

    def __len__(self):
        return self._n


def test_the_navigator_skips_the_onset_and_keeps_its_baseline():
    nav = _nav()
    seq = QUIET + [1.24, 0.92, 0.89, 0.15, 0.30, 1.65, 0.26]
    out = [ImageNavigator._nis_jump(nav, _A(x)) for x in seq]
    assert out == [False] * len(QUIET) + [True, True, True, False, False, True, False]
    # the suspect frames never enter the baseline
    assert 1.24 not in nav._nis and 1.65 not in nav._nis and nav._nis[-1] == 0.26


def test_a_persistent_error_is_taken_after_max_frames():
    """A state error (not a biased frame) keeps the NIS up: after nis_jump_frames suspect
    frames in a row the frames are used until the NIS is back down, then the test re-arms."""
    nav = _nav()
    seq = QUIET + [2.0] * 6 + [0.12, 1.5]
    out = [ImageNavigator._nis_jump(nav, _A(x)) for x in seq]
    assert out == [False] * len(QUIET) + [True] * 3 + [False] * 3 + [False, True]
    assert 2.0 not in nav._nis  # the persistent frames do not move the baseline either


def test_few_lines_neither_tested_nor_in_the_baseline():
    nav = _nav()
    for x in QUIET:
        ImageNavigator._nis_jump(nav, _A(x))
    assert not ImageNavigator._nis_jump(nav, _A(3.0, n=1))
    assert not ImageNavigator._nis_jump(nav, _A(0.01, n=1)) and 0.01 not in nav._nis


def test_not_after_a_coast_nor_with_hypotheses_open():
    nav = _nav()
    for x in QUIET:
        ImageNavigator._nis_jump(nav, _A(x))
    nav._prev_used = False  # the frame before was a coast: this one must correct the state
    assert not ImageNavigator._nis_jump(nav, _A(1.6))
    nav = _nav(bank=object())  # parallel filters: their track scores need every frame
    for x in QUIET:
        ImageNavigator._nis_jump(nav, _A(x))
    assert not ImageNavigator._nis_jump(nav, _A(1.6))
    assert nav._nis == []  # and no baseline is built from a set's frames


@pytest.mark.parametrize(
    "kw", [{"nis_jump_factor": -1.0}, {"nis_jump_floor": float("nan")}, {"nis_jump_frames": 0}]
)
def test_bad_parameters_are_refused(kw):
    with pytest.raises(InputError, match="nis_jump"):
        ImageLoopParams(**kw)
