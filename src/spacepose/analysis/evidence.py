"""Is a run's result backed by measurements? The `status` of summary.json.

status "ok": the filter used lines at most measurement epochs, also in the steady-state window.
status "warning": the result is what the user asked for but means less than usual: requested
outages cover every measurement time or the whole steady-state window, lines were used at
fewer than ``MIN_WINDOW_USED_FRACTION`` of the window's epochs (its figures are then partly a
coast, e.g. a target that drifted out of the field of view), the adaptive process noise ran
above ``MAX_WINDOW_NOISE_SCALE`` times its nominal density over the window, or the run is
shorter than the window (statistics then span the whole run, transient included). The reasons are in
``status_reasons`` and printed by the CLI.
status "failed": the filter received no, or almost no, measurements (fewer than
``MIN_USED_FRACTION`` of the epochs outside requested outages gave a used line), or none in the
steady-state window, without an outage asking for it. The CLI exits with code 1 and the reason.
"""

from __future__ import annotations

import numpy as np

from ..validation import MIN_USED_FRACTION

__all__ = ["STATUSES", "evidence_status", "steady_state_window"]

#: below this fraction of the steady-state window's epochs with lines the status warns (its
#: statistics are then partly those of a coast)
MIN_WINDOW_USED_FRACTION = 0.9

#: above this median scale of a process-noise density over the steady-state window (the
#: adaptive noise, `navigation.adaptive`: 5x the nominal sigma) the status warns: the filter's
#: dynamics do not describe the target, its covariance is held open by noise. Measured on 48
#: random tumbles: 1.0-6.6 on all but one, 811 on the one whose attitude was 9.8 deg rms and
#: 77 % inside 3-sigma (rt5419, docs/navigation.md)
MAX_WINDOW_NOISE_SCALE = 25.0

STATUSES = ("ok", "warning", "failed")


def steady_state_window(window_s: float, duration_s: float) -> tuple[float, list[str]]:
    """(window actually used, reasons): the window clipped to the run, said so when clipped."""
    if window_s <= duration_s:
        return window_s, []
    return duration_s, [
        f"the run ({duration_s:g} s) is shorter than the steady-state window ({window_s:g} s): "
        "statistics span the whole run, convergence transient included"
    ]


def window_tracking_fraction(run, window_s: float) -> float | None:
    """Fraction of the steady-state window's samples, from the first track on, where the
    filter was tracking (0 when it never tracked in the window; None when unknown). The
    initiation before the first track does not count against a run shorter than the window."""
    tracking = getattr(run, "tracking", None)
    if tracking is None:
        return None
    t = np.asarray(run.t_s, float)
    started = [e[0] for e in (getattr(run, "track_events", None) or []) if e[1] == "track"]
    t_first = started[0] if started else (t[0] if tracking.all() else np.inf)
    m = (t >= t[-1] - window_s) & (t >= t_first)
    return float(tracking[m].mean()) if m.any() else 0.0


def _epochs(t_s: np.ndarray, interval_s: float) -> np.ndarray:
    """Indices of the measurement epochs (as the filter loop: every interval after t0)."""
    out, nxt = [], t_s[0] + interval_s
    for k in range(1, len(t_s)):
        if t_s[k] >= nxt - 1e-9:
            out.append(k)
            nxt += interval_s
    return np.asarray(out, int)


def _noise_scale_warnings(run, t: np.ndarray, window_s: float) -> list[str]:
    """A warning per process-noise density whose adaptive scale's median over the window is
    above MAX_WINDOW_NOISE_SCALE."""
    lam = getattr(run, "noise_scale", None)
    if lam is None or not len(t):
        return []
    med = np.nanmedian(np.asarray(lam, float)[t >= t[-1] - window_s], axis=0)  # never empty
    return [
        f"the {name} process noise was scaled up {v:.0f}x (median over the steady-state window; "
        f"above {MAX_WINDOW_NOISE_SCALE:g}): the filter's dynamics do not describe the target's "
        "motion and its covariance is held open by the adaptive noise"
        for name, v in zip(("translational", "rotational"), med, strict=False)
        if np.isfinite(v) and v > MAX_WINDOW_NOISE_SCALE
    ]


