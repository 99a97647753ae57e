"""The image-in-the-loop run: camera feed -> navigator (tracker + track manager) -> filter.

    from spacepose.analysis.image_run import run_images
    res = run_images(load_scenario("roe3"), "runs/roe3-images", earth=True)

`run_images` renders the truth (`simulation.camera_feed.TruthRenderer`), runs the filter from
the first step (`analysis.run.run_filter(start_by_source=True)`) with the `navigation.image_nav`
navigator as its measurement source (acquisition, track initiation, tracking, coasting and
lost tracks are the modes of one machine, `navigation.track_manager`), and writes the same
files as `spacepose run` (truth.csv, estimate.csv with the `mode` column, errors.csv,
summary.json, report.md and the plots) from the first tracked step on, plus frames.csv (every
frame, acquisition included) and contact_sheet.png; the simulated-correspondence filter of the
same scenario runs for the comparison in the report.
"""

from __future__ import annotations

import pickle
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from ..errors import NoPoseFound
from ..io_atomic import staged_dir
from ..navigation.image_nav import ImageLoopParams, ImageNavigator
from ..navigation.track_manager import Mode
from ..render import RenderSettings
from ..simulation.camera_feed import PrefetchedFeed, TruthRenderer, prefetch_possible
from ..validation import check_output_dir, check_run
from . import report
from .evidence import evidence_status, steady_state_window
from .frame_record import FrameRecorder
from .image_plots import plot_comparison, plot_frame_stats, write_contact_sheet
from .image_summary import image_summary, report_sections
from .run import (
    UPDATE,
    FilterRun,
    RunSettings,
    ScenarioResult,
    in_outage,
    run_filter,
    run_scenario,
    settings_from_scenario,
    update_schedule,
)

__all__ = [
    "ImageRunResult",
    "image_source_factory",
    "mode_series",
    "run_images",
    "slice_run",
    "slice_truth",
    "track_events",
]


@dataclass
class ImageRunResult:
    scenario: object
    truth: object
    run: object
    summary: dict
    record: FrameRecorder
    simulated: ScenarioResult | None = None
    out_dir: Path | None = None
    navigator: ImageNavigator | None = None
    k0: int = 0


def slice_truth(truth, k0: int):
    """The truth from step k0 on (same absolute times)."""
    from ..simulation.truth import Truth, TruthSample

    arrays = {f.name: getattr(truth, f.name)[k0:] for f in fields(TruthSample)}
    return Truth(**arrays, epoch=truth.epoch, mu=truth.mu, scenario_name=truth.scenario_name)


def slice_run(run: FilterRun, k0: int) -> FilterRun:
    """The run's samples from step k0 on (a new FilterRun)."""
    n = len(run.t_s)
    kw = {}
    for f in fields(FilterRun):
        v = getattr(run, f.name)
        kw[f.name] = v[k0:] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v
    return FilterRun(**kw)


def mode_series(t_s, calls, outages=(), first: str = Mode.ACQUIRE.value) -> np.ndarray:
    """(N,) mode of every step: the navigator's mode after its last frame at or before the
    step (`calls`: [(k, mode)]), `first` before its first; a tracked step in a requested
    outage is coasting."""
    t = np.asarray(t_s, float)
    out = np.empty(len(t), dtype=object)
    cur, j = first, 0
    for k in range(len(t)):
        while j < len(calls) and calls[j][0] <= k:
            cur = calls[j][1]
            j += 1
        out[k] = Mode.COAST.value if cur == Mode.TRACK.value and in_outage(t[k], outages) else cur
    return out.astype(str)


_EVENT_KINDS = {
    "initiated": "track",
    "lost": "lost",
    "initiation_rejected": "initiation_failed",
    "hypotheses_resolved": "hypotheses_resolved",
    "switched": "switched",
    "ambiguous": "ambiguous",
}


