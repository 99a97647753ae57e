"""Campaign engine (resume, interrupts, Dask), stress sweeps, Monte Carlo and their CLI.

Every run here is a SHORT roe3 (60 s, steady-state window 30 s): the tests check the machinery
and the file formats, not the filter's accuracy.
"""

from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from spacepose.analysis.campaign import (
    CampaignError,
    Job,
    resumed_count,
    run_campaign,
    run_file,
    run_job,
)
from spacepose.analysis.montecarlo import draw_initial_errors, montecarlo, nees_bounds
from spacepose.analysis.stress import (
    LEVEL_COLUMNS,
    RUN_COLUMNS,
    parse_levels,
    stress,
    stress_jobs,
)
from spacepose.cli_campaign import register
from spacepose.errors import InputError
from spacepose.simulation import load_scenario, save_scenario, with_overrides

DURATION = 60.0
WINDOW = 30.0


@pytest.fixture(scope="module")
def short():
    return with_overrides(load_scenario("roe3"), {"duration_s": DURATION})


def _jobs(sc, n=3, **kw):
    return [Job(f"r{i}", seed=i, scenario=sc, window_s=WINDOW, **kw) for i in range(n)]


def _mtimes(out):
    return {p.stem: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}


# ---------------------------------------------------------------------------------------------
# levels and job lists
# ---------------------------------------------------------------------------------------------
def test_parse_levels():
    assert parse_levels("1,2,5,10") == (1.0, 2.0, 5.0, 10.0)
    assert parse_levels(" 0.5 , 1e0 ") == (0.5, 1.0)
    assert parse_levels([3, 4]) == (3.0, 4.0)
    assert parse_levels(None) is None
    for bad in ("", " ", "1,,2", "1,a", "x", "1,nan", "1,inf", "2,2", [], "1,"):
        with pytest.raises(InputError):
            parse_levels(bad)


def test_stress_jobs(short):
    jobs = stress_jobs("interval", short, None, seeds=2)
    assert len(jobs) == 7 * 2 * 2  # paper's intervals x (keplerian, j2) x seeds
    assert {j.overrides["filter.dynamics"] for j in jobs} == {"keplerian", "j2"}
    assert jobs[0].seed == short.measurements.seed  # seed index 0 = `spacepose run`
    ie = stress_jobs("init-error", short, "0.5", seeds=1)
    assert ie[0].overrides["filter.position_error_m"] == [0.5, 0.5, 0.5]
    noise = stress_jobs("noise", short, "2", seeds=1, overrides={"truth.drag": False})
    assert noise[0].overrides == {"truth.drag": False, "measurements.pixel_noise_px": 2.0}
    assert len({j.run_id for j in stress_jobs("noise", short, None, seeds=3)}) == 18
    with pytest.raises(InputError, match="unknown stress kind"):
        stress_jobs("bias", short)
    with pytest.raises(InputError, match="multiple"):
        stress_jobs("interval", short, "1.5")
    with pytest.raises(InputError, match="> 0"):
        stress_jobs("noise", short, "0,1")
    for seeds in (0, -3, 1.5, True):
        with pytest.raises(InputError, match="seeds"):
            stress_jobs("noise", short, "1", seeds=seeds)


def test_bad_campaign_inputs(short, tmp_path):
    ok = Job("a", scenario=short, window_s=WINDOW)
    cases = [
        ([], {}),
        ([ok, ok], {}),
        ([Job("a/b", scenario=short, window_s=WINDOW)], {}),
        ([Job("a", seed=-1, scenario=short, window_s=WINDOW)], {}),
        ([Job("a", scenario=short, window_s=2 * DURATION)], {}),
        ([Job("a", {"measurements.pixel_nois": 1}, scenario=short, window_s=WINDOW)], {}),
        ([Job("a", {"measurements.interval_s": -1}, scenario=short, window_s=WINDOW)], {}),
        ([Job("a", scenario="no-such-scenario", window_s=WINDOW)], {}),
        ([ok], {"workers": -1}),
        ([ok], {"workers": 1.5}),
        ([ok], {"scheduler_address": " "}),
    ]
    for jobs, kw in cases:
        with pytest.raises(InputError):
            run_campaign(jobs, tmp_path / "bad", **kw)
    assert not (tmp_path / "bad").exists()


