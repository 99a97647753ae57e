"""Campaign resume, one test per branch of `campaign._load_existing` (what decides whether a
finished run is trusted, run again or refused): a missing run file, an unreadable one (empty
or truncated JSON), a run file of a different job, a missing time-series file, a changed
scenario file, and the normal resume. The worker is a cheap stand-in that returns a record of
the right shape (the real worker is exercised in tests/test_campaign.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spacepose.analysis.campaign import Job, resumed_count, run_campaign, run_file
from spacepose.errors import InputError
from spacepose.simulation import load_scenario, save_scenario, with_overrides

CALLS: list[str] = []


def fake_task(job: Job) -> dict:
    """Stand-in worker: a record with the job's spec (and a series when asked for)."""
    CALLS.append(job.run_id)
    rec = {"version": 1, "run_id": job.run_id, "job": job.spec(), "status": "ok", "value": 1.0}
    if job.series:
        rec["_series"] = {"t_s": np.arange(3.0), "e_t_m": np.zeros((3, 3))}
    return rec


@pytest.fixture()
def short():
    return with_overrides(load_scenario("roe3"), {"duration_s": 60.0})


@pytest.fixture(autouse=True)
def _reset_calls():
    CALLS.clear()


def _jobs(sc, n=3, **kw):
    return [Job(f"r{i}", seed=i, scenario=sc, window_s=30.0, **kw) for i in range(n)]


def _run(jobs, out):
    return run_campaign(jobs, out, workers=0, task=fake_task)


def test_complete_campaign_is_resumed_without_running(short, tmp_path):
    _run(_jobs(short), tmp_path)
    assert CALLS == ["r0", "r1", "r2"]
    CALLS.clear()
    recs = _run(_jobs(short), tmp_path)
    assert CALLS == [] and resumed_count(recs) == 3
    assert all(r["value"] == 1.0 for r in recs)


def test_missing_run_file_runs_that_job_only(short, tmp_path):
    _run(_jobs(short), tmp_path)
    run_file(tmp_path, "r2").unlink()
    CALLS.clear()
    recs = _run(_jobs(short), tmp_path)
    assert CALLS == ["r2"] and [r["resumed"] for r in recs] == [True, True, False]


# empty (killed mid-write without atomic writes), truncated, binary, not UTF-8, JSON but no
# record: each is "unreadable" and the run is done again (the last three used to raise)
@pytest.mark.parametrize(
    "content",
    [b"", b'{"version": 1, "run_id": "r1", "job": {', b"\x00\x01", b"\xff\xfe", b"[]", b"null"],
)
def test_unreadable_run_file_is_run_again_and_replaced(short, tmp_path, content):
    _run(_jobs(short), tmp_path)
    run_file(tmp_path, "r1").write_bytes(content)
    CALLS.clear()
    recs = _run(_jobs(short), tmp_path)
    assert CALLS == ["r1"] and [r["resumed"] for r in recs] == [True, False, True]
    assert json.loads(run_file(tmp_path, "r1").read_text())["job"] == _jobs(short)[1].spec()


def test_run_file_of_a_different_job_is_refused(short, tmp_path):
    _run(_jobs(short), tmp_path)
    for changed in (
        Job("r0", {"measurements.pixel_noise_px": 9.0}, seed=0, scenario=short, window_s=30.0),
        Job("r0", seed=7, scenario=short, window_s=30.0),
        Job("r0", seed=0, scenario=short, window_s=20.0),
        Job("r0", seed=0, scenario=short, window_s=30.0, series=True),
    ):
        CALLS.clear()
        with pytest.raises(InputError, match="different job"):
            _run([changed], tmp_path)
        assert CALLS == []  # refused before anything runs
    assert json.loads(run_file(tmp_path, "r0").read_text())["job"]["seed"] == 0  # untouched


def test_missing_series_file_runs_that_job_again(short, tmp_path):
    jobs = _jobs(short, series=True)
    _run(jobs, tmp_path)
    series = tmp_path / "runs" / "r0.npz"
    assert series.exists()
    series.unlink()
    CALLS.clear()
    recs = _run(jobs, tmp_path)
    assert CALLS == ["r0"] and series.exists()
    assert [r["resumed"] for r in recs] == [False, True, True]


def test_changed_scenario_file_is_detected(short, tmp_path):
    path = save_scenario(short, tmp_path / "sc.toml")
    jobs = _jobs(str(path))
    _run(jobs, tmp_path / "out")
    # the same file again: resumed
    CALLS.clear()
    assert resumed_count(_run(_jobs(str(path)), tmp_path / "out")) == 3 and CALLS == []
    # the file edited (another pixel noise) under the same name: refused, nothing runs
    save_scenario(with_overrides(short, {"measurements.pixel_noise_px": 2.0}), path)
    with pytest.raises(InputError, match="different job"):
        _run(_jobs(str(path)), tmp_path / "out")
    assert CALLS == []