def track_events(events) -> list[tuple]:
    """The navigator's events as the run's track events (t, kind, detail): initiated ->
    "track", lost, initiation_rejected -> "initiation_failed", an acquisition after a loss ->
    "reacquired", hypotheses_resolved, switched (FilterRun.track_summary counts them)."""
    out, lost = [], False
    for e in events:
        kind = e["event"]
        detail = ", ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
            for k, v in e.items()
            if k not in ("event", "k", "t_s")
        )
        if kind == "acquired" and lost:
            out.append((e["t_s"], "reacquired", detail))
        elif kind in _EVENT_KINDS:
            out.append((e["t_s"], _EVENT_KINDS[kind], detail))
        lost = lost or kind == "lost"
    return out


def _mesh_name(model) -> str:
    name = getattr(model, "name", "tango") or "tango"
    return name if name in ("tango", "tango-speed") else "tango"


def image_source_factory(
    earth: bool | str = False,
    render_settings: RenderSettings = RenderSettings(),
    record: FrameRecorder | None = None,
    params: ImageLoopParams = ImageLoopParams(),
    mesh=None,
    backend: str = "auto",
    render_seed: int = 0,
    mode: str = Mode.TRACK.value,
    initializer: Callable | None = None,
    initiator: Callable | None = None,
):
    """A `source_factory(truth, model, camera, settings)` for `run_scenario` / `run_filter`:
    renders the truth (TruthRenderer) and navigates on the images (ImageNavigator, which sees
    the renderer's `frame(k)` only). `mode`: the navigator's first mode ("track" for a run
    started from a trusted state, "acquire" for `run_filter(start_by_source=True)`)."""
    from ..models import load_mesh

    def factory(truth, model, camera, settings: RunSettings):
        m = mesh if mesh is not None else load_mesh(_mesh_name(model))
        renderer = TruthRenderer(truth, m, camera, earth, render_settings, backend, render_seed)
        return ImageNavigator(
            renderer.frame, model, camera, truth.t_s, settings.filter, params, record,
            initializer, initiator, settings.inertia_prior, Mode(mode),
        )  # fmt: skip

    return factory


PREFETCH = {"workers": 2, "gl_threads": 1}
"""How `run_images` renders ahead (PrefetchedFeed's options): two children of one llvmpipe
thread each. Measured on roe3, one orbit, 2 cores: filter loop 357 s rendering in the loop,
299 s with one child of llvmpipe's default threads, 265 s with these (docs/images_loop.md)."""
PREFETCH_MIN_FRAMES = 200
"""Fewer update frames than this render in the loop by default (starting the spawned
processes costs ~2 s of CPU each)."""


def _start_simulated_run(scenario, seed, truth):
    """(pool, pending result) of the simulated-correspondence comparison run in a spawned
    process, so that it runs beside the image loop (`pool.terminate()` stops it)."""
    import multiprocessing

    pool = multiprocessing.get_context("spawn").Pool(1)
    return pool, pool.apply_async(run_scenario, (scenario, None), {"seed": seed, "truth": truth})


def run_images(scenario, out_dir=None, *args, seed: int | None = None, **kwargs):
    """Image-in-the-loop run of `scenario` (arguments as `_run_images`), checked before it
    starts (spacepose.validation.check_run) and written transactionally (io_atomic): an
    interrupted run leaves a previous result in `out_dir` untouched. When no image initialises
    the filter, `out_dir` holds only the new frames.csv (why, frame by frame)."""
    seed = check_run(scenario, seed)
    if out_dir is None:
        return _run_images(scenario, None, *args, seed=seed, **kwargs)
    target = check_output_dir(out_dir)
    failure = None
    with staged_dir(target) as tmp:
        try:
            res = _run_images(scenario, tmp, *args, seed=seed, **kwargs)
        except NoPoseFound as exc:
            failure = NoPoseFound(str(exc).replace(str(tmp), str(target)))
    if failure is not None:
        raise failure
    res.out_dir = target
    return res