def test_unreachable_scheduler_fails_fast(short, tmp_path, monkeypatch):
    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        run_campaign(
            _jobs(short, 1), tmp_path, scheduler_address="tcp://127.0.0.1:1", connect_timeout_s=1
        )
    assert not (tmp_path / "runs").exists()  # nothing written
    # "fast" = the timeout given is the one the probe gets, as its one hard deadline (no clock
    # read in the test; loopback only)
    from spacepose.analysis import campaign

    seen = {}

    def refusing_probe(address, timeout_s):
        seen.update(address=address, timeout=timeout_s)
        raise OSError("refused")

    monkeypatch.setattr(campaign, "probe_scheduler", refusing_probe)
    with pytest.raises(InputError, match="within 1.5 s"):
        run_campaign(
            _jobs(short, 1), tmp_path, scheduler_address="tcp://127.0.0.1:2", connect_timeout_s=1.5
        )
    assert seen == {"address": "tcp://127.0.0.1:2", "timeout": 1.5}


# ---------------------------------------------------------------------------------------------
# resume
# ---------------------------------------------------------------------------------------------
def test_resume_runs_only_missing(short, tmp_path):
    calls = []

    def counting(job):
        calls.append(job.run_id)
        return run_job(job)

    seen = []
    recs = run_campaign(
        _jobs(short), tmp_path, workers=0, task=counting, progress=lambda *a: seen.append(a[:2])
    )
    assert calls == ["r0", "r1", "r2"] and resumed_count(recs) == 0
    assert seen == [(0, 3), (1, 3), (2, 3), (3, 3)]
    r = json.loads(run_file(tmp_path, "r1").read_text())
    for key in ("position_error_m", "attitude_error_deg", "converged", "nees", "runtime_s"):
        assert key in r
    assert len(r["position_error_m"]["mean"]) == 3 and len(r["attitude_error_deg"]["std"]) == 3
    assert r["converged"] is True and r["status"] == "ok"
    assert r["nees"]["prior_full_6d"]["mean_ss"] > 0
    assert not list((tmp_path / "runs").glob("*.tmp"))  # atomic writes leave no temporaries

    before = _mtimes(tmp_path)
    run_file(tmp_path, "r1").unlink()  # "killed" before r1 was written
    calls.clear()
    recs = run_campaign(_jobs(short), tmp_path, workers=0, task=counting)
    assert calls == ["r1"]
    assert [r["run_id"] for r in recs] == ["r0", "r1", "r2"]
    assert [r["resumed"] for r in recs] == [True, False, True]
    after = _mtimes(tmp_path)
    assert after["r0"] == before["r0"] and after["r2"] == before["r2"]
    # same seed and settings -> the re-run reproduces the deleted result exactly
    assert recs[1]["position_error_m"] == r["position_error_m"]

    calls.clear()
    assert resumed_count(run_campaign(_jobs(short), tmp_path, workers=0, task=counting)) == 3
    assert calls == []


def test_resume_detects_changed_job(short, tmp_path):
    run_campaign(_jobs(short, 1), tmp_path, workers=0)
    changed = [
        Job("r0", {"measurements.pixel_noise_px": 9}, seed=0, scenario=short, window_s=WINDOW)
    ]
    with pytest.raises(InputError, match="different job"):
        run_campaign(changed, tmp_path, workers=0)


def test_failing_run_is_reported_and_retried_serial(short, tmp_path):
    with pytest.raises(CampaignError) as info:
        run_campaign(_jobs(short), tmp_path, workers=0, task=flaky_task)
    assert set(info.value.failures) == {"r1"}
    assert sorted(_mtimes(tmp_path)) == ["r0", "r2"]
    recs = run_campaign(_jobs(short), tmp_path, workers=0)
    assert [r["resumed"] for r in recs] == [True, False, True]