def evidence_status(
    run, interval_s: float, outages, window_s: float, notes=(), expected_gaps=()
) -> dict:
    """{"status", "status_reasons", "evidence": {...}} for a FilterRun. `expected_gaps`:
    intervals [(t0, t1, why), ...] where no measurement can exist by physics (the target in the
    Earth's shadow of an image-loop run): counted like requested outages, with their reason."""
    t = np.asarray(run.t_s, float)
    ep = _epochs(t, interval_s)
    in_out = np.array([any(a <= t[k] <= b for a, b in outages) for k in ep], bool)
    in_gap = np.array([any(a <= t[k] <= b for a, b, _ in expected_gaps) for k in ep], bool)
    if in_gap.any():
        in_out = in_out | in_gap
        kinds = sorted({why for *_, why in expected_gaps})
        notes = [*notes, f"{', '.join(kinds)} gaps (no image possible) count as outages"]
    used_ep = run.used[ep] > 0 if len(ep) else np.zeros(0, bool)
    win = t[ep] >= t[-1] - window_s if len(ep) else np.zeros(0, bool)
    avail, avail_win = ~in_out, ~in_out & win
    ev = {
        "measurement_epochs": int(len(ep)),
        "in_requested_outages": int(in_out.sum()),
        "epochs_with_lines_used": int(used_ep.sum()),
        "steady_state_epochs": int(win.sum()),
        "steady_state_epochs_with_lines_used": int((used_ep & win).sum()),
    }
    failed, warn = [], list(notes)
    skipped = ", ".join(f"{k} {v}" for k, v in run.skipped.items() if k != "outage")
    why = f" (skipped: {skipped})" if skipped else ""
    if len(ep) and not avail.any():
        warn.append("requested outages cover every measurement time: the filter only propagated")
    elif avail.any() and not used_ep[avail].any():
        failed.append(
            f"the filter used no line measurement at any of {int(avail.sum())} epochs{why}"
        )
    elif avail.any() and used_ep[avail].mean() < MIN_USED_FRACTION:
        failed.append(
            f"the filter used lines at only {int(used_ep[avail].sum())} of {int(avail.sum())} "
            f"measurement epochs (< {MIN_USED_FRACTION:.0%}){why}"
        )
    if not failed and win.any():
        if not avail_win.any() and avail.any():
            warn.append(
                "requested outages"
                + (" and physical gaps" if in_gap.any() else "")
                + " cover the whole steady-state window: the filter coasted there"
            )
        elif avail_win.any() and not used_ep[avail_win].any():
            failed.append(f"no line measurement was used in the steady-state window{why}")
        elif avail_win.any() and used_ep[avail_win].mean() < MIN_WINDOW_USED_FRACTION:
            warn.append(
                f"lines were used at only {int(used_ep[avail_win].sum())} of "
                f"{int(avail_win.sum())} epochs of the steady-state window{why}: its figures "
                "are partly a coast (e.g. the target out of the field of view)"
            )
    warn += _noise_scale_warnings(run, t, window_s)
    frac = window_tracking_fraction(run, window_s)
    lost_at = getattr(run, "track_lost_at_s", None)
    lost_why = f"; track lost at t = {lost_at:g} s ({run.track_lost_reason})" if lost_at else ""
    if frac is not None and frac < 1.0 and avail.any():  # (no epoch at all: said above)
        failed.append(
            f"the filter was not tracking for {100 * (1 - frac):.0f} % of the steady-state "
            f"window (estimate.csv `tracking` = 0 there){lost_why}"
        )
    elif lost_at is not None:
        warn.append(
            f"track lost at t = {lost_at:g} s ({run.track_lost_reason}) and re-acquired before "
            "the steady-state window (estimate.csv `tracking` = 0 between)"
        )
    status = "failed" if failed else "warning" if warn else "ok"
    return {"status": status, "status_reasons": failed + warn, "evidence": ev}
