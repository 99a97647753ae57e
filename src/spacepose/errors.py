"""Exceptions of spacepose: every bad input ends in one of these, with a message naming it."""

from __future__ import annotations

import numpy as np


class SpaceposeError(Exception):
    """Base class of every error spacepose raises on purpose."""


class InputError(SpaceposeError, ValueError):
    """An argument, file or configuration value is malformed, non-finite or out of range."""


class ConfigError(InputError):
    """A scenario or camera/model file is missing a field, has a wrong type or an unknown name."""


class FilterDiverged(SpaceposeError):
    """The navigation filter's own state or covariance became non-finite during a run: a
    result (exit code 1), not a bad input."""


class NoPoseFound(SpaceposeError):
    """Pose initialization could not produce a trustworthy pose; the message says why."""


class AmbiguousPose(NoPoseFound):
    """No single pose, but the image narrows it to two: the best pose and its flip score
    alike, while every other pose is confidently excluded. `hypotheses`: the two, best
    first, as pose-file dictionaries (q_c_t, t_c_m, scores). A NoPoseFound, so callers that
    need one pose treat it as "no pose"; a filter can start from both (parallel hypotheses)."""

    def __init__(self, message: str, hypotheses: tuple = ()):
        super().__init__(message)
        self.hypotheses = tuple(hypotheses)


def as_array(value, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    """Return `value` as a float64 array of `shape` (None = any length), all finite.

    Raises InputError naming `name` otherwise; never reshapes silently.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {value!r}") from exc
    if arr.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def check_fields(obj, names, owner: str, *, positive: bool = False) -> None:
    """Raise InputError unless every attribute `names` of `obj` is finite and >= 0 (> 0 with
    `positive`): the shared validation of the parameter dataclasses (`owner.name` in the
    message)."""
    for name in names:
        v = getattr(obj, name)
        if not np.isfinite(v) or (v <= 0 if positive else v < 0):
            raise InputError(
                f"{owner}.{name} must be finite and {'>' if positive else '>='} 0, got {v}"
            )