def flaky_task(job):
    """A worker that crashes on one run (importable: pickled by reference/value for Dask)."""
    if job.run_id == "r1":
        raise RuntimeError("simulated worker crash")
    return run_job(job)


class Stop(Exception):
    pass


@pytest.fixture()
def by_value():
    import cloudpickle

    mod = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(mod)
    yield
    cloudpickle.unregister_pickle_by_value(mod)


@pytest.fixture(scope="module")
def dask_cluster():
    """One existing 1-worker cluster, reached by address like a remote one."""
    import logging
    import warnings

    from distributed import LocalCluster

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cluster = LocalCluster(
            n_workers=1,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    yield cluster.scheduler_address
    cluster.close()


def test_dask_campaign_interrupted_then_resumed(short, tmp_path, by_value, dask_cluster):
    import os
    import socket

    jobs = _jobs(short, 4)
    # 1) a run crashes on the worker: the others finish and are on disk
    with pytest.raises(CampaignError) as info:
        run_campaign(jobs, tmp_path, scheduler_address=dask_cluster, task=flaky_task)
    assert set(info.value.failures) == {"r1"}
    assert "simulated worker crash" in info.value.failures["r1"]
    before = _mtimes(tmp_path)
    assert sorted(before) == ["r0", "r2", "r3"]
    # 2) re-run on a fresh LocalCluster (the default path): only the missing run executes
    recs = run_campaign(jobs, tmp_path, workers=1)
    assert [r["run_id"] for r in recs if not r["resumed"]] == ["r1"]
    after = _mtimes(tmp_path)
    assert all(after[k] == v for k, v in before.items())
    assert recs[1]["worker"] != f"{socket.gethostname()}:{os.getpid()}"  # ran in a worker

    # 3) an interrupt (here: from the progress callable) cancels the pending runs
    out2 = tmp_path / "interrupted"

    def stop_after_one(done, total, rec):
        if rec is not None:
            raise Stop

    with pytest.raises(Stop):
        run_campaign(jobs, out2, scheduler_address=dask_cluster, progress=stop_after_one)
    n_done = len(_mtimes(out2))
    # the client writes the run files: the first finished run is written, then its progress
    # call raises and the other three are cancelled, whatever Dask's scheduling
    assert n_done == 1
    calls = []

    def counting(job):
        calls.append(job.run_id)
        return run_job(job)

    recs = run_campaign(jobs, out2, workers=0, task=counting)
    assert len(calls) == 4 - n_done and resumed_count(recs) == n_done


# ---------------------------------------------------------------------------------------------
# reports
# ---------------------------------------------------------------------------------------------
def _csv(path):
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def test_stress_outputs(short, tmp_path):
    res = stress("noise", short, "1,5", seeds=2, out_dir=tmp_path, workers=0, window_s=WINDOW)
    header, rows = _csv(tmp_path / "stress_noise.csv")
    assert header == RUN_COLUMNS and len(rows) == 4
    for col in ("level", "seed", "series", "et_mean_c3_m", "er_std_c2_deg", "converged"):
        assert col in header
    assert {r[header.index("level")] for r in rows} == {"1", "5"}
    lheader, lrows = _csv(tmp_path / "stress_noise_levels.csv")
    assert lheader == LEVEL_COLUMNS and len(lrows) == 2
    md = (tmp_path / "stress_noise.md").read_text()
    assert "| keplerian | 1 px | 2/2 |" in md and "Figures 15-16" in md
    for f in ("position", "attitude", "rms"):
        assert (tmp_path / f"stress_noise_{f}.png").stat().st_size > 1000
    assert [r["n_runs"] for r in res.levels] == [2, 2]

    res = stress("interval", short, "2", seeds=1, out_dir=tmp_path, workers=0, window_s=WINDOW)
    header, rows = _csv(tmp_path / "stress_interval.csv")
    assert {r[header.index("series")] for r in rows} == {"keplerian", "j2"}
    assert "| j2 | 2 s |" in (tmp_path / "stress_interval.md").read_text()


def test_montecarlo_outputs(short, tmp_path):
    d1, d2 = draw_initial_errors(short, 3), draw_initial_errors(short, 4)
    assert d1 == draw_initial_errors(short, 3) and d1 != d2
    assert any(v < 0 for v in d1["position_m"] + d2["position_m"])  # signed draws
    res = montecarlo(short, seeds=3, out_dir=tmp_path, workers=0, window_s=WINDOW)
    header, rows = _csv(tmp_path / "montecarlo.csv")
    assert len(rows) == 3 and "init_att_c3_deg" in header and "nees_prior_full_ss" in header
    j = json.loads((tmp_path / "montecarlo.json").read_text())
    lo, hi = nees_bounds(3, 6)
    assert j["nees"]["prior_full_6d"]["bounds_95"] == pytest.approx([lo, hi])
    assert j["n_runs"] == 3 and j["initial_sigmas"]["attitude_deg"] == [1.0, 1.0, 10.0]
    assert "ANEES" in (tmp_path / "montecarlo.md").read_text()
    assert (tmp_path / "montecarlo_nees.png").exists()
    assert res.records[0]["job"]["initial_errors"] == draw_initial_errors(
        short, short.measurements.seed
    )


def test_nees_bounds():
    from scipy.stats import chi2

    assert nees_bounds(1, 6) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 6)))
    lo, hi = nees_bounds(50, 6)
    assert lo < 6 < hi and hi - lo < 2


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cli():
    app, rep = typer.Typer(), typer.Typer()
    app.add_typer(rep, name="reproduce")
    register(app, rep)
    return app


