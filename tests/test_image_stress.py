"""Image-loop stress sweeps (analysis.image_stress): jobs, the render settings reaching the
renderer, reports with track outcomes, resume."""

from __future__ import annotations

from functools import partial

import pytest

import spacepose.analysis.image_run as image_run
from spacepose.analysis.image_campaign import run_image_job
from spacepose.analysis.image_stress import image_stress, image_stress_jobs
from spacepose.errors import InputError
from test_image_campaign import _scenario, _stand_in_initializer
from test_images_loop import stand_in_initiator


def test_jobs_sweep_the_frame_interval_and_the_sensor_noise():
    sc = _scenario()
    base = sc.measurements.seed
    jobs = image_stress_jobs("interval", sc, "1,2", seeds=2, window_s=10.0)
    assert [j.run_id for j in jobs] == [
        f"images-interval_black_{lv}s_seed{base + i}" for lv in (1, 2) for i in range(2)
    ]
    assert [j.overrides["measurements.interval_s"] for j in jobs] == [1.0, 1.0, 2.0, 2.0]
    noise = image_stress_jobs("noise", sc, "20,90", seeds=1, earth="background")
    assert [j.meta["render"] for j in noise] == [
        {"sensor.read_noise_e": 20.0},
        {"sensor.read_noise_e": 90.0},
    ]
    assert noise[0].run_id == f"images-noise_clutter_20e_seed{base}"
    assert (
        noise[0].meta["series"] == "clutter" and "measurements.interval_s" not in noise[0].overrides
    )
    with pytest.raises(InputError, match="initialises itself"):
        image_stress_jobs("init-error", sc)
    with pytest.raises(InputError, match="multiple"):
        image_stress_jobs("interval", sc, "1.5")
    with pytest.raises(InputError, match="noise levels must be > 0"):
        image_stress_jobs("noise", sc, "0")
    with pytest.raises(InputError, match="unknown image-loop option"):
        image_stress_jobs("noise", sc, "20", loop={"no_such_option": 1})
    with pytest.raises(InputError, match="single"):
        image_stress(("noise", "interval"), sc, levels="1")


def test_the_render_settings_of_a_job_reach_the_renderer(monkeypatch):
    seen = {}

    def fake_run_images(*args, render_settings=None, **kw):
        seen["read_noise_e"] = render_settings.sensor.read_noise_e
        raise image_run.NoPoseFound("stand-in: stop here")

    monkeypatch.setattr(image_run, "run_images", fake_run_images)
    job = image_stress_jobs("noise", _scenario(), "90", seeds=1)[0]
    rec = run_image_job(job)
    assert seen["read_noise_e"] == 90.0 and rec["status"] == "no_track"


def test_image_stress_reports_outcomes_and_resumes(tmp_path):
    task = partial(run_image_job, initializer=_stand_in_initializer, initiator=stand_in_initiator)
    calls = []

    def counted(job):
        calls.append(job.run_id)
        return task(job)

    sc = _scenario()
    res = image_stress("interval", sc, "1,2", 1, tmp_path, workers=0, window_s=10.0, task=counted)
    assert len(calls) == 2
    r = res["interval"]
    assert [row["level"] for row in r.levels] == [1.0, 2.0]
    assert all(row["n_runs"] == 1 for row in r.levels)
    # every run either converged or said it lost the track: never silent
    assert all(row["n_silent"] == 0 for row in r.levels)
    assert sum(row["n_converged"] for row in r.levels) >= 1
    md = (tmp_path / "stress_images-interval.md").read_text()
    assert "image loop: frame interval" in md and "silent divergences" in md
    assert "## Image loop per level" in md and "| black | 2 s | 1 |" in md
    assert "Series = the sky" in md and "sensor-noise seeds" in md
    assert "numerical error" not in md or "0 stopped by a numerical error" in md
    assert (tmp_path / "stress_images-interval_levels.csv").exists()
    again = image_stress("interval", sc, "1,2", 1, tmp_path, workers=0, window_s=10.0, task=counted)
    assert len(calls) == 2 and all(x.get("resumed") for x in again["interval"].records)
