"""Image-loop campaigns: the image loop over seeds on Dask, resumable (analysis.campaign).

    res = image_campaign("roe3", seeds=10, out_dir="runs/mc-images", earth=False)

Each run i renders the truth with sensor-noise seed ``measurements.seed + i`` (after the
overrides: ``--set measurements.seed=101`` gives fresh seeds) and runs the image
loop (`analysis.image_run.run_images`, without the simulated comparison) as one campaign job
(`run_image_job`, the campaign's `task`): its run file ``runs/<run_id>.json`` holds the first
tracked step relative to the first lit frame, the hypothesis sets and how they were resolved
(flips: count and time), the track losses, the modes, the steady-state errors over the last
``window_s`` and the run time. A re-run skips the runs on disk. ``image_campaign.json`` /
``image_campaign.md`` aggregate them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FilterDiverged, InputError, NoPoseFound
from ..io_atomic import staged_files
from .campaign import Job, _plain, cached_truth, code_version, run_campaign
from .errors import steady_state_stats

__all__ = ["ImageCampaignResult", "image_campaign", "image_jobs", "run_image_job"]


def image_jobs(
    scenario, seeds: int, earth=False, window_s: float = 1000.0, overrides=None, loop=None
):
    """One Job per seed (run ids ``images-<earth>-s<seed>``); `earth` as run_images; `loop`:
    image-loop option overrides (`navigation.image_loop_params.with_loop_overrides`, checked
    here; kept in each job so that a resume with other options is refused)."""
    from ..navigation.image_loop_params import ImageLoopParams, with_loop_overrides

    with_loop_overrides(ImageLoopParams(), loop)
    from ..simulation.scenario import load_scenario, with_overrides

    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise InputError(f"seeds must be an integer >= 1, got {seeds!r}")
    sc = load_scenario(scenario) if isinstance(scenario, str | Path) else scenario
    sky = {True: "earth", False: "black", "background": "clutter"}.get(earth, str(earth))
    base = (with_overrides(sc, overrides) if overrides else sc).measurements.seed
    return [
        Job(
            f"images-{sky}-s{base + i}",
            dict(overrides or {}),
            base + i,
            sc,
            window_s,
            meta={"earth": earth, "kind": "images", **({"loop": dict(loop)} if loop else {})},
        )
        for i in range(seeds)
    ]


def run_image_job(
    job: Job, initializer: Callable | None = None, initiator: Callable | None = None
) -> dict:
    """Worker function: one image-loop run -> its record (JSON-able). `initializer` /
    `initiator` replace the vision / initiation functions (tests). job.meta: "earth", "loop"
    (ImageLoopParams overrides) and "render" (RenderSettings overrides, dotted: the image-loop
    stress sweeps' {"sensor.read_noise_e": 90})."""
    from ..navigation.image_loop_params import ImageLoopParams, with_loop_overrides
    from ..render import RenderSettings
    from ..simulation.scenario import with_overrides
    from .image_run import run_images
    from .run import settings_from_scenario

    t0 = time.perf_counter()
    sc = with_overrides(job.scenario, job.overrides) if job.overrides else job.scenario
    truth, t_truth, _ = cached_truth(sc)
    earth = job.meta.get("earth", False)
    rec = {"run_id": job.run_id, "job": job.spec(), "scenario": sc.name, "seed": job.seed}
    rec["earth"] = earth
    try:
        with np.errstate(all="ignore"):
            res = run_images(
                sc, None, earth=earth, seed=job.seed, truth=truth, contact_sheet=False,
                compare_simulated=False, initializer=initializer, initiator=initiator,
                window_s=float(job.window_s),
                params=with_loop_overrides(ImageLoopParams(), job.meta.get("loop")),
                render_settings=with_loop_overrides(RenderSettings(), job.meta.get("render")),
            )  # fmt: skip
    except (NoPoseFound, FilterDiverged, np.linalg.LinAlgError) as exc:
        rec.update(status="no_track", error=f"{type(exc).__name__}: {exc}", converged=False)
        rec["runtime_s"] = {"total": time.perf_counter() - t0, "truth": t_truth}
        return _plain(rec)
    s, img = res.summary, res.summary["images"]
    settings = settings_from_scenario(sc, job.seed)
    window = float(job.window_s)
    t = res.run.t_s
    tail = t >= t[-1] - window
    ss = steady_state_stats(t, res.run.e_t, np.rad2deg(res.run.e_r), window)  # the job's window
    honest = tracking_errors(res.run, window)
    rec.update(
        status=s["status"],
        status_reasons=s.get("status_reasons", []),
        acquisition=img["acquisition"],
        hypotheses=img["hypotheses"],
        tracking=img["tracking"] | {"events": img["tracking"]["events"][:40]},
        modes=img["modes"],
        tracking_fraction_window=float(np.mean(res.run.tracking[tail])),
        tracking_errors=honest,
        position_error_m=ss["position_error_m"],
        attitude_error_deg=ss["attitude_error_deg"],
        steady_state_window_s=window,
        updates=img["updates"],
        duration_s=float(truth.t_s[-1] - truth.t_s[0]),
        interval_s=settings.interval_s,
        converged=bool(ss["position_error_m"]["rms_3d"] < 0.1),
        runtime_s={**s["runtime_s"], "truth": t_truth, "total": time.perf_counter() - t0},
        code=code_version(),
        finished_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    )
    return _plain(rec)


def _stats(v) -> dict | None:
    v = np.asarray([x for x in v if x is not None and np.isfinite(x)], float)
    if not len(v):
        return None
    return {
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "min": float(v.min()),
        "max": float(v.max()),
        "n": int(len(v)),
    }


def tracking_errors(run, window_s: float, att_deg: float = 10.0, range_frac: float = 0.05):
    """Errors where the run says it is tracking (mode track or coast): 3D rms over the window's
    tracking samples, and over the whole run the tracking samples that are wrong (attitude
    error > att_deg, the norm of E_R's Euler angles, or position error > range_frac of the
    range): a wrong answer; `silent_wrong_samples` those of them with an error component beyond
    3 of the filter's own sigma (the filter claims an accuracy it does not have; a wrong sample
    inside its bounds, e.g. at the end of a long eclipse coast, says how bad it is)."""
    t = np.asarray(run.t_s, float)
    trk = np.asarray(run.tracking, bool)
    e_t = np.linalg.norm(run.e_t, axis=1)
    e_r = np.rad2deg(np.linalg.norm(run.e_r, axis=1))
    rng = np.linalg.norm(np.asarray(run.t_c) + np.asarray(run.e_t), axis=1)  # e_t = true - est
    win = trk & (t >= t[-1] - window_s)
    lim = range_frac * rng
    bad = trk & np.isfinite(e_r) & ((e_r > att_deg) | (e_t > lim))
    # the filter's honesty: a tracking sample with any of the six error components (E_T, E_R
    # in camera axes) beyond 3 of its own 1-sigma (a consistent filter: ~1.6 % of samples)
    z = np.hstack(
        [np.abs(run.e_t) / np.asarray(run.sigma_pos_c), np.abs(run.e_r) / run.sigma_att_c]
    )
    out3 = trk & np.all(np.isfinite(z), axis=1) & np.any(z > 3.0, axis=1)

    def rms(x):
        x = x[np.isfinite(x)]
        return float(np.sqrt(np.mean(x * x))) if len(x) else None

    return {
        "window_samples": int(win.sum()),
        "position_rms_3d_m": rms(e_t[win]),
        "attitude_rms_3d_deg": rms(e_r[win]),
        "tracking_samples": int(trk.sum()),
        "wrong_tracking_samples": int(bad.sum()),
        "outside_3sigma_samples": int(out3.sum()),
        "silent_wrong_samples": int((bad & out3).sum()),
        "wrong_definition": f"attitude > {att_deg:g} deg or position > {100 * range_frac:g} % "
        "of the range while tracking",
    }


def _te(rec: dict) -> dict:
    """A run record's tracking errors ({} for a record without them)."""
    return rec.get("tracking_errors") or {}


def aggregate(records: list[dict]) -> dict:
    """The campaign's figures over its runs."""
    ok = [r for r in records if r.get("acquisition")]
    res = [h for r in ok for h in r.get("hypotheses") or []]
    flips = [h for h in res if h.get("flip_involved") and h.get("by") != "ambiguous"]
    per_orbit = [
        r["runtime_s"]["total"] * 5926.0 / max(r["duration_s"], 1.0) for r in ok if "runtime_s" in r
    ]
    return {
        "n_runs": len(records),
        "n_tracked": len(ok),
        "n_converged": sum(bool(r.get("converged")) for r in records),
        "frames_from_first_lit_to_track": _stats(
            [r["acquisition"]["frames_from_first_lit_to_track"] for r in ok]
        ),
        "hypothesis_sets": len(res),
        "ambiguous_sets": sum(h.get("by") == "ambiguous" for h in res),
        "frames_from_fully_lit_to_track": _stats(
            [r["acquisition"].get("frames_from_fully_lit_to_track") for r in ok]
        ),
        "init_attempts_before_track": _stats(
            [r["acquisition"].get("init_attempts_before_track") for r in ok]
        ),
        "frames_from_first_lit_to_confirmed_track": _stats(
            [r["acquisition"].get("frames_from_first_lit_to_confirmed_track") for r in ok]
        ),
        "flips_resolved": {
            "count": len(flips),
            "after_s": _stats([h["after_s"] for h in flips]),
            "switched_to_rival": sum(bool(h.get("switched")) for h in flips),
        },
        "track_losses": _stats([r["tracking"]["lost_events"] for r in ok]),
        "runs_with_losses": sum(r["tracking"]["lost_events"] > 0 for r in ok),
        "position_rms_3d_m": _stats([r["position_error_m"]["rms_3d"] for r in ok]),
        "attitude_rms_3d_deg": _stats([r["attitude_error_deg"]["rms_3d"] for r in ok]),
        "tracking_fraction_window": _stats([r["tracking_fraction_window"] for r in ok]),
        "tracking_position_rms_3d_m": _stats([_te(r).get("position_rms_3d_m") for r in ok]),
        "tracking_attitude_rms_3d_deg": _stats([_te(r).get("attitude_rms_3d_deg") for r in ok]),
        "wrong_tracking_samples": int(sum(_te(r).get("wrong_tracking_samples", 0) for r in ok)),
        "tracking_samples": int(sum(_te(r).get("tracking_samples", 0) for r in ok)),
        "runs_with_wrong_tracking": sum(_te(r).get("wrong_tracking_samples", 0) > 0 for r in ok),
        "outside_3sigma_samples": int(sum(_te(r).get("outside_3sigma_samples", 0) for r in ok)),
        "silent_wrong_samples": int(sum(_te(r).get("silent_wrong_samples", 0) for r in ok)),
        "runs_with_silent_wrong": sum(_te(r).get("silent_wrong_samples", 0) > 0 for r in ok),
        "runtime_per_orbit_s": _stats(per_orbit),
    }


def _markdown(agg: dict, records: list[dict], title: str) -> str:
    def f(st, d=3):
        return "-" if not st else f"{st['median']:.{d}f} (p90 {st['p90']:.{d}f}, n {st['n']})"

    lines = [
        f"# {title}",
        "",
        f"{agg['n_tracked']} of {agg['n_runs']} runs tracked, {agg['n_converged']} converged "
        "(3D rms position < 0.1 m over the steady-state window).",
        "",
        "| figure | median (p90, n) |",
        "|---|---|",
        f"| frames from the first lit frame to the first track | "
        f"{f(agg['frames_from_first_lit_to_track'], 0)} |",
        f"| the same from the first fully lit frame (illumination >= 0.9) | "
        f"{f(agg['frames_from_fully_lit_to_track'], 0)} |",
        f"| pose-initialization attempts before the first track | "
        f"{f(agg['init_attempts_before_track'], 0)} |",
        f"| flips resolved (count {agg['flips_resolved']['count']}): after [s] | "
        f"{f(agg['flips_resolved']['after_s'], 0)} |",
        f"| track losses per run ({agg['runs_with_losses']} runs with any) | "
        f"{f(agg['track_losses'], 1)} |",
        f"| steady-state 3D rms position [m] | {f(agg['position_rms_3d_m'], 4)} |",
        f"| steady-state 3D rms attitude [deg] | {f(agg['attitude_rms_3d_deg'], 2)} |",
        f"| tracking fraction, steady-state window | {f(agg['tracking_fraction_window'], 2)} |",
        f"| 3D rms position while tracking, window [m] | "
        f"{f(agg['tracking_position_rms_3d_m'], 4)} |",
        f"| 3D rms attitude while tracking, window [deg] | "
        f"{f(agg['tracking_attitude_rms_3d_deg'], 2)} |",
        f"| wrong while tracking (> 10 deg or > 5 % of range), samples of all runs | "
        f"{agg['wrong_tracking_samples']} of {agg['tracking_samples']} "
        f"({agg['runs_with_wrong_tracking']} runs) |",
        f"| of those, silent (an error component beyond 3 of its sigma) | "
        f"{agg['silent_wrong_samples']} ({agg['runs_with_silent_wrong']} runs) |",
        f"| while tracking, any error component beyond 3 of its sigma (consistent: ~1.6 %) | "
        f"{agg['outside_3sigma_samples']} of {agg['tracking_samples']} "
        f"({100 * agg['outside_3sigma_samples'] / max(agg['tracking_samples'], 1):.0f} %) |",
        f"| run time per orbit (5926 s) [s] | {f(agg['runtime_per_orbit_s'], 0)} |",
        "",
        "| run | status | first track (frames after first lit) | flips resolved [s] | losses | "
        "rms pos [m] | rms att [deg] | tracking: rms pos [m] / att [deg], wrong samples |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        if not r.get("acquisition"):
            lines.append(f"| {r['run_id']} | {r.get('status')} | - | - | - | - | - | - |")
            continue
        fl = [
            f"{h['after_s']:.0f}" if h.get("by") != "ambiguous" else "ambiguous"
            for h in r.get("hypotheses") or []
            if h.get("flip_involved")
        ]
        te = _te(r)
        tp, ta = te.get("position_rms_3d_m"), te.get("attitude_rms_3d_deg")
        trk = "-" if tp is None else f"{tp:.4f} / {ta:.2f}, {te.get('wrong_tracking_samples')}"
        lines.append(
            f"| {r['run_id']} | {r['status']} | "
            f"{r['acquisition']['frames_from_first_lit_to_track']} | {', '.join(fl) or '-'} | "
            f"{r['tracking']['lost_events']} | {r['position_error_m']['rms_3d']:.4f} | "
            f"{r['attitude_error_deg']['rms_3d']:.2f} | {trk} |"
        )
    return "\n".join(lines) + "\n"


@dataclass
class ImageCampaignResult:
    records: list
    summary: dict
    files: dict


def image_campaign(
    scenario="roe3",
    seeds: int = 10,
    out_dir="runs/montecarlo-images",
    earth=False,
    workers: int = 2,
    scheduler_address: str | None = None,
    window_s: float = 1000.0,
    overrides: dict | None = None,
    progress=None,
    task: Callable | None = None,
    loop: dict | None = None,
) -> ImageCampaignResult:
    """Run (or resume) `seeds` image-loop runs of `scenario` and write the aggregate
    (image_campaign.json, image_campaign.md) in `out_dir`. `task` replaces `run_image_job`
    (e.g. a partial with stand-ins, serial `workers=0` only); `loop`: image-loop option
    overrides (`image_jobs`)."""
    jobs = image_jobs(scenario, seeds, earth, window_s, overrides, loop)
    records = run_campaign(
        jobs, out_dir, workers, scheduler_address, progress, task=task or run_image_job
    )
    agg = aggregate(records)
    out = Path(out_dir)
    sky = jobs[0].run_id.split("-")[1]
    title = f"Image-loop campaign: {jobs[0].scenario.name}, {sky} sky, {len(jobs)} seeds"
    files = {"json": out / "image_campaign.json", "md": out / "image_campaign.md"}
    with staged_files(out) as tmp:  # both files replaced together
        (tmp / files["json"].name).write_text(
            json.dumps(_plain({"summary": agg, "runs": records}), indent=1)
        )
        (tmp / files["md"].name).write_text(_markdown(agg, records, title))
    return ImageCampaignResult(records, agg, files)
