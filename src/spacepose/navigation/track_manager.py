"""The track manager: a pure transition function over what one frame says.

    mode, action = step(mode, quality, params)

Modes (`Mode`): ACQUIRE (no track: the pose initialiser runs on lit, usable frames), INITIATE
(pose fixes are collected for the track initiation, `navigation.initiation`), TRACK (the filter
is updated with the tracker's lines), COAST (the frame is unusable: Sun in view, eclipse, blank,
saturated, outage; the filter only propagates) and LOST (declared by the divergence monitor,
`navigation.monitor`, by repeated bad frames or by a prediction too uncertain to linearise
about; the next frame starts again as ACQUIRE). `ModeState` carries the mode and its counters.

Actions: `Update(measurements)` (a filter update with the tracker's lines), `Reset(state)` (the
run replaces its filter state: a track initiation or a rival hypothesis that won) and
`Skip(reason)` (propagate only). The payloads come from the `Quality` of the frame: the manager
decides, it computes nothing.

Transitions (q = quality, p = params; the first matching row wins):

| from | condition | to | action |
|---|---|---|---|
| ACQUIRE, LOST | q.frame unusable | ACQUIRE | Skip(q.frame) |
| ACQUIRE, LOST | q.hypotheses > 0 | INITIATE | Skip("initiate") |
| ACQUIRE, LOST | otherwise | ACQUIRE | Skip("acquire") |
| INITIATE | q.initiation ok | TRACK | Reset(q.initiation.state) |
| INITIATE | q.frame unusable, > p.max_initiate_gap in a row | ACQUIRE | Skip(q.frame) |
| INITIATE | q.frame unusable | INITIATE | Skip(q.frame) |
| INITIATE | q.hypotheses == 0 | ACQUIRE | Skip("initiation_failed") |
| INITIATE | otherwise | INITIATE | Skip("initiate") |
| TRACK, COAST | q.monitor_lost | LOST | Skip("lost") |
| TRACK, COAST | q.switch (a rival hypothesis won) | TRACK | Reset(q.switch) |
| TRACK, COAST | q.frame unusable | COAST | Skip(q.frame) |
| TRACK, COAST | q.too_uncertain | LOST | Skip("lost") |
| TRACK, COAST | q.lines < p.min_lines, p.lost_after in a row | LOST | Skip("lost") |
| TRACK, COAST | q.lines < p.min_lines | TRACK | Skip("few_lines") |
| TRACK, COAST | q.mean_nis > p.nis_threshold, p.nis_frames in a row | LOST | Skip("lost") |
| TRACK, COAST | otherwise | TRACK | Update(q.measurements) |
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from ..errors import InputError

__all__ = [
    "Action",
    "ManagerParams",
    "Mode",
    "ModeState",
    "Quality",
    "Reset",
    "Skip",
    "Update",
    "cluttered",
    "nis_jump",
    "step",
]


class Mode(StrEnum):
    ACQUIRE = "acquire"
    INITIATE = "initiate"
    TRACK = "track"
    COAST = "coast"
    LOST = "lost"


@dataclass(frozen=True, eq=False)
class Update:
    """Update the filter with these line measurements."""

    measurements: object


@dataclass(frozen=True, eq=False)
class Reset:
    """Replace the filter state by this one."""

    state: object


@dataclass(frozen=True)
class Skip:
    """No update (the filter propagates); the reason is counted."""

    reason: str


Action = Update | Reset | Skip


@dataclass(frozen=True)
class ManagerParams:
    """min_lines: fewer associated lines -> no update ("few_lines"); lost_after: that many such
    frames in a row -> LOST; nis_threshold / nis_frames: a mean tracker NIS above the threshold
    that many frames in a row -> LOST; max_initiate_gap: more unusable frames in a row while
    initiating -> back to ACQUIRE (the fixes are too old)."""

    min_lines: int = 2
    lost_after: int = 10
    nis_threshold: float = 25.0
    nis_frames: int = 5
    max_initiate_gap: int = 5

    def __post_init__(self):
        for name in ("min_lines", "lost_after", "nis_frames", "max_initiate_gap"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"ManagerParams.{name} must be >= 1")


@dataclass(frozen=True)
class ModeState:
    """The mode and its counters: few (frames in a row with fewer than min_lines), bad_nis
    (frames in a row with a high NIS), gap (unusable frames in a row while initiating)."""

    mode: Mode = Mode.ACQUIRE
    few: int = 0
    bad_nis: int = 0
    gap: int = 0


@dataclass(frozen=True, eq=False)
class Quality:
    """What the frame says (the input of `step`).

    frame: None when the frame is usable, else why not ("sun_in_fov", "eclipse", ...);
    lines / mean_nis / measurements: the tracker's associations at the prediction (TRACK);
    too_uncertain: the predicted pose 1-sigma is above the limits; monitor_lost: the divergence
    monitor's verdict; hypotheses: valid pose hypotheses (ACQUIRE) or hypothesis chains still
    collecting fixes (INITIATE); initiation: the outcome (`Initiation`: ok, state) of a track
    initiation attempted on this frame, or None; switch: the state of a rival hypothesis that
    won the likelihood test (TRACK), or None."""

    frame: str | None = None
    lines: int = 0
    mean_nis: float = math.nan
    measurements: object = None
    too_uncertain: bool = False
    monitor_lost: bool = False
    hypotheses: int = 0
    initiation: object = None
    switch: object = None


def _acquire(q: Quality) -> tuple[ModeState, Action]:
    if q.frame is not None:
        return ModeState(Mode.ACQUIRE), Skip(q.frame)
    if q.hypotheses > 0:
        return ModeState(Mode.INITIATE), Skip("initiate")
    return ModeState(Mode.ACQUIRE), Skip("acquire")


def _initiate(s: ModeState, q: Quality, p: ManagerParams) -> tuple[ModeState, Action]:
    ini = q.initiation
    if ini is not None and ini.ok:
        return ModeState(Mode.TRACK), Reset(ini.state)
    if q.frame is not None:
        if s.gap + 1 > p.max_initiate_gap:
            return ModeState(Mode.ACQUIRE), Skip(q.frame)
        return ModeState(Mode.INITIATE, gap=s.gap + 1), Skip(q.frame)
    if q.hypotheses <= 0:
        return ModeState(Mode.ACQUIRE), Skip("initiation_failed")
    return ModeState(Mode.INITIATE), Skip("initiate")


def _track(s: ModeState, q: Quality, p: ManagerParams) -> tuple[ModeState, Action]:
    lost = ModeState(Mode.LOST), Skip("lost")
    if q.monitor_lost:
        return lost
    if q.switch is not None:
        return ModeState(Mode.TRACK), Reset(q.switch)
    if q.frame is not None:
        return ModeState(Mode.COAST, s.few, s.bad_nis), Skip(q.frame)
    if q.too_uncertain:
        return lost
    if q.lines < p.min_lines:
        if s.few + 1 >= p.lost_after:
            return lost
        return ModeState(Mode.TRACK, s.few + 1, 0), Skip("few_lines")
    bad = not (q.mean_nis <= p.nis_threshold)
    if bad and s.bad_nis + 1 >= p.nis_frames:
        return lost
    return ModeState(Mode.TRACK, 0, s.bad_nis + 1 if bad else 0), Update(q.measurements)


def step(
    state: ModeState, quality: Quality, params: ManagerParams = ManagerParams()
) -> tuple[ModeState, Action]:
    """The next mode and the action for the filter (table in the module docstring)."""
    m = state.mode
    if m in (Mode.ACQUIRE, Mode.LOST):
        return _acquire(quality)
    if m is Mode.INITIATE:
        return _initiate(state, quality, params)
    if m in (Mode.TRACK, Mode.COAST):
        return _track(state, quality, params)
    raise InputError(f"unknown mode {m!r}")


def cluttered(
    ratio: float,
    was: bool,
    factor: float,
    release: float,
    baseline: float | None = None,
    jump: float = 0.0,
    hold: float = 0.0,
) -> bool:
    """A frame's clutter verdict from its segments-per-model-line `ratio`, with hysteresis: above
    `factor`, or above `release` when the frame before was cluttered (`was`); factor 0 = never.
    With a `baseline` (the ratio of the track's recent ordinary frames) and `jump` > 0, also
    above `release` when the ratio jumped to more than `jump` times the baseline (a glint on a
    target whose ordinary frames have few segments: roe2's 1.7 per line rising to 35-47); with
    `hold` > 0, after a cluttered frame also while above `hold` times the baseline."""
    if factor <= 0:
        return False
    low = min(release, factor)
    if ratio > factor or (was and ratio > low):
        return True
    if was and hold > 0 and baseline is not None and ratio > hold * baseline:
        return True
    return bool(jump > 0 and baseline is not None and ratio > low and ratio > jump * baseline)


def nis_jump(mean_nis: float, baseline: float | None, factor: float, floor: float) -> bool:
    """Whether a TRACK frame whose lines' mean NIS at the prediction is `mean_nis` jumped: above
    `floor` and above `factor` times the `baseline` (the median mean NIS of the track's recent
    ordinary frames); factor 0 or no baseline = never. The line errors then jumped against their
    own recent level while the prediction's covariance did not grow: biased lines (a glint's
    onset, before the segment count calls it clutter) or a state error; the navigator tells
    them apart by the duration (`ImageNavigator._nis_jump`: a state error persists). An
    innovation-sequence test against the sequence's own statistics (Mehra & Peschon 1971,
    "An innovations approach to fault detection and diagnosis in dynamic systems",
    Automatica 7)."""
    if factor <= 0 or baseline is None:
        return False
    if not (math.isfinite(mean_nis) and math.isfinite(baseline)):
        return False
    return bool(mean_nis > floor and mean_nis > factor * baseline)
