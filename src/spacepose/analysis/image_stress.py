"""Stress sweeps of the image loop: the paper's noise and update-interval sweeps (Figures
15-18) with rendered frames instead of simulated lines, on Dask, resumable.

    res = image_stress("interval", seeds=3, out_dir="runs/stress-images", earth=False)

Two sweeps (the paper's third, the a-priori position error, has no meaning here: the image
loop starts from its own pose initialization):

- ``noise``: the sensor's read noise, ``RenderSettings.sensor.read_noise_e`` (electrons,
  1-sigma; the default camera has 45 e- on a 12000 e- full well), the image-loop counterpart of
  the end-point noise in pixels;
- ``interval``: ``measurements.interval_s``, the frame interval of the loop (s, a multiple of
  the scenario step).

Each (level, seed) is one image-loop run (`image_campaign.run_image_job`, the sensor noise seed
``measurements.seed + i``); its record is written as the simulated sweeps' are
(`stress.write_stress_report`: ``stress_images-<kind>.csv``, ``..._levels.csv``, ``.md`` and
figures, series = the sky), with a track outcome: converged, lost (it said so: not tracking in
part of the window) or silent.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .campaign import Job, run_campaign
from .image_campaign import run_image_job
from .stress import StressResult, _check_level, _check_seeds, parse_levels, write_stress_report

__all__ = ["IMAGE_KINDS", "IMAGE_LEVELS", "image_stress", "image_stress_jobs"]

IMAGE_KINDS = ("noise", "interval")
IMAGE_LEVELS = {"noise": (20.0, 45.0, 90.0, 180.0), "interval": (1.0, 2.0, 3.0, 5.0)}
_KEY = {"noise": "sensor.read_noise_e", "interval": "measurements.interval_s"}
_UNIT = {"noise": "e", "interval": "s"}
_SKY = {True: "earth", False: "black", "background": "clutter"}


def _check_kind(kind: str) -> str:
    if kind not in IMAGE_KINDS:
        raise InputError(
            f"unknown image-loop stress kind {kind!r}: choose one of {list(IMAGE_KINDS)} (the "
            "a-priori error sweep needs simulated lines: the image loop initialises itself)"
        )
    return kind


def image_stress_jobs(
    kind: str,
    scenario="roe3",
    levels=None,
    seeds: int = 3,
    window_s: float = 1000.0,
    overrides: dict | None = None,
    earth=False,
    loop: dict | None = None,
) -> list[Job]:
    """The jobs of one image-loop sweep: every (level, seed); run ids
    ``images-<kind>_<sky>_<level><unit>_seed<seed>``. `earth` as run_images; `loop`: image-loop
    option overrides (kept in each job, so a resume with other options is refused)."""
    from ..navigation.image_loop_params import ImageLoopParams, with_loop_overrides
    from ..render import RenderSettings
    from ..simulation.scenario import Scenario, load_scenario, with_overrides

    _check_kind(kind)
    seeds = _check_seeds(seeds)
    levels = parse_levels(levels) or IMAGE_LEVELS[kind]
    with_loop_overrides(ImageLoopParams(), loop)
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    overrides = dict(overrides or {})
    eff = with_overrides(base, overrides) if overrides else base
    sky = _SKY.get(earth, str(earth))
    jobs = []
    for lv in levels:
        _check_level(kind, lv, eff.step_s)  # the simulated sweeps' kinds of the same names
        ov = dict(overrides)
        meta = {"kind": "images", "earth": earth, "stress": kind, "series": sky, "level": lv}
        if kind == "interval":
            ov[_KEY[kind]] = lv
        else:
            meta["render"] = {_KEY[kind]: lv}
            with_loop_overrides(RenderSettings(), meta["render"])  # checked here
        if loop:
            meta["loop"] = dict(loop)
        for i in range(seeds):
            seed = eff.measurements.seed + i
            jobs.append(
                Job(
                    f"images-{kind}_{sky}_{lv:g}{_UNIT[kind]}_seed{seed}",
                    ov,
                    seed,
                    base,
                    window_s,
                    meta=meta,
                )  # fmt: skip
            )
    return jobs


def _as_stress_record(rec: dict, kind: str) -> dict:
    """An image-loop record in the form `stress.write_stress_report` reads: the stress kind and
    series in job.meta, the track outcome's inputs in `track`, status ok unless the run
    failed (a run that lost and re-acquired its track is "warning": still a run)."""
    job = dict(rec["job"])
    job["meta"] = {**job["meta"], "kind": f"images-{kind}"}
    tr = rec.get("tracking") or {}
    # an image-loop run that did not track ("failed": not tracking in part of the window,
    # "no_track": never) said so: its outcome is decided by the tracking fraction ("lost")
    said = ("ok", "warning", "failed", "no_track")
    status = "ok" if rec.get("status") in said else rec.get("status", "error")
    return {
        **rec,
        "job": job,
        "status": status,
        "duration_s": rec.get("duration_s", float("nan")),
        "track": {
            "window_tracking_fraction": float(rec.get("tracking_fraction_window") or 0.0),
            "losses": tr.get("lost_events", 0),
            "lost": bool(tr.get("lost_events")),
        },
    }


def image_stress(
    kinds=IMAGE_KINDS,
    scenario="roe3",
    levels=None,
    seeds: int = 3,
    out_dir="runs/stress-images",
    earth=False,
    workers: int = 2,
    scheduler_address: str | None = None,
    window_s: float = 1000.0,
    overrides: dict | None = None,
    loop: dict | None = None,
    progress=None,
    task=None,
) -> dict[str, StressResult]:
    """Run (or resume) the image-loop sweeps `kinds` (a kind or a sequence of them) as ONE
    campaign and write one report per kind in `out_dir` (run files in ``out_dir/runs``).
    `levels` (only with a single kind): sequence or '1,2,5' (None: IMAGE_LEVELS). `task`
    replaces the worker function (tests, serial `workers=0`)."""
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    if levels is not None and len(kinds) != 1:
        raise InputError("levels need a single stress kind")
    per_kind = {
        k: image_stress_jobs(k, scenario, levels, seeds, window_s, overrides, earth, loop)
        for k in map(_check_kind, kinds)
    }
    jobs = [j for js in per_kind.values() for j in js]
    records = run_campaign(
        jobs, out_dir, workers, scheduler_address, progress, task=task or run_image_job
    )
    by_id = {r["run_id"]: r for r in records}
    out = {}
    for k, js in per_kind.items():
        recs = [_as_stress_record(by_id[j.run_id], k) for j in js]
        files = write_stress_report(f"images-{k}", recs, Path(out_dir), js[0].scenario.name)
        _append_image_section(files["md"], recs, _UNIT[k])
        out[k] = StressResult(f"images-{k}", recs, files)
    return out


def _append_image_section(md: Path, recs: list[dict], unit: str) -> None:
    """Add the image loop's own figures per level to the sweep's report: tracking samples,
    wrong while tracking (> 10 deg or > 5 % of the range) and of those silent (beyond the
    filter's 3 sigma), all samples beyond 3 sigma, track losses, frames from the first lit
    frame to the first track (`image_campaign.tracking_errors`)."""
    rows = [
        "## Image loop per level",
        "",
        "| series | level | runs | tracking samples | wrong while tracking (silent) | beyond 3 "
        "sigma | track losses | first track after first lit [frames], median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, list[dict]] = {}
    for r in recs:
        m = r["job"]["meta"]
        groups.setdefault((m["series"], float(m["level"])), []).append(r)
    for (ser, lv), rs in sorted(groups.items()):
        te = [r.get("tracking_errors") or {} for r in rs]
        n = sum(t.get("tracking_samples", 0) for t in te)
        wrong = sum(t.get("wrong_tracking_samples", 0) for t in te)
        silent = sum(t.get("silent_wrong_samples", 0) for t in te)
        out3 = sum(t.get("outside_3sigma_samples", 0) for t in te)
        losses = sum((r.get("tracking") or {}).get("lost_events", 0) for r in rs)
        first = [(r.get("acquisition") or {}).get("frames_from_first_lit_to_track") for r in rs]
        first = sorted(f for f in first if f is not None)
        med = f"{first[len(first) // 2]}" if first else "n/a"
        share = f" ({100 * out3 / n:.1f} %)" if n else ""
        rows.append(
            f"| {ser} | {lv:g} {unit} | {len(rs)} | {n} | {wrong} ({silent}) | {out3}{share} | "
            f"{losses} | {med} |"
        )
    md.write_text(md.read_text() + "\n" + "\n".join(rows) + "\n")