def _run_images(
    scenario,
    out_dir=None,
    earth: bool | str = True,
    seed: int | None = None,
    every: int = 0,
    contact_sheet: bool = True,
    params: ImageLoopParams = ImageLoopParams(),
    render_settings: RenderSettings = RenderSettings(),
    truth=None,
    compare_simulated: bool = True,
    simulated_result: ScenarioResult | None = None,
    progress: Callable[[str, float], None] | None = None,
    backend: str = "auto",
    initializer: Callable | None = None,
    eclipses: bool = True,
    initiator: Callable | None = None,
    observer: FrameRecorder | None = None,
    window_s: float | None = None,
    prefetch: bool | None = None,
) -> ImageRunResult:
    """Image-in-the-loop run of `scenario` (see the module docstring).

    earth: True (physical Earth), False (black sky) or "background" (clutter stress test).
    seed: measurement seed of the simulated-correspondence comparison and of the sensor noise.
    every: save the raw frame of every `every`-th step to out_dir/frames (0 = none).
    initializer / initiator: replace `vision.initialize_pose` / `navigation.initiation.initiate`.
    eclipses: False lights the target in the Earth's shadow too (TruthRenderer).
    observer: the frame recorder (default: a FrameRecorder keeping 12 lit frames).
    window_s: the steady-state window of the statistics and of the status (default: the
    scenario's, RunSettings.steady_state_window_s).
    prefetch: render the update steps' frames ahead in child processes (PrefetchedFeed with
    PREFETCH: the same frames, while the loop works on the previous ones) and run the
    simulated comparison beside the loop (the same result); None: when the run has at least
    PREFETCH_MIN_FRAMES update frames and `prefetch_possible` (more than one CPU, not inside a
    daemonic process such as a campaign's Dask worker).
    Raises NoPoseFound when the filter never started tracking.
    """
    from ..models import load_mesh, load_wireframe
    from ..simulation.truth import simulate_truth

    def prog(stage):
        return None if progress is None else (lambda f: progress(stage, f))

    t_start = time.perf_counter()
    timings = {}
    model = load_wireframe(scenario.target.spacecraft.model or "tango")
    mesh = load_mesh(_mesh_name(model))
    camera = scenario.camera.load()
    if truth is None:
        truth = simulate_truth(scenario, progress=prog("truth"))
    timings["truth"] = time.perf_counter() - t_start
    # the navigator runs its own acquisition, initiation and re-acquisition: none in the loop
    # (the inertia bank runs as in the simulated loop: its members are updated with the lines
    # the navigator associated at the lead's prediction, and a reset or loss ends it)
    settings = replace(
        settings_from_scenario(scenario, seed, model),
        initiation=None,
        reacquire=False,
    )
    if window_s is not None:
        settings = replace(settings, steady_state_window_s=float(window_s))
    settings = replace(settings, filter=params.filter_config(settings.filter, settings.interval_s))
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    renderer = TruthRenderer(
        truth, mesh, camera, earth, render_settings, backend, settings.seed, eclipses=eclipses
    )
    record = observer
    if record is None:
        keep = []
        if contact_sheet:  # 12 frames spread over the sunlit steps (for the report only)
            lit = [k for k in range(len(truth.t_s)) if renderer.conditions(k)[1] > 0]
            if lit:
                keep = sorted({lit[int(i)] for i in np.linspace(0, len(lit) - 1, 12).round()})
        record = FrameRecorder(keep, every, None if out is None else out / "frames")
    feed = pending_sim = None
    steps = np.flatnonzero(
        update_schedule(truth.t_s, settings.interval_s, settings.outages_s) == UPDATE
    )
    auto = prefetch is None
    if auto:
        prefetch = len(steps) >= PREFETCH_MIN_FRAMES and prefetch_possible()
    if prefetch:
        try:
            feed = PrefetchedFeed(renderer, steps, **PREFETCH)
            if compare_simulated and simulated_result is None:  # beside the loop, not after
                pending_sim = _start_simulated_run(scenario, seed, truth)
        except (OSError, TypeError, AttributeError, pickle.PicklingError) as exc:
            if feed is not None:
                feed.close()
            if not auto:
                raise
            warnings.warn(f"rendering in the loop: no child process ({exc})", stacklevel=2)
            feed = pending_sim = None
    nav = ImageNavigator(
        feed or renderer.frame, model, camera, truth.t_s, settings.filter, params, record,
        initializer, initiator, settings.inertia_prior,
    )  # fmt: skip
    t0 = time.perf_counter()
    try:
        full = run_filter(  # the navigator has its own monitor and track manager
            truth,
            model,
            camera,
            settings,
            source=nav,
            progress=prog("filter"),
            monitor=False,
            start_by_source=True,
        )
    except BaseException:
        if pending_sim is not None:
            pending_sim[0].terminate()
        raise
    finally:
        if feed is not None:
            feed.close()
            timings["render_wait"] = feed.wait_s
    timings["filter_loop"] = time.perf_counter() - t0
    timings.update({f"loop_{k}": v for k, v in full.timings_s.items()})
    started = np.flatnonzero(np.isfinite(full.t_c[:, 0]))
    if len(started) == 0:
        if pending_sim is not None:
            pending_sim[0].terminate()
        where = ""
        if out is not None:
            record.write_csv(out / "frames.csv")
            where = f" (why, frame by frame: {out / 'frames.csv'})"
        raise NoPoseFound(f"no image of the run initialised the filter{where}")
    k0 = int(started[0])
    full.mode = mode_series(truth.t_s, nav.modes, settings.outages_s)
    full.tracking = np.isin(full.mode, (Mode.TRACK.value, Mode.COAST.value))
    full.track_events = track_events(record.events if hasattr(record, "events") else [])
    lost = [e for e in full.track_events if e[1] == "lost"]
    if lost:  # the first loss (the evidence status says whether the track came back)
        full.track_lost_at_s, full.track_lost_reason = float(lost[0][0]), lost[0][2]
    run = slice_run(full, k0)
    tr = slice_truth(truth, k0) if k0 > 0 else truth

    # ---- simulated-correspondence run of the same scenario (comparison)
    sim = simulated_result
    if pending_sim is not None:
        t0 = time.perf_counter()
        sim = pending_sim[1].get()
        pending_sim[0].close()
        pending_sim[0].join()
        timings["simulated_run_wait"] = time.perf_counter() - t0
    elif sim is None and compare_simulated:
        t0 = time.perf_counter()
        sim = run_scenario(scenario, None, seed=seed, truth=truth, progress=progress)
        timings["simulated_run"] = time.perf_counter() - t0
    summary = image_summary(
        scenario, truth, tr, run, settings, record, nav, params, earth, sim, k0, eclipses
    )
    window, notes = steady_state_window(
        settings.steady_state_window_s, float(tr.t_s[-1] - tr.t_s[0])
    )
    gaps = [(a, b, "eclipse") for a, b in summary["gaps"]["eclipse_s"]]
    gaps += [(a, b, "Sun in view") for a, b in summary["gaps"]["sun_in_fov_s"]]
    summary = {
        **evidence_status(
            run, settings.interval_s, settings.outages_s, window, notes, expected_gaps=gaps
        ),
        **summary,
    }
    result = ImageRunResult(scenario, truth, run, summary, record, sim, None, nav, k0)
    if out is not None:
        t0 = time.perf_counter()
        report.write_time_series(out, tr, run)
        record.write_csv(out / "frames.csv")
        figs = report.plot_errors(out, scenario.name, run, summary["gaps"]["intervals_s"])
        figs.append(report.plot_trajectory(out, {scenario.name: truth}))
        figs.append(plot_frame_stats(out, record))
        if "inertia" in summary:
            f = report.plot_inertia(
                out, scenario.name, run, summary["inertia"], summary["gaps"]["intervals_s"]
            )
            if f:
                figs.append(f)
        if sim is not None:
            figs.append(plot_comparison(out, run, sim.run, summary["gaps"]["intervals_s"]))
        if contact_sheet and record.kept:
            figs.append(write_contact_sheet(out, record, run, model, camera, k0))
        timings["report"] = time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
        report.write_json(out / "summary.json", summary)
        report.write_run_report(out, scenario, summary, figs, report_sections(summary))
        result.out_dir = out
    else:
        timings["total"] = time.perf_counter() - t_start
        summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
    return result
