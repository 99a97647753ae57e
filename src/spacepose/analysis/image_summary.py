"""Summary (summary.json) and report sections of an image-loop run.

`image_summary` adds to the filter run's summary the image figures: frames by status, the
modes of the track manager (share of samples per mode), acquisition (first lit frame, first
track), initiations, hypothesis sets and how they were resolved (flips included), track
losses, per-frame timings, the data gaps with the error growth across each and the
comparison with the simulated correspondences; `report_sections` renders it as Markdown.
"""

from __future__ import annotations

import numpy as np

from .errors import PAPER_TABLE4, paper_rms_3d, steady_state_stats
from .run import run_facts

__all__ = ["gap_intervals", "gap_recovery", "image_summary", "report_sections"]


def gap_intervals(t_s, mask) -> list[tuple[float, float]]:
    """[t_start, t_end] of the runs of True in mask (N,)."""
    m = np.asarray(mask, bool)
    if not m.any():
        return []
    d = np.diff(np.r_[0, m.astype(int), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    t = np.asarray(t_s)
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]


def gap_recovery(t_s, e_t, e_r_deg, intervals, hold_s: float = 60.0, pre_s: float = 300.0):
    """Error growth across each data gap and the time to re-converge.

    For each [t0, t1]: the 3D position / attitude errors at t0, their maximum over [t0, t1 +
    re-convergence] and at t1; the re-convergence time is the time after t1 until the error
    stays below max(2 x its RMS over the `pre_s` before the gap, 5 mm / 0.2 deg) for `hold_s`.
    """
    t = np.asarray(t_s)
    ep = np.linalg.norm(e_t, axis=1)
    ea = np.linalg.norm(e_r_deg, axis=1)
    out = []
    for t0, t1 in intervals:
        row = {"t0_s": t0, "t1_s": t1, "duration_s": t1 - t0}
        pre = (t >= t0 - pre_s) & (t < t0)
        for name, e, floor in (("position_m", ep, 0.005), ("attitude_deg", ea, 0.2)):
            base = float(np.sqrt(np.mean(e[pre] ** 2))) if pre.any() else float("nan")
            thr = max(2 * base, floor) if np.isfinite(base) else floor
            i0 = int(np.searchsorted(t, t0))
            i1 = int(min(np.searchsorted(t, t1), len(t) - 1))
            after = np.flatnonzero(t > t1)
            rec_t = float("nan")
            if len(after):
                ok = e[after] <= thr
                # first index from which ok holds for hold_s
                for j in np.flatnonzero(ok):
                    end = t[after[j]] + hold_s
                    seg = (t[after] >= t[after[j]]) & (t[after] <= end)
                    if t[after][-1] >= end and ok[seg].all():
                        rec_t = float(t[after[j]] - t1)
                        break
            hi = i1 + 1 if not np.isfinite(rec_t) else int(np.searchsorted(t, t1 + rec_t)) + 1
            row[name] = {
                "pre_gap_rms": base,
                "threshold": thr,
                "at_start": float(e[min(i0, len(e) - 1)]),
                "at_end": float(e[i1]),
                "max": float(e[i0:hi].max()) if hi > i0 else float("nan"),
                "reconverged_after_s": rec_t,
            }
        out.append(row)
    return out


def _median_ms(rows, key, status=None):
    v = [r[key] for r in rows if isinstance(r[key], float) and np.isfinite(r[key])]
    if status is not None:
        v = [
            r[key]
            for r in rows
            if r["status"] in status and isinstance(r[key], float) and np.isfinite(r[key])
        ]
    return (float(np.median(v)), float(np.percentile(v, 90)), len(v)) if v else (np.nan,) * 3


def _window_stats(t, e_t, e_r_deg, t_end, window_s):
    m = (t <= t_end) & (t >= t_end - window_s)
    if m.sum() < 2:
        return None
    s = steady_state_stats(t[m], e_t[m], e_r_deg[m], window_s)
    s["window_s"] = [float(t[m][0]), float(t[m][-1])]
    return s


FULL_LIGHT = 0.9  # illumination of a "fully lit" frame (the penumbra has ended)


def acquisition_figures(record, k0: int) -> dict:
    """First lit frame (illuminated, whatever the other conditions), first usable one, the
    first tracked step (k0: the filter starts) and how many measurement frames after the first
    lit one it came; the first *confirmed* track (mode "track": no unresolved flip) likewise.
    The same from the first fully lit frame (illumination >= `FULL_LIGHT`: the end of the
    penumbra, 14 s after the first lit frame on roe3), and the initialization attempts made
    before the first track."""
    ill = [r for r in record.rows if isinstance(r["illumination"], float)]
    lit = [r for r in ill if r["illumination"] > 0]
    full = [r for r in ill if r["illumination"] >= FULL_LIGHT]
    k_lit = int(lit[0]["k"]) if lit else None
    k_full = int(full[0]["k"]) if full else None
    frames = sum(1 for r in record.rows if k_lit is not None and k_lit <= r["k"] < k0)
    conf = [int(r["k"]) for r in record.rows if r.get("mode") == "track"]
    k_conf = conf[0] if conf else None
    attempts = sum(1 for r in record.rows if r["k"] < k0 and r.get("init_ms") not in (None, ""))
    return {
        "first_lit_k": k_lit,
        "first_lit_t_s": float(lit[0]["t_s"]) if lit else None,
        "first_fully_lit_k": k_full,
        "first_track_k": int(k0),
        "frames_from_first_lit_to_track": frames if k_lit is not None else None,
        "frames_from_fully_lit_to_track": None
        if k_full is None
        else sum(1 for r in record.rows if k_full <= r["k"] < k0),
        "init_attempts_before_track": attempts,
        "first_confirmed_track_k": k_conf,
        "frames_from_first_lit_to_confirmed_track": None
        if k_lit is None or k_conf is None
        else sum(1 for r in record.rows if k_lit <= r["k"] < k_conf),
    }


def mode_fractions(modes) -> dict:
    """Share of the run's samples in each mode of the track manager."""
    m = np.asarray(modes)
    return {name: float(np.mean(m == name)) for name in sorted(set(m.tolist()))}


def image_summary(
    scenario, truth, tr, run, settings, record, nav, params, earth, sim, k0, eclipses=True
) -> dict:
    """summary.json of an image-loop run (keys in docs/outputs.md); `tr`, `run`: the truth and
    the filter run from the first tracked step `k0`; `nav`: the ImageNavigator."""
    s = {
        "scenario": scenario.name,
        "mode": "images",
        **run.summary(settings.steady_state_window_s),
        **run_facts(scenario, truth, settings, run, "detected", params.tracker.track.sigma_px),
    }
    rows = [r for r in record.rows if r["k"] >= k0]
    status = {}
    for r in record.rows:
        key = r["status"].split(":")[0] or "none"
        status[key] = status.get(key, 0) + 1
    t_run = np.asarray(run.t_s)
    updates = np.asarray([r["t_s"] for r in rows if r["status"] == "update"])
    # gaps: scenario outages and automatic ones (eclipse, Sun in the FOV) over the run
    skip_t = {r: [] for r in ("eclipse", "sun_in_fov")}
    for r in rows:
        if r["status"] in skip_t:
            skip_t[r["status"]].append(r["t_s"])
    intervals = [tuple(map(float, iv)) for iv in settings.outages_s]
    auto = {}
    for name, ts in skip_t.items():
        mask = np.isin(t_run, np.asarray(ts))
        auto[name] = gap_intervals(t_run, mask)
    all_iv = sorted(intervals + auto["eclipse"] + auto["sun_in_fov"])
    e_r_deg = np.rad2deg(run.e_r)
    img = {
        "earth": earth if isinstance(earth, str) else bool(earth),
        "eclipses": bool(eclipses),
        "detector": params.tracker.detect.method,
        "sigma_px": params.tracker.track.sigma_px,
        "initialized_at_s": float(tr.t_s[0]),
        "frames": status,
        "updates": int(len(updates)),
        "tracking": {**nav.counts, "events": record.events},
        "acquisition": acquisition_figures(record, k0),
        "hypotheses": nav.resolutions,
        "modes": mode_fractions(run.mode) if run.mode is not None else {},
    }
    tm = {}
    for key in ("render_ms", "detect_ms", "associate_ms", "filter_ms", "init_ms"):
        med, p90, cnt = _median_ms(rows, key)
        tm[key] = {"median": med, "p90": p90, "frames": cnt}
    vis = [
        r["detect_ms"] + r["associate_ms"]
        for r in rows
        if isinstance(r["detect_ms"], float) and isinstance(r["associate_ms"], float)
    ]
    if vis:
        tm["vision_ms"] = {
            "median": float(np.median(vis)),
            "p90": float(np.percentile(vis, 90)),
            "frames": len(vis),
            "note": "detect + associate (everything but rendering and the filter)",
        }
    img["timings"] = tm
    assoc_counts = [r["n_associated"] for r in rows if r["status"] == "update"]
    img["lines_per_update"] = {
        "mean": float(np.mean(assoc_counts)) if assoc_counts else float("nan"),
        "median": float(np.median(assoc_counts)) if assoc_counts else float("nan"),
    }
    s["images"] = img
    s["gaps"] = {
        "outages_s": intervals,
        "eclipse_s": auto["eclipse"],
        "sun_in_fov_s": auto["sun_in_fov"],
        "intervals_s": all_iv,
        "recovery": gap_recovery(t_run, run.e_t, e_r_deg, all_iv) if all_iv else [],
    }
    # steady state over the last window with measurements (the standard window may be a gap)
    w = settings.steady_state_window_s
    last_upd = float(updates.max()) if len(updates) else float(t_run[-1])
    s["tracked_window"] = _window_stats(t_run, run.e_t, e_r_deg, last_upd, w)
    if sim is not None:
        sr = sim.run
        st = np.asarray(sr.t_s)
        ss = {
            **steady_state_stats(st, sr.e_t, np.rad2deg(sr.e_r), w),
            "tracked_window": _window_stats(st, sr.e_t, np.rad2deg(sr.e_r), last_upd, w),
        }
        s["simulated"] = ss
        s["ratio_to_simulated"] = {
            k: s[k]["rms_3d"] / ss[k]["rms_3d"] for k in ("position_error_m", "attitude_error_deg")
        }
        if s["tracked_window"] and ss["tracked_window"]:
            s["ratio_to_simulated_tracked_window"] = {
                k: s["tracked_window"][k]["rms_3d"] / ss["tracked_window"][k]["rms_3d"]
                for k in ("position_error_m", "attitude_error_deg")
            }
    return s


def _pm(mean, std, d):
    return " | ".join(f"{m:+.{d}f} ± {s:.{d}f}" for m, s in zip(mean, std, strict=True))


def _row(label, st):
    if not st:
        return f"| {label} | - | - | - | - | - | - | - | - |"
    pos, att = st["position_error_m"], st["attitude_error_deg"]
    return (
        f"| {label} | {_pm(pos['mean'], pos['std'], 4)} | {pos['rms_3d']:.4f} | "
        f"{_pm(att['mean'], att['std'], 2)} | {att['rms_3d']:.2f} |"
    )


def report_sections(s: dict) -> list[str]:
    name = s["scenario"]
    hdr = [
        "| run | E_T,C1 [m] | E_T,C2 [m] | E_T,C3 [m] | 3D rms [m] | E_R,C1 [deg] | "
        "E_R,C2 [deg] | E_R,C3 [deg] | 3D rms [deg] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    out = ["## Images in the loop", ""]
    img = s["images"]
    sky = {
        True: "physical Earth and Sun",
        False: "black sky",
        "background": "Earth limb and ground behind the target (clutter stress test)",
    }.get(img["earth"], str(img["earth"]))
    out += [
        f"Rendered images ({sky}{'' if img.get('eclipses', True) else ', target lit in eclipse'}), "
        f"lines detected with `{img['detector']}` and associated with the filter's prediction "
        f"(end-point sigma {img['sigma_px']:g} px); filter initialised from the image at "
        f"t = {img['initialized_at_s']:.0f} s; {img['updates']} updates, "
        f"{img['lines_per_update']['mean']:.1f} lines per update on average.",
        "",
        "### Steady state beside the simulated correspondences and the paper (mean ± std)",
        "",
        f"Last {s['steady_state_window_s']:.0f} s of the run:",
        "",
        *hdr,
        _row("images", s),
        _row("simulated lines", s.get("simulated")),
    ]
    p = PAPER_TABLE4.get(name)
    if p:
        ps = {
            "position_error_m": {
                "mean": p["position_mean"],
                "std": p["position_std"],
                "rms_3d": paper_rms_3d(p["position_mean"], p["position_std"]),
            },
            "attitude_error_deg": {
                "mean": p["attitude_mean"],
                "std": p["attitude_std"],
                "rms_3d": paper_rms_3d(p["attitude_mean"], p["attitude_std"]),
            },
        }
        out.append(_row("paper Table 4", ps))
    tw = s.get("tracked_window")
    if tw:
        a, b = tw["window_s"]
        out += [
            "",
            f"Last {s['steady_state_window_s']:.0f} s with image measurements ({a:.0f}-{b:.0f} s):",
            "",
            *hdr,
            _row("images", tw),
            _row("simulated lines", (s.get("simulated") or {}).get("tracked_window")),
        ]
    if "ratio_to_simulated" in s:
        r = s["ratio_to_simulated"]
        out += [
            "",
            f"- Ratio images / simulated (3D rms, last window): position "
            f"{r['position_error_m']:.2f}, attitude {r['attitude_error_deg']:.2f}.",
        ]
        if "ratio_to_simulated_tracked_window" in s:
            r = s["ratio_to_simulated_tracked_window"]
            out.append(
                f"- Ratio images / simulated (3D rms, tracked window): position "
                f"{r['position_error_m']:.2f}, attitude {r['attitude_error_deg']:.2f}."
            )
    g = s["gaps"]
    out += ["", "### Data gaps (shaded in the plots)", ""]
    out.append(
        f"- Outages (scenario): {g['outages_s'] or 'none'}; eclipse: "
        f"{[(round(a), round(b)) for a, b in g['eclipse_s']] or 'none'}; Sun in the field of "
        f"view: {[(round(a), round(b)) for a, b in g['sun_in_fov_s']] or 'none'}."
    )
    if g["recovery"]:
        out += [
            "",
            "| gap [s] | pos. error at start / max / end [m] | re-converged after [s] | "
            "att. error at start / max / end [deg] | re-converged after [s] |",
            "|---|---|---|---|---|",
        ]
        for r in g["recovery"]:
            pp, aa = r["position_m"], r["attitude_deg"]
            out.append(
                f"| {r['t0_s']:.0f}-{r['t1_s']:.0f} | {pp['at_start']:.4f} / {pp['max']:.4f} / "
                f"{pp['at_end']:.4f} | {pp['reconverged_after_s']:.0f} | "
                f"{aa['at_start']:.2f} / {aa['max']:.2f} / {aa['at_end']:.2f} | "
                f"{aa['reconverged_after_s']:.0f} |"
            )
    tr = img["tracking"]
    out += [
        "",
        "### Tracking",
        "",
        f"- Frames by status: {img['frames']}.",
        f"- Modes (share of samples): {img.get('modes', {})}.",
        f"- Acquisition: {img['acquisition']}.",
        f"- Initialisation attempts {tr['init_attempts']} (failed {tr['init_failures']}), "
        f"track initiations {tr['initiations']} (rejected fits {tr['initiation_failures']}), "
        f"re-acquisitions from the coasted prediction {tr['reacquisitions']}, lost-track "
        f"events {tr['lost_events']}; hypothesis sets {tr['hypothesis_sets']}, resolved "
        f"{tr['hypotheses_resolved']} (with a flip {tr['flips_resolved']}, the run switched to a "
        f"rival {tr['switches']} times).",
    ]
    for e in tr["events"][:30]:
        extra = ", ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in e.items()
            if k not in ("event", "k", "t_s")
        )
        out.append(f"  - t = {e['t_s']:.0f} s: {e['event']} ({extra})")
    tm = img["timings"]
    out += ["", "### Time per frame (median / p90, ms)", ""]
    out += [
        f"- {k.replace('_ms', '')}: {v['median']:.1f} / {v['p90']:.1f} ({v['frames']} frames)"
        for k, v in tm.items()
    ]
    out += [
        "",
        "`frames.csv` has one row per frame (status, counts, rejections by reason, timings); "
        "`filter_ms` is the time from a frame's measurements to the next frame (update + "
        "propagation).",
    ]
    return out
