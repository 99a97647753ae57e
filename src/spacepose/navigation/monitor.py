"""Divergence monitor: the filter says "track lost" instead of reporting a wrong estimate.

A diverged filter (e.g. the paper's 1 m/s a-priori velocity error at 3.75 m range for an
unlucky noise seed) predicts the target metres away: its model lines come out tiny or along the
line of sight, or its innovations fail the gates, so it rejects nearly every line it is given
and coasts on. Measured on roe3 (`interval_s = 2`, seed 7): 168 m off after 60 s, 105 of the
116 lines of the last 60 epochs rejected; a healthy run rejects 0-1 of 240. Over a full sliding
window of update epochs (no verdict before it is full: the acquisition transient, when the
damped IEKF absorbs large a-priori errors, may reject lines) the monitor declares the track
lost when

- more than `max_rejected_fraction` of at least `min_lines` lines were rejected, or
- the mean NIS per scalar of at least `min_scalars` accepted scalars exceeds `max_mean_nis`
  (accepted innovations far larger than the filter's own prediction of them), or
- (at any epoch, `monitor_covariance`) the filter's own 3D position 1-sigma exceeds
  `max_sigma_range_fraction` of the range: it no longer knows where the target is, whatever
  its innovations say (a long coast, or a covariance blown up by the adaptive noise).

An innovation-bias test is not made: the decorrelated scalar directions of a line's noise are
eigenvectors whose sign is arbitrary from one epoch to the next, so a mean signed innovation
carries no information.

Pure state + function (`TrackMonitor`, `monitor_update`): the run loop marks every later sample
as not tracking; what to do then (re-initialise from an image, stop) is the caller's choice.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

__all__ = ["MonitorConfig", "TrackMonitor", "monitor_covariance", "monitor_update"]


@dataclass(frozen=True)
class MonitorConfig:
    window_epochs: int = 60
    min_lines: int = 20
    max_rejected_fraction: float = 0.5
    min_scalars: int = 60
    max_mean_nis: float = 5.0
    max_sigma_range_fraction: float = 0.25


@dataclass
class TrackMonitor:
    """Window of (lines used, lines rejected, sum of NIS, scalars) per update epoch."""

    config: MonitorConfig = field(default_factory=MonitorConfig)
    window: deque = field(default_factory=deque)
    lost_at_s: float | None = None
    reason: str | None = None

    @property
    def lost(self) -> bool:
        return self.lost_at_s is not None


def monitor_update(mon: TrackMonitor, t: float, used: int, rejected: int, nis) -> TrackMonitor:
    """Add one update epoch (its used and rejected line counts and per-scalar NIS values) and
    decide; once lost, the monitor stays lost (returns the same object, updated)."""
    if mon.lost:
        return mon
    c = mon.config
    mon.window.append((int(used), int(rejected), float(sum(nis)), len(nis)))
    while len(mon.window) > c.window_epochs:
        mon.window.popleft()
    if len(mon.window) < c.window_epochs:
        return mon  # no verdict on a partial window (the convergence transient)
    u = sum(w[0] for w in mon.window)
    r = sum(w[1] for w in mon.window)
    s = sum(w[2] for w in mon.window)
    m = sum(w[3] for w in mon.window)
    if u + r >= c.min_lines and r > c.max_rejected_fraction * (u + r):
        mon.lost_at_s, mon.reason = (
            float(t),
            (f"{r} of the last {u + r} lines rejected (> {c.max_rejected_fraction:.0%})"),
        )
    elif m >= c.min_scalars and s / m > c.max_mean_nis:
        mon.lost_at_s, mon.reason = (
            float(t),
            (f"mean NIS per scalar {s / m:.1f} over the last {m} scalars (> {c.max_mean_nis:g})"),
        )
    return mon


def monitor_covariance(mon: TrackMonitor, t: float, sigma_pos_3d: float, range_m: float):
    """Declare the track lost when the 3D position 1-sigma exceeds `max_sigma_range_fraction`
    of the range (once lost, it stays lost). Like the other tests, no verdict before the
    window of update epochs is full: the paper's own start (Table 3's 1 m/s velocity
    1-sigma, no track initiation) has a 1 m position 1-sigma after its first second, a
    transient the damped iterated update absorbs (measured: counted from the first update,
    8 of 50 Monte Carlo runs were declared lost at 1-2 s and never updated again)."""
    if mon.lost or len(mon.window) < mon.config.window_epochs:
        return mon
    frac = mon.config.max_sigma_range_fraction
    if not (sigma_pos_3d <= frac * range_m):  # NaN counts as lost
        mon.lost_at_s = float(t)
        mon.reason = (
            f"position 1-sigma {sigma_pos_3d:.3g} m above {frac:.0%} of the {range_m:.3g} m range"
        )
    return mon