@pytest.mark.parametrize(
    "args, msg",
    [
        (["stress", "foo"], "unknown stress kind"),
        (["stress", "noise", "--levels", ""], "levels"),
        (["stress", "noise", "--levels", "1,x"], "levels"),
        (["stress", "noise", "--seeds", "0"], "--seeds"),
        (["montecarlo", "--seeds", "-2"], "--seeds"),
        (["reproduce", "stress", "--seeds", "0"], "--seeds"),
        (["stress", "interval", "--levels", "2.5"], "multiple"),
        (["stress", "noise", "--workers", "-1"], "workers"),
        (["stress", "noise", "--scenario", "nope"], "unknown scenario"),
    ],
)
def test_cli_bad_input(cli, tmp_path, args, msg):
    r = CliRunner().invoke(cli, [*args, "--out", str(tmp_path)] if args[0] != "reproduce" else args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and msg in lines[0] and lines[0].startswith("error:")


def test_cli_unreachable_scheduler(cli, tmp_path, monkeypatch):
    import spacepose.analysis.campaign as campaign

    monkeypatch.setattr(campaign, "CONNECT_TIMEOUT_S", 1.0)
    r = CliRunner().invoke(
        cli, ["stress", "noise", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path)]
    )
    assert r.exit_code == 2 and "cannot reach the Dask scheduler" in r.output


def test_cli_stress_runs(cli, short, tmp_path):
    path = save_scenario(short, tmp_path / "short.toml")
    args = ["stress", "init-error", "--scenario", str(path), "--levels", "0.1", "--seeds", "1"]
    args += ["--workers", "0", "--window", str(WINDOW), "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o" / "stress_init-error.md").exists()
    r = CliRunner().invoke(cli, args)  # resumed: nothing runs again
    assert r.exit_code == 0 and "1 on disk" in r.output
    assert np.isfinite(float(_csv(tmp_path / "o" / "stress_init-error.csv")[1][0][7]))


def test_cli_montecarlo_runs(cli, short, tmp_path):
    path = save_scenario(short, tmp_path / "short.toml")
    args = ["montecarlo", "--scenario", str(path), "--seeds", "2", "--workers", "0"]
    r = CliRunner().invoke(cli, [*args, "--window", str(WINDOW), "--out", str(tmp_path / "mc")])
    assert r.exit_code == 0, r.output
    assert "2/2 converged" in r.output and "ANEES" in r.output
    assert (tmp_path / "mc" / "montecarlo.json").exists()
