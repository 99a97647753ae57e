"""Resumable campaigns of closed-loop runs on Dask (stress tests, Monte Carlo).

A campaign is a list of :class:`Job` s, each one closed-loop run (truth -> simulated lines ->
MEKF -> errors) of a scenario with dotted-key overrides and a measurement-noise seed.
:func:`run_campaign` runs the jobs on a ``dask.distributed`` cluster (a LocalCluster by default,
or an existing cluster given its scheduler address), or serially in-process (``workers=0``),
and writes each finished run at once to ``out_dir/runs/<run_id>.json`` (atomically). Running
the same campaign again skips the runs whose files exist, so an interrupted campaign loses no
finished work. Layout and scaling: docs/campaigns.md.

The worker function :func:`run_job` lives here (an importable module, so Dask pickles it by
reference), limits BLAS to one thread and caches the truth per process: the truth depends
neither on the measurement nor on the filter settings, so a sweep over those simulates it once
per worker.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import socket
import time
import uuid
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FilterDiverged, InputError, SpaceposeError
from ..validation import check_output_dir, check_run

#: steady-state 3D rms position error below which a run counts as converged (m)
CONVERGED_RMS_M = 0.5
#: seconds to wait for an existing Dask scheduler before giving up
CONNECT_TIMEOUT_S = 5.0
#: format version of the run files
RUN_FILE_VERSION = 1

_RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,150}$")

# progress(done, total, record or None): record is the finished run (None for the first call,
# which reports the runs found on disk)
Progress = Callable[[int, int, dict | None], None]


class CampaignError(SpaceposeError):
    """Some runs of a campaign raised; the finished ones are on disk (re-run to retry)."""

    def __init__(self, message: str, failures: dict[str, str], records: list[dict]):
        super().__init__(message)
        self.failures = failures
        self.records = records


@dataclass(frozen=True)
class Job:
    """One closed-loop run of a campaign.

    run_id: file-name-safe, unique in the campaign (``runs/<run_id>.json``).
    overrides: dotted-key scenario overrides (``with_overrides``).
    seed: measurement-noise seed (None: the scenario's ``measurements.seed``).
    scenario: bundled name, TOML path or a :class:`Scenario` (resolved on the client: the
        workers receive the validated scenario, no files).
    window_s: steady-state window (the last ``window_s`` seconds) of the statistics.
    initial_errors: signed a-priori errors ``{"position_m", "attitude_deg", "velocity_m_s",
        "omega_deg_s"}`` (camera axes) replacing the scenario's; the filter's initial 1-sigma
        stays the scenario's magnitudes (Monte Carlo draws). None: the scenario's errors with
        the filter's sigma = |error| (as ``spacepose run``).
    series: also keep the time series (errors, sigmas, NEES) in ``runs/<run_id>.npz``.
    meta: free JSON-able labels copied into the record (level, series, ...).
    """

    run_id: str
    overrides: dict = field(default_factory=dict)
    seed: int | None = None
    scenario: object = "roe3"
    window_s: float = 1000.0
    initial_errors: dict | None = None
    series: bool = False
    meta: dict = field(default_factory=dict)

    def spec(self) -> dict:
        """JSON form stored in the run file (compared on resume)."""
        sc = self.scenario
        name = sc if isinstance(sc, str) else sc.name
        return _plain(
            {
                "scenario": name,
                "scenario_sha": None if isinstance(sc, str) else scenario_digest(sc),
                "overrides": dict(self.overrides),
                "seed": self.seed,
                "window_s": float(self.window_s),
                "initial_errors": self.initial_errors,
                "series": bool(self.series),
                "meta": dict(self.meta),
            }
        )


# =============================================================================================
# helpers
# =============================================================================================
def _plain(obj):
    """JSON-able copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def scenario_digest(scenario) -> str:
    """Short content hash of a scenario (detects a changed TOML file on resume)."""
    text = json.dumps(scenario.to_dict(), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _truth_key(scenario) -> str:
    d = scenario.to_dict()
    for k in ("measurements", "filter", "outages", "description"):
        d.pop(k, None)
    return json.dumps(d, sort_keys=True, default=str)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _atomic_write_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def run_file(out_dir, run_id: str) -> Path:
    return Path(out_dir) / "runs" / f"{run_id}.json"


def load_series(out_dir, run_id: str) -> dict:
    """Time series of a run written with ``Job(series=True)`` (arrays by name)."""
    path = Path(out_dir) / "runs" / f"{run_id}.npz"
    if not path.exists():
        raise InputError(f"no time series for run {run_id!r} ({path} missing)")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# =============================================================================================
# worker side
# =============================================================================================
_TRUTH_CACHE: OrderedDict = OrderedDict()
_TRUTH_CACHE_SIZE = 4
_ASSET_CACHE: dict = {}
_BLAS_LIMITED = False


_CODE_VERSION: dict | None = None


def code_version() -> dict:
    """spacepose version and, in a git checkout, the commit and whether the tree is dirty
    (provenance only: resume does not compare it)."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        import subprocess

        from .. import __version__

        info = {"spacepose": __version__}
        here = Path(__file__).resolve().parent
        try:
            head = subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                cwd=here,
                capture_output=True,
                text=True,
                timeout=5,
            )
            if head.returncode == 0:
                info["git"] = head.stdout.strip()
                st = subprocess.run(
                    ["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
                    cwd=here.parent,
                    capture_output=True,
                    text=True,
                    timeout=5,
                )
                info["dirty"] = bool(st.stdout.strip())
        except (OSError, subprocess.SubprocessError):
            pass
        _CODE_VERSION = info
    return _CODE_VERSION


def _worker_setup() -> None:
    """Once per process: BLAS to one thread (the filter's matrices are 12x12)."""
    global _BLAS_LIMITED
    if not _BLAS_LIMITED:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
        _BLAS_LIMITED = True


def cached_truth(scenario):
    """(truth, seconds spent, cached?) - simulated once per process per truth configuration."""
    from ..simulation.truth import simulate_truth

    key = _truth_key(scenario)
    if key in _TRUTH_CACHE:
        _TRUTH_CACHE.move_to_end(key)
        return _TRUTH_CACHE[key], 0.0, True
    t0 = time.perf_counter()
    truth = simulate_truth(scenario)
    _TRUTH_CACHE[key] = truth
    while len(_TRUTH_CACHE) > _TRUTH_CACHE_SIZE:
        _TRUTH_CACHE.popitem(last=False)
    return truth, time.perf_counter() - t0, False


def _assets(scenario):
    from ..models import load_wireframe

    model_name = scenario.target.spacecraft.model or "tango"
    key = (str(model_name), json.dumps(scenario.to_dict()["camera"], sort_keys=True, default=str))
    if key not in _ASSET_CACHE:
        _ASSET_CACHE[key] = (load_wireframe(model_name), scenario.camera.load())
    return _ASSET_CACHE[key]


def track_outcome(rec: dict) -> str:
    """What a run's record says of it: "converged" (steady-state 3D rms position below
    CONVERGED_RMS_M, tracking over the whole steady-state window; a track lost and re-acquired
    before the window counts), "lost" (not converged, and the filter said so: it was not
    tracking for part of the window), "crashed" (the filter broke down numerically and the run
    says so with the error), or "silent" (not converged while claiming to track throughout the
    window: the failure a user cannot see, which must never happen)."""
    if rec.get("converged"):
        return "converged"
    if rec.get("status") != "ok":
        return "crashed"
    frac = (rec.get("track") or {}).get("window_tracking_fraction")
    return "silent" if frac is None or frac >= 1.0 else "lost"


def drawn_initial_state(truth, errors: dict, settings):
    """Filter state at t0: truth plus the signed `errors` (camera axes), with the 1-sigma of
    `settings.initial` (the scenario's magnitudes, floored) - i.e. an error drawn from the
    filter's own initial covariance when `errors` is Gaussian with those sigmas."""
    from .run import prior_state

    return prior_state(truth, 0, settings, errors)


class _PriorNees:
    """Wraps a measurement source to record, at each update time, the full 6x6 NEES of the
    predicted (prior) pose: e = [E_T, -E_R] (E_R = angles of R_est R_true^T, so -E_R is the
    true-minus-estimate rotation the covariance describes) against
    ``pose_covariance_camera``."""

    def __init__(self, truth, source):
        self.truth, self.source = truth, source
        self.k: list[int] = []
        self.nees: list[tuple[float, float, float]] = []

    def __call__(self, k, geom, state):
        from ..navigation import predicted_pose
        from ..navigation.mekf import pose_covariance_camera
        from ..rotations import attitude_error_euler

        q, t = predicted_pose(state, geom)
        e = np.concatenate([self.truth.t_c[k] - t, -attitude_error_euler(q, self.truth.q_c_t[k])])
        C = pose_covariance_camera(state, geom)
        try:
            full = float(e @ np.linalg.solve(C, e))
            pos = float(e[:3] @ np.linalg.solve(C[:3, :3], e[:3]))
            att = float(e[3:] @ np.linalg.solve(C[3:, 3:], e[3:]))
        except np.linalg.LinAlgError:
            full = pos = att = float("nan")
        self.k.append(k)
        self.nees.append((full, pos, att))
        return self.source(k, geom, state)


def _nees_stats(t, values, t_end, window_s) -> dict:
    t, v = np.asarray(t, float), np.asarray(values, float)
    if v.size == 0:
        return {"mean": None, "mean_ss": None, "median_ss": None}
    m = t >= t_end - window_s
    return {
        "mean": float(np.nanmean(v)) if np.isfinite(v).any() else None,
        "mean_ss": float(np.nanmean(v[m])) if np.isfinite(v[m]).any() else None,
        "median_ss": float(np.nanmedian(v[m])) if np.isfinite(v[m]).any() else None,
    }


def _inertia_record(run, sc, settings) -> dict | None:
    """The run's inertia estimate against the truth (and the NEES of the two ratios)."""
    from ..navigation.inertia import moment_ratios
    from .run import inertia_summary

    inertia = inertia_summary(run, sc.target.spacecraft.inertia, settings.inertia_prior)
    if inertia is None:
        return None
    st = run.final_state
    _, D = moment_ratios(st.inertia_l)
    sl = st.inertia_slice
    C = D @ st.P[sl, sl][:2, :2] @ D.T
    e = np.asarray(inertia["ratios_estimate"]) - inertia["ratios_truth_about_estimated_axes"]
    try:
        inertia["ratios_nees"] = float(e @ np.linalg.solve(C, e))
    except np.linalg.LinAlgError:
        inertia["ratios_nees"] = None
    return {k: v for k, v in inertia.items() if not k.startswith("tensor_")}


def run_job(job: Job) -> dict:
    """Worker function: one closed-loop run -> record (JSON-able; the time series, if asked
    for, under the private key ``_series``). The scenario must already be resolved."""
    from ..simulation.scenario import with_overrides
    from .run import initial_state, run_filter, settings_from_scenario, simulated_source

    _worker_setup()
    t0 = time.perf_counter()
    sc = with_overrides(job.scenario, job.overrides) if job.overrides else job.scenario
    truth, t_truth, cached = cached_truth(sc)
    model, camera = _assets(sc)
    settings = dataclasses.replace(
        settings_from_scenario(sc, job.seed, model), steady_state_window_s=float(job.window_s)
    )
    if job.initial_errors and "inertia_x" in job.initial_errors:
        from .montecarlo import drawn_inertia_prior

        if settings.inertia_prior is None:
            raise InputError("an inertia-prior draw needs filter.estimate_inertia (Euler model)")
        prior = drawn_inertia_prior(sc, job.initial_errors["inertia_x"])
        settings = dataclasses.replace(settings, inertia_prior=prior)
    if job.initial_errors is None:
        state0 = initial_state(truth, settings)
    else:
        state0 = drawn_initial_state(truth, job.initial_errors, settings)
    recorder = _PriorNees(truth, simulated_source(truth, model, camera, settings))
    status, error, run = "ok", None, None
    try:
        with np.errstate(all="ignore"):
            run = run_filter(truth, model, camera, settings, source=recorder, state0=state0)
    except (np.linalg.LinAlgError, FloatingPointError, InputError, FilterDiverged) as exc:
        # numerical breakdown of the filter itself: a (non-converged) result, not a crash
        status, error = "diverged", f"{type(exc).__name__}: {exc}"
    rec = {
        "version": RUN_FILE_VERSION,
        "run_id": job.run_id,
        "job": job.spec(),
        "status": status,
        "error": error,
        "scenario": sc.name,
        "seed": settings.seed,
        "pixel_noise_px": settings.pixel_noise_px,
        "interval_s": settings.interval_s,
        "dynamics": settings.filter.dynamics,
        "position_error_prior_m": list(settings.initial.position_m),
        "duration_s": float(truth.t_s[-1] - truth.t_s[0]),
        "converged_threshold_m": CONVERGED_RMS_M,
    }
    if run is not None:
        window = float(job.window_s)
        s = run.summary(window)
        t_end = float(run.t_s[-1])
        with np.errstate(divide="ignore", invalid="ignore"):  # a collapsed sigma -> inf
            post = np.sum((run.e_t / run.sigma_pos_c) ** 2, axis=1) + np.sum(
                (run.e_r / run.sigma_att_c) ** 2, axis=1
            )
        kk = np.asarray(recorder.k, int)
        prior = np.asarray(recorder.nees, float).reshape(-1, 3)
        t_prior = run.t_s[kk] if kk.size else np.zeros(0)
        rms = s["position_error_m"]["rms_3d"]
        finite = bool(
            np.isfinite(rms)
            and np.isfinite(s["attitude_error_deg"]["rms_3d"])
            and np.all(np.isfinite(run.e_t))
        )
        rec.update(
            {
                "position_error_m": s["position_error_m"],
                "attitude_error_deg": s["attitude_error_deg"],
                "steady_state_window_s": window,
                "within_3sigma": s["within_3sigma"],
                "measurements": s["measurements"],
                "mean_nis": s["mean_nis"],
                "converged": bool(
                    finite
                    and rms < CONVERGED_RMS_M
                    and s["track"]["window_tracking_fraction"] == 1.0
                ),
                "track": s["track"],
                "inertia": _inertia_record(run, sc, settings),
                "nees": {
                    "posterior_diag_6d": _nees_stats(run.t_s, post, t_end, window),
                    "prior_full_6d": _nees_stats(t_prior, prior[:, 0], t_end, window),
                    "prior_full_position_3d": _nees_stats(t_prior, prior[:, 1], t_end, window),
                    "prior_full_attitude_3d": _nees_stats(t_prior, prior[:, 2], t_end, window),
                },
            }
        )
        if job.series:
            rec["_series"] = {
                "t_s": run.t_s,
                "e_t_m": run.e_t.astype(np.float32),
                "e_r_rad": run.e_r.astype(np.float32),
                "sigma_pos_m": run.sigma_pos_c.astype(np.float32),
                "sigma_att_rad": run.sigma_att_c.astype(np.float32),
                "nees_post_diag": post,
                "t_prior_s": t_prior,
                "nees_prior_full": prior[:, 0],
                "nees_prior_pos": prior[:, 1],
                "nees_prior_att": prior[:, 2],
            }
        timings = dict(run.timings_s)
    else:
        rec["converged"] = False
        timings = {}
    timings["truth"] = t_truth
    timings["total"] = time.perf_counter() - t0
    rec["runtime_s"] = {k: round(float(v), 3) for k, v in timings.items()}
    rec["truth_cached"] = cached
    rec["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    rec["code"] = code_version()
    rec["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return {k: (v if k == "_series" else _plain(v)) for k, v in rec.items()}


# =============================================================================================
# client side
# =============================================================================================
def _resolve_jobs(jobs: Iterable[Job]) -> list[Job]:
    """Validate ids, seeds and overrides on the client (fail before starting a cluster)."""
    from ..simulation.scenario import Scenario, load_scenario, with_overrides

    jobs = list(jobs)
    if not jobs:
        raise InputError("a campaign needs at least one job")
    seen: set[str] = set()
    loaded: dict[str, Scenario] = {}
    checked: set[tuple[str, str]] = set()
    out = []
    for job in jobs:
        if not isinstance(job, Job):
            raise InputError(f"campaign jobs must be Job instances, got {type(job).__name__}")
        if not isinstance(job.run_id, str) or not _RUN_ID.match(job.run_id):
            raise InputError(
                f"run_id {job.run_id!r} must be 1-151 characters of letters, digits, . _ + -"
            )
        if job.run_id in seen:
            raise InputError(f"duplicate run_id {job.run_id!r}")
        seen.add(job.run_id)
        if job.seed is not None and (
            isinstance(job.seed, bool) or not isinstance(job.seed, int | np.integer) or job.seed < 0
        ):
            raise InputError(f"{job.run_id}: seed must be an integer >= 0, got {job.seed!r}")
        if not (isinstance(job.window_s, int | float) and job.window_s > 0):
            raise InputError(f"{job.run_id}: window_s must be > 0, got {job.window_s!r}")
        sc = job.scenario
        if not isinstance(sc, Scenario):
            key = str(sc)
            if key not in loaded:
                loaded[key] = load_scenario(key)
            sc = loaded[key]
        okey = (scenario_digest(sc), json.dumps(_plain(job.overrides), sort_keys=True))
        if okey not in checked:
            try:
                eff = with_overrides(sc, job.overrides) if job.overrides else sc
                check_run(eff)  # size and initial geometry, before any cluster starts
            except SpaceposeError as exc:
                raise InputError(f"{job.run_id}: {exc}") from exc
            if job.window_s > eff.duration_s:
                raise InputError(
                    f"{job.run_id}: steady-state window {job.window_s:g} s is longer than the "
                    f"run ({eff.duration_s:g} s)"
                )
            checked.add(okey)
        out.append(
            dataclasses.replace(job, scenario=sc, seed=None if job.seed is None else int(job.seed))
        )
    return out


def _store(out: Path, rec: dict) -> dict:
    series = rec.pop("_series", None)
    runs = out / "runs"
    if series is not None:
        _atomic_write_npz(runs / f"{rec['run_id']}.npz", series)
        rec["series_file"] = f"runs/{rec['run_id']}.npz"
    # the JSON is the completion marker: written last, atomically
    _atomic_write_text(runs / f"{rec['run_id']}.json", json.dumps(rec, indent=1))
    return rec


def _load_existing(out: Path, job: Job) -> dict | None:
    path = run_file(out, job.run_id)
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None  # unreadable (cannot happen with atomic writes): run it again
    if not isinstance(rec, dict):
        return None  # valid JSON but no run record ("[]", "null"): run it again
    if rec.get("job") != job.spec():
        raise InputError(
            f"{path} was written by a different job (scenario, overrides, seed or window "
            "changed): delete it or use another output folder"
        )
    if job.series and not (out / "runs" / f"{job.run_id}.npz").exists():
        return None
    return rec


def probe_scheduler(address: str, timeout_s: float) -> None:
    """Raise unless a Dask scheduler answers at `address` within `timeout_s` in all.

    distributed's own connect timeout does not hold against a port that accepts the connection
    and then stays silent or answers with something else (it waits for a handshake, or reads a
    bogus frame length): here the whole exchange (connect, handshake, an ``identity`` request)
    runs under one hard deadline, in its own event loop."""
    import asyncio

    from distributed.comm import connect

    async def ask():
        comm = await connect(address, timeout=timeout_s)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    async def bounded():
        return await asyncio.wait_for(ask(), timeout_s)

    try:
        info = asyncio.run(bounded())
    except TimeoutError:
        raise TimeoutError("no Dask handshake (the port answers, but not as a scheduler)") from None
    except (OSError, ValueError) as exc:
        raise exc from None
    except Exception as exc:  # a malformed reply: MemoryError for a bogus frame length, ...
        raise OSError(
            f"the service there is not a Dask scheduler (malformed reply: {type(exc).__name__})"
        ) from None
    if not isinstance(info, dict) or info.get("type") != "Scheduler":
        raise OSError(f"the service there is not a Dask scheduler (identity: {info!r:.80})")


def _connect(workers: int, scheduler_address: str | None, timeout_s: float):
    from distributed import Client, LocalCluster

    if scheduler_address:
        try:
            probe_scheduler(scheduler_address, timeout_s)
            return Client(scheduler_address, timeout=timeout_s), None
        except Exception as exc:  # OSError/TimeoutError (unreachable), ValueError (bad address)
            raise InputError(
                f"cannot reach the Dask scheduler at {scheduler_address!r} within "
                f"{timeout_s:g} s: {type(exc).__name__}: {exc}"
            ) from exc
    with warnings.catch_warnings():
        # without a dashboard the scheduler still serves /health etc. on 8787, or on a random
        # port (with a warning) when another cluster holds it: harmless
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def run_campaign(
    jobs: Iterable[Job],
    out_dir,
    workers: int = 2,
    scheduler_address: str | None = None,
    progress: Progress | None = None,
    *,
    task: Callable[[Job], dict] | None = None,
    connect_timeout_s: float | None = None,
) -> list[dict]:
    """Run `jobs` (skipping those with a run file in ``out_dir/runs``) and return the records
    in job order; records read back from disk carry ``resumed=True``.

    workers: LocalCluster worker processes (1 thread each); 0 = serially in this process.
    scheduler_address: ``tcp://host:8786`` of an existing cluster (then `workers` is unused);
        unreachable within `connect_timeout_s` (default :data:`CONNECT_TIMEOUT_S`, 5 s) ->
        InputError.
    progress(done, total, record): called once with the runs found on disk (record None), then
        after every finished run.
    task: the worker function (default :func:`run_job`); must be importable by the workers.
    Runs that raise are reported together at the end (CampaignError, with the finished records)
    after all other runs finished; an interrupt (KeyboardInterrupt, an exception from
    `progress`) cancels the pending runs. Either way the finished runs are on disk.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise InputError(f"workers must be an integer >= 0, got {workers!r}")
    if scheduler_address is not None and not str(scheduler_address).strip():
        raise InputError("scheduler address must not be empty")
    task = task or run_job
    timeout_s = CONNECT_TIMEOUT_S if connect_timeout_s is None else float(connect_timeout_s)
    out = check_output_dir(out_dir)
    jobs = _resolve_jobs(jobs)
    records: dict[str, dict] = {}
    todo: list[Job] = []
    for job in jobs:
        rec = _load_existing(out, job)
        if rec is None:
            todo.append(job)
        else:
            rec["resumed"] = True
            records[job.run_id] = rec
    serial = workers == 0 and not scheduler_address
    # connect before writing anything: an unreachable scheduler leaves no files behind
    client = cluster = None
    if todo and not serial:
        client, cluster = _connect(workers, scheduler_address, timeout_s)
    total = len(jobs)
    failures: dict[str, str] = {}

    def finish(job, rec):
        rec["run_id"] = job.run_id
        rec = _store(out, rec)
        rec["resumed"] = False
        records[rec["run_id"]] = rec
        if progress is not None:
            progress(len(records), total, rec)

    futures: dict = {}
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
        _atomic_write_text(
            out / "campaign.json",
            json.dumps(
                {
                    "n_jobs": total,
                    "jobs": [{"run_id": j.run_id, **j.spec()} for j in jobs],
                    "updated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                },
                indent=1,
            ),
        )
        if progress is not None:
            progress(len(records), total, None)
        if serial:
            for job in todo:
                try:
                    rec = task(job)
                except Exception as exc:
                    failures[job.run_id] = f"{type(exc).__name__}: {exc}"
                    continue
                finish(job, rec)
        elif todo:
            from distributed import as_completed

            token = uuid.uuid4().hex[:8]
            for job in todo:
                fut = client.submit(task, job, key=f"spacepose-{job.run_id}-{token}", pure=False)
                futures[fut] = job
            for fut in as_completed(list(futures)):
                job = futures[fut]
                try:
                    rec = fut.result()
                except Exception as exc:
                    failures[job.run_id] = f"{type(exc).__name__}: {exc}"
                    continue
                finish(job, rec)
    finally:
        if client is not None:
            pending = [f for f in futures if not f.done()]
            if pending:
                client.cancel(pending)
            client.close()
        if cluster is not None:
            cluster.close()
    ordered = [records[j.run_id] for j in jobs if j.run_id in records]
    if failures:
        first = next(iter(failures.items()))
        raise CampaignError(
            f"{len(failures)} of {total} runs failed (first: {first[0]}: {first[1]}); the "
            f"{len(ordered)} finished runs are in {out / 'runs'}, re-run to retry",
            failures,
            ordered,
        )
    return ordered


def resumed_count(records: list[dict]) -> int:
    """How many records of a campaign were read back from disk instead of run."""
    return sum(1 for r in records if r.get("resumed"))


__all__ = [
    "CONVERGED_RMS_M",
    "CampaignError",
    "Job",
    "load_series",
    "resumed_count",
    "run_campaign",
    "run_job",
    "run_file",
]
