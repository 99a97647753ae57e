"""Image-loop campaigns (analysis.image_campaign): records, aggregate, resume."""

from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest

from spacepose.analysis.campaign import cached_truth
from spacepose.analysis.image_campaign import image_campaign, image_jobs, run_image_job
from spacepose.errors import InputError
from spacepose.models import load_wireframe
from spacepose.simulation import load_scenario, with_overrides
from spacepose.vision.tracking import associate, detect_lines
from test_images_loop import stand_in_initiator


def _scenario():
    # eclipse until ~92 s, then ~40 lit frames
    return with_overrides(load_scenario("roe3"), {"duration_s": 130.0})


def _stand_in_initializer(image, camera, model_, params):
    """STAND-IN for initialize_pose: the truth sample that best explains the image."""
    truth = cached_truth(_scenario())[0]
    model = load_wireframe("tango")
    seg, c = detect_lines(image, camera)
    score = [
        (len(a), -a.rms_distance_px)
        for a in (
            associate(seg, model, c, q, t, None)
            for q, t in zip(truth.q_c_t, truth.t_c, strict=True)
        )
    ]
    k = max(range(len(score)), key=score.__getitem__)
    return type("P", (), {"q_c_t": truth.q_c_t[k], "t_c": truth.t_c[k]})()


def test_image_campaign_records_aggregates_and_resumes(tmp_path):
    task = partial(run_image_job, initializer=_stand_in_initializer, initiator=stand_in_initiator)
    calls = []

    def counted(job):
        calls.append(job.run_id)
        return task(job)

    base = _scenario().measurements.seed
    res = image_campaign(_scenario(), 2, tmp_path, False, 0, window_s=10.0, task=counted)
    assert calls == [f"images-black-s{base}", f"images-black-s{base + 1}"]
    for r in res.records:
        acq = r["acquisition"]
        assert acq["first_lit_k"] >= 90 and 4 <= acq["frames_from_first_lit_to_track"] <= 30
        # the penumbra: the target is fully lit ~14 s after the first lit frame
        assert acq["first_fully_lit_k"] >= acq["first_lit_k"] + 5
        assert acq["frames_from_fully_lit_to_track"] < acq["frames_from_first_lit_to_track"]
        assert 1 <= acq["init_attempts_before_track"] <= acq["frames_from_first_lit_to_track"]
        assert r["tracking"]["lost_events"] == 0 and r["modes"]["track"] > 0.2
        assert r["position_error_m"]["rms_3d"] < 0.1 and r["runtime_s"]["total"] > 0
        # (the first 5 s of the track weigh the model's symmetric flip: mode "confirm")
        assert r["steady_state_window_s"] == 10.0  # the campaign's window, not the scenario's
        # the status is judged on the same window (not the scenario's 1000 s, which would
        # count the acquisition of a short run), with its reasons in the record
        assert r["status"] in ("ok", "warning") and isinstance(r["status_reasons"], list)
    s = res.summary
    assert s["n_runs"] == s["n_tracked"] == 2 and s["track_losses"]["max"] == 0
    assert s["frames_from_first_lit_to_track"]["n"] == 2
    assert s["frames_from_fully_lit_to_track"]["n"] == s["init_attempts_before_track"]["n"] == 2
    # the stand-in gives no alternatives: each initiation weighs the model's symmetric flip
    assert s["flips_resolved"]["count"] == 2 and s["flips_resolved"]["switched_to_rival"] == 0
    assert all(r["tracking"]["symmetric_rivals"] == 1 for r in res.records)
    data = json.loads((tmp_path / "image_campaign.json").read_text())
    assert data["summary"]["n_runs"] == 2 and len(data["runs"]) == 2
    md = (tmp_path / "image_campaign.md").read_text()
    assert "flips resolved" in md and f"images-black-s{base + 1}" in md
    # resumable: a second call runs nothing and gives the same figures
    again = image_campaign(_scenario(), 2, tmp_path, False, 0, window_s=10.0, task=counted)
    assert len(calls) == 2 and all(r["resumed"] for r in again.records)
    assert np.isclose(
        again.summary["position_rms_3d_m"]["median"], s["position_rms_3d_m"]["median"]
    )


def test_image_jobs_and_a_run_that_never_tracks(tmp_path):
    jobs = image_jobs(_scenario(), 3, earth="background")
    base = _scenario().measurements.seed
    assert [j.run_id for j in jobs] == [f"images-clutter-s{base + i}" for i in range(3)]
    assert jobs[0].meta["earth"] == "background"
    fresh = image_jobs(_scenario(), 2, overrides={"measurements.seed": 101})
    assert [j.seed for j in fresh] == [101, 102]  # seeds after the overrides
    with pytest.raises(InputError):
        image_jobs(_scenario(), 0)

    def never(*_):
        from spacepose.errors import NoPoseFound

        raise NoPoseFound("stand-in failure")

    rec = run_image_job(image_jobs(_scenario(), 1, window_s=30.0)[0], initializer=never)
    assert rec["status"] == "no_track" and not rec["converged"]


def test_tracking_errors_count_wrong_answers_while_tracking():
    """Errors where the run says it tracks; a wrong attitude or position while tracking is a
    silent wrong answer, the same error while not tracking is not."""
    from types import SimpleNamespace

    from spacepose.analysis.image_campaign import tracking_errors

    n = 10
    e_r = np.zeros((n, 3))
    e_r[2, 0] = np.deg2rad(30.0)  # tracking, wrong attitude
    e_r[3, 0] = np.deg2rad(30.0)  # not tracking: not counted
    e_t = np.full((n, 3), 1e-3)
    e_t[8] = [0.0, 0.0, 0.2]  # tracking, 0.2 m at 3 m: > 5 % of the range
    run = SimpleNamespace(
        t_s=np.arange(n, dtype=float),
        tracking=np.array([1, 1, 1, 0, 1, 1, 1, 1, 1, 1], bool),
        e_t=e_t,
        e_r=e_r,
        t_c=np.tile([0.0, 0.0, 3.0], (n, 1)),
        sigma_pos_c=np.full((n, 3), 0.01),
        sigma_att_c=np.full((n, 3), np.deg2rad(1.0)),
    )
    run.sigma_pos_c[1, 2] = 2e-4  # 1 mm error with a 0.2 mm sigma: beyond 3 sigma
    out = tracking_errors(run, window_s=4.0)
    assert out["tracking_samples"] == 9 and out["wrong_tracking_samples"] == 2
    assert out["outside_3sigma_samples"] == 3  # samples 1, 2 and 8 (3: not tracking)
    assert out["silent_wrong_samples"] == 2  # 2 and 8: wrong and beyond 3 sigma
    run.sigma_att_c[2] = np.deg2rad(20.0)  # 30 deg off under a 60 deg 3-sigma: wrong, honest
    assert tracking_errors(run, window_s=4.0)["silent_wrong_samples"] == 1
    assert out["window_samples"] == 5  # t = 5..9, all tracking
    assert np.isclose(out["position_rms_3d_m"], np.sqrt((4 * 3e-6 + 0.04) / 5))
    assert out["attitude_rms_3d_deg"] == 0.0
