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

- (`nis_window` > 0, the image loop's setting) the **time-averaged NIS** of the last
  `nis_window` update epochs exceeds its chi-square bound: for a consistent filter the
  innovations of successive epochs are independent and the sum of the per-scalar NIS of the
  accepted lines over the window is chi-square with as many dof as scalars (Bar-Shalom, Li &
  Kirubarajan 2001, sec. 5.4.2); beyond its upper `1 - nis_alpha` quantile the filter's own
  covariance does not explain its innovations, so its 3-sigma bounds do not hold, whatever
  the estimate is. This test needs no full 60-epoch window (an image-loop track starts from a
  batch initiation, not from the paper's a-priori errors); it is off (0) for the simulated
  runs, whose damped IEKF absorbs the paper's 1 m/s a-priori error through large innovations.

An innovation-bias test is not made: the decorrelated scalar directions of a line's noise are
eigenvectors whose sign is arbitrary from one epoch to the next, so a mean signed innovation
carries no information.

Pure state + function (`TrackMonitor`, `monitor_update`): the run loop marks every later sample
as not tracking; what to do then (re-initialise from an image, stop) is the caller's choice.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from scipy.stats import chi2 as chi2_dist

from ..errors import InputError

__all__ = [
    "MonitorConfig",
    "TrackMonitor",
    "monitor_covariance",
    "monitor_update",
    "nis_verdict",
    "time_averaged_nis",
]


@dataclass(frozen=True)
class MonitorConfig:
    window_epochs: int = 60
    min_lines: int = 20
    max_rejected_fraction: float = 0.5
    min_scalars: int = 60
    max_mean_nis: float = 5.0
    max_sigma_range_fraction: float = 0.25
    nis_window: int = 0
    nis_alpha: float = 1e-3

    def __post_init__(self):
        if int(self.nis_window) < 0 or int(self.nis_window) > int(self.window_epochs):
            raise InputError("MonitorConfig.nis_window must be in [0, window_epochs] (0 = off)")
        if not 0.0 < float(self.nis_alpha) < 1.0:
            raise InputError("MonitorConfig.nis_alpha must be in (0, 1)")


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
    if nis_verdict(mon, t, mon.window, c).lost:
        return mon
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


def time_averaged_nis(epochs, nis_window: int, nis_alpha: float) -> tuple[float, float, bool]:
    """Over the last `nis_window` update epochs ((used, rejected, NIS sum, scalars), as in
    TrackMonitor.window): (sum of the per-scalar NIS, its chi-square bound at 1 - nis_alpha
    for as many dof as scalars, whether the sum is beyond it); (nan, nan, False) when the test
    is off (window 0), the window is not full or it holds no scalar."""
    last = list(epochs)[-nis_window:] if nis_window > 0 else []
    m = sum(w[3] for w in last)
    if nis_window == 0 or len(last) < nis_window or m == 0:
        return float("nan"), float("nan"), False
    s = float(sum(w[2] for w in last))
    bound = float(chi2_dist.ppf(1.0 - nis_alpha, m))
    return s, bound, not (s <= bound)  # NaN counts as beyond


def nis_verdict(mon: TrackMonitor, t: float, epochs, config: MonitorConfig) -> TrackMonitor:
    """Declare `mon` lost at t, with the reason, when the time-averaged NIS test of `config`
    (nis_window, nis_alpha) fails on `epochs` (the monitor's own window, or the tracker's
    associations in the image loop); once lost, it stays lost."""
    if mon.lost:
        return mon
    s, bound, beyond = time_averaged_nis(epochs, config.nis_window, config.nis_alpha)
    if beyond:
        mon.lost_at_s = float(t)
        mon.reason = (
            f"time-averaged NIS {s:.0f} of the last {config.nis_window} updates above its "
            f"{1 - config.nis_alpha:.1%} bound {bound:.0f} (the 3-sigma bounds do not hold)"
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
