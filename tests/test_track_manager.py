"""The track manager (navigation.track_manager): every transition of the table, and sequences."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from spacepose.errors import InputError
from spacepose.navigation.track_manager import (
    ManagerParams,
    Mode,
    ModeState,
    Quality,
    Reset,
    Skip,
    Update,
    step,
)

A, I, T, C, L = Mode.ACQUIRE, Mode.INITIATE, Mode.TRACK, Mode.COAST, Mode.LOST
P = ManagerParams(min_lines=2, lost_after=3, nis_threshold=25.0, nis_frames=2, max_initiate_gap=2)


@dataclass(frozen=True)
class _Ini:  # an Initiation stand-in: the manager reads ok and state only
    ok: bool
    state: object = None


STATE, RIVAL, MEAS = object(), object(), object()
GOOD = Quality(lines=8, mean_nis=1.0, measurements=MEAS)

# (mode state, quality, expected mode, expected action type, expected reason or payload)
TABLE = [
    # ACQUIRE and LOST (LOST starts again as ACQUIRE)
    (ModeState(A), Quality(frame="eclipse"), A, Skip, "eclipse"),
    (ModeState(A), Quality(frame="sun_in_fov", hypotheses=2), A, Skip, "sun_in_fov"),
    (ModeState(A), Quality(hypotheses=2), I, Skip, "initiate"),
    (ModeState(A), Quality(hypotheses=0), A, Skip, "acquire"),
    (ModeState(L), Quality(frame="blank_frame"), A, Skip, "blank_frame"),
    (ModeState(L), Quality(hypotheses=1), I, Skip, "initiate"),
    (ModeState(L), Quality(), A, Skip, "acquire"),
    # INITIATE
    (ModeState(I), Quality(hypotheses=2, initiation=_Ini(True, STATE)), T, Reset, STATE),
    (ModeState(I, gap=2), Quality(frame="eclipse", hypotheses=1), A, Skip, "eclipse"),
    (ModeState(I, gap=1), Quality(frame="eclipse", hypotheses=1), I, Skip, "eclipse"),
    (ModeState(I), Quality(hypotheses=0, initiation=_Ini(False)), A, Skip, "initiation_failed"),
    (ModeState(I), Quality(hypotheses=0), A, Skip, "initiation_failed"),
    (ModeState(I), Quality(hypotheses=1, initiation=_Ini(False)), I, Skip, "initiate"),
    (ModeState(I), Quality(hypotheses=3), I, Skip, "initiate"),
    # TRACK
    (ModeState(T), Quality(monitor_lost=True, lines=8, measurements=MEAS), L, Skip, "lost"),
    (ModeState(T), Quality(switch=RIVAL, lines=8, measurements=MEAS), T, Reset, RIVAL),
    (ModeState(T), Quality(frame="eclipse"), C, Skip, "eclipse"),
    (ModeState(T), Quality(too_uncertain=True, lines=8, measurements=MEAS), L, Skip, "lost"),
    (ModeState(T, few=2), Quality(lines=1), L, Skip, "lost"),
    (ModeState(T, few=1), Quality(lines=1), T, Skip, "few_lines"),
    (ModeState(T, bad_nis=1), Quality(lines=8, mean_nis=80.0), L, Skip, "lost"),
    (ModeState(T), Quality(lines=8, mean_nis=80.0, measurements=MEAS), T, Update, MEAS),
    (ModeState(T, few=2, bad_nis=1), GOOD, T, Update, MEAS),
    # COAST (an unusable frame coasts on; a usable one is judged as in TRACK)
    (ModeState(C), Quality(frame="saturated_frame"), C, Skip, "saturated_frame"),
    (ModeState(C), Quality(monitor_lost=True), L, Skip, "lost"),
    (ModeState(C), Quality(switch=RIVAL), T, Reset, RIVAL),
    (ModeState(C), Quality(too_uncertain=True, lines=8), L, Skip, "lost"),
    (ModeState(C), GOOD, T, Update, MEAS),
    (ModeState(C, few=2), Quality(lines=0), L, Skip, "lost"),
    (ModeState(C), Quality(lines=0), T, Skip, "few_lines"),
    (ModeState(C, bad_nis=1), Quality(lines=8, mean_nis=float("nan")), L, Skip, "lost"),
]


def _payload(action):
    return {Skip: "reason", Update: "measurements", Reset: "state"}[type(action)]


@pytest.mark.parametrize("state, quality, mode, kind, detail", TABLE)
def test_transition_table(state, quality, mode, kind, detail):
    new, action = step(state, quality, P)
    assert new.mode is mode
    assert type(action) is kind
    assert getattr(action, _payload(action)) is detail or getattr(action, _payload(action)) == (
        detail
    )


def test_table_covers_every_mode_and_action():
    assert {row[0].mode for row in TABLE} == set(Mode)
    assert {row[2] for row in TABLE} == set(Mode)
    assert {row[3] for row in TABLE} == {Skip, Update, Reset}


def test_counters_count_consecutive_bad_frames_only():
    s = ModeState(T)
    s, a = step(s, Quality(lines=1), P)
    assert (s.few, type(a)) == (1, Skip)
    s, a = step(s, GOOD, P)  # a good frame resets the count
    assert s.few == 0 and isinstance(a, Update)
    for _ in range(P.lost_after - 1):
        s, a = step(s, Quality(lines=0), P)
        assert s.mode is T
    s, a = step(s, Quality(lines=0), P)
    assert s.mode is L and a == Skip("lost")
    # an eclipse does not count as a bad frame: the count survives coasting
    s = ModeState(T, few=1)
    s, _ = step(s, Quality(frame="eclipse"), P)
    assert s.mode is C and s.few == 1


def _run(sequence, state=ModeState(A)):
    modes, actions = [], []
    for q in sequence:
        state, a = step(state, q, P)
        modes.append(state.mode)
        actions.append(a)
    return modes, actions


def test_sequence_acquire_initiate_track_coast_track():
    seq = [
        Quality(frame="eclipse"),
        Quality(hypotheses=0),  # the initialiser failed
        Quality(hypotheses=3),  # three hypotheses, flips included
        Quality(hypotheses=3),
        Quality(hypotheses=2, initiation=_Ini(True, STATE)),
        GOOD,
        Quality(frame="eclipse"),
        Quality(frame="eclipse"),
        GOOD,
    ]
    modes, actions = _run(seq)
    assert modes == [A, A, I, I, T, T, C, C, T]
    assert isinstance(actions[4], Reset) and actions[4].state is STATE
    assert [type(a) for a in actions[5:]] == [Update, Skip, Skip, Update]


def test_sequence_track_lost_acquire():
    seq = [Quality(lines=8, mean_nis=90.0, measurements=MEAS)] * 2 + [Quality(hypotheses=0)]
    modes, actions = _run(seq, ModeState(T))
    assert modes == [T, L, A]
    assert isinstance(actions[0], Update) and actions[1] == Skip("lost")
    modes, _ = _run([Quality(monitor_lost=True), Quality(hypotheses=1)], ModeState(T))
    assert modes == [L, I]


def test_sequence_a_flip_hypothesis_is_dropped():
    """TRACK with a rival (a flip) that wins the likelihood test: the run is reset to it and
    keeps tracking; when the lead wins nothing is reset."""
    modes, actions = _run([GOOD, Quality(lines=8, mean_nis=2.0, switch=RIVAL), GOOD], ModeState(T))
    assert modes == [T, T, T]
    assert [type(a) for a in actions] == [Update, Reset, Update]
    assert actions[1].state is RIVAL
    modes, actions = _run([GOOD, GOOD], ModeState(T))
    assert all(isinstance(a, Update) for a in actions)


def test_initiation_gap_too_long_drops_the_fixes():
    modes, _ = _run([Quality(frame="eclipse", hypotheses=1)] * 3, ModeState(I))
    assert modes == [I, I, A]


def test_params_are_checked():
    with pytest.raises(InputError):
        ManagerParams(lost_after=0)
    with pytest.raises(InputError):
        step(ModeState("bogus"), Quality(), P)  # type: ignore[arg-type]
