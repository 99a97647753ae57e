"""The `spacepose` command: thin wrappers, one-line errors, files written."""

import json

import numpy as np
from typer.testing import CliRunner

from spacepose.cli import app

runner = CliRunner()


def test_scenarios_lists_bundled():
    res = runner.invoke(app, ["scenarios"])
    assert res.exit_code == 0
    for name in ("roe1", "roe2", "roe3"):
        assert name in res.output


def _short_toml(tmp_path):
    """examples/my_scenario.toml cut to 90 s."""
    toml = tmp_path / "short.toml"
    src = open("examples/my_scenario.toml").read()
    toml.write_text(src.replace("duration_s = 3000.0", "duration_s = 90.0"))
    return toml


def test_run_writes_outputs_for_a_users_toml(tmp_path):
    toml = _short_toml(tmp_path)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "--scenario", str(toml), "--out", str(out)])
    assert res.exit_code == 0, res.output
    for f in (
        "truth.csv",
        "estimate.csv",
        "errors.csv",
        "summary.json",
        "report.md",
        "position_error.png",
        "attitude_error.png",
        "trajectory.png",
    ):
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == "my_scenario"
    assert set(s["position_error_m"]) == {"mean", "std", "rms_3d"}
    header = (out / "errors.csv").read_text().splitlines()[0].split(",")
    assert header == ["t_s", "et_c1_m", "et_c2_m", "et_c3_m", "er_c1_deg", "er_c2_deg", "er_c3_deg"]
    data = np.loadtxt(out / "errors.csv", delimiter=",", skiprows=1)
    assert data.shape == (91, 7) and np.all(np.isfinite(data))


def test_bad_scenarios_give_one_line_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    src = open("examples/my_scenario.toml").read()
    cases = {
        "misspelled": src.replace("interval_s = 2.0", "intervl_s = 2.0"),
        "negative": src.replace("interval_s = 2.0", "interval_s = -2.0"),
        "wrong type": src.replace("lines = 6", 'lines = "six"'),
        "unknown model": src.replace('model = "tango"', 'model = "hubble"'),
        "unknown camera": src.replace("width = 1024", 'preset = "nope"\nwidth = 1024'),
        "missing": src.replace('epoch = "2024-03-20T12:00:00Z"\n', ""),
    }
    for what, text in cases.items():
        bad.write_text(text)
        out = tmp_path / what.replace(" ", "_")
        res = runner.invoke(app, ["run", "--scenario", str(bad), "--out", str(out)])
        assert res.exit_code == 2, (what, res.output)
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), (what, res.output)
        assert not out.exists(), f"{what}: output half-written"


def test_run_outage_option_adds_a_gap_and_rejects_bad_specs(tmp_path):
    toml = _short_toml(tmp_path)
    out = tmp_path / "out"
    res = runner.invoke(
        app, ["run", "--scenario", str(toml), "--out", str(out), "--outage", "20:40"]
    )
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["measurements"]["skipped_updates"]["outage"] == 11  # 20, 22, ..., 40 s
    for spec, word in (
        ("20-40", "--outage"),
        ("40:20", "outages.intervals_s"),
        ("a:b", "--outage"),
    ):
        bad = tmp_path / spec.replace(":", "_")
        res = runner.invoke(
            app, ["run", "--scenario", str(toml), "--out", str(bad), "--outage", spec]
        )
        assert res.exit_code == 2, (spec, res.output)
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and word in lines[0], res.output
        assert not bad.exists()


def test_render_errors_are_clear(tmp_path):
    res = runner.invoke(app, ["render", "--out", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "--scenario" in res.output
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps({"q_c_t": [1, 0, 0, 0], "t_c_m": [0, 0, -5]}))
    res = runner.invoke(
        app, ["render", "--pose", str(pose), "--no-earth", "--out", str(tmp_path / "x.png")]
    )
    assert res.exit_code == 2 and "behind" in res.output.lower()


def test_init_rejects_a_blank_image_with_a_reason(tmp_path):
    import cv2

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.zeros((580, 752), np.uint8))
    res = runner.invoke(
        app,
        [
            "init",
            str(blank),
            "--out",
            str(tmp_path / "pose.json"),
            "--debug",
            str(tmp_path / "dbg"),
        ],
    )
    assert res.exit_code == 1
    assert "no pose found" in res.output
    assert not (tmp_path / "pose.json").exists()
    res = runner.invoke(app, ["init", str(tmp_path / "missing.png")])
    assert res.exit_code in (1, 2) and res.output.strip()


def test_init_rejects_a_pair_confidence_outside_0_1(tmp_path):
    import cv2

    img = tmp_path / "img.png"
    cv2.imwrite(str(img), np.zeros((580, 752), np.uint8))
    res = runner.invoke(app, ["init", str(img), "--pair-confidence", "1.5"])
    assert res.exit_code != 0
    assert "pair_min_confidence" in res.output and "Traceback" not in res.output


def test_init_finds_a_rendered_pose(tmp_path):
    from spacepose.camera import load_camera
    from spacepose.models import load_mesh
    from spacepose.render.labels import render_pose_to_files
    from spacepose.rotations import attitude_error_euler, quat_from_rotvec

    q = quat_from_rotvec(np.deg2rad([35.0, -20.0, 10.0]))
    t = np.array([0.2, -0.1, 9.0])
    png = tmp_path / "tango.png"
    render_pose_to_files(
        png,
        load_mesh("tango"),
        load_camera("prisma"),
        q,
        t,
        [0.4, -0.3, -0.87],
        None,
        rng=0,
        model="tango",
    )
    out = tmp_path / "pose.json"
    res = runner.invoke(
        app, ["init", str(png), "--out", str(out), "--debug", str(tmp_path / "dbg")]
    )
    assert res.exit_code == 0, res.output
    pose = json.loads(out.read_text())
    assert {
        "q_c_t",
        "t_c_m",
        "reprojection_error_px",
        "hypotheses",
        "runtime_s",
        "candidates",
    } <= set(pose)
    e_r = np.rad2deg(attitude_error_euler(np.array(pose["q_c_t"]), q))
    assert np.all(np.abs(e_r) < 5.0), e_r
    assert np.linalg.norm(np.array(pose["t_c_m"]) - t) < 0.05 * np.linalg.norm(t)
    assert len(list((tmp_path / "dbg").glob("*.png"))) >= 6
    # the same image told that space is behind the target: the same answer
    out2 = tmp_path / "pose_dark.json"
    res = runner.invoke(app, ["init", str(png), "--out", str(out2), "--dark-background"])
    assert res.exit_code == 0, res.output
    assert np.allclose(json.loads(out2.read_text())["t_c_m"], pose["t_c_m"], atol=0.02)
    # init-eval: an unknown --background is refused with the choices, no traceback
    res = runner.invoke(app, ["init-eval", str(tmp_path), "--background", "sky"])
    assert res.exit_code == 2 and "background" in res.output and "labels" in res.output
    assert "Traceback" not in res.output


def test_run_set_option_overrides_fields_with_clear_errors(tmp_path):
    from spacepose.cli import parse_sets

    assert parse_sets(["filter.dynamics=j2", "measurements.lines=6", "a.b=[1, 2.5]"]) == {
        "filter.dynamics": "j2",
        "measurements.lines": 6,
        "a.b": [1, 2.5],
    }
    toml = _short_toml(tmp_path)
    out = tmp_path / "out"
    args = ["run", "--scenario", str(toml), "--out", str(out)]
    res = runner.invoke(
        app, [*args, "--set", "filter.dynamics=j2", "--set", "measurements.lines=3"]
    )
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["dynamics"] == "j2" and s["lines"] == 3
    for spec, word in (
        ("nokey", "--set"),
        ("filter.dynamic=j2", "filter.dynamic"),
        ("filter.dynamics=x", "filter.dynamics"),
    ):
        bad = tmp_path / "bad"
        res = runner.invoke(app, ["run", "--scenario", str(toml), "--out", str(bad), "--set", spec])
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and word in lines[0], res.output
        assert not bad.exists()


def test_loop_set_reaches_the_image_loop_options_and_names_bad_ones():
    """`--loop-set KEY=VALUE` (run --images, montecarlo --images) sets ImageLoopParams fields,
    dotted into its groups; an unknown key, a group or a bad value is one error line naming it."""
    import pytest

    from spacepose.analysis.image_campaign import image_jobs
    from spacepose.errors import InputError
    from spacepose.navigation.image_loop_params import ImageLoopParams, with_loop_overrides

    p = with_loop_overrides(
        ImageLoopParams(),
        {"clutter_factor": 0, "tracker.track.sigma_px": 1.5, "filter_exclude_tags": ["antenna"]},
    )
    assert p.clutter_factor == 0 and p.tracker.track.sigma_px == 1.5
    assert p.filter_exclude_tags == ("antenna",)
    assert p.tracker.detect == ImageLoopParams().tracker.detect
    for bad, what in (
        ({"nope": 1}, "unknown image-loop option 'nope'"),
        ({"tracker.track.nope": 1}, "TrackParams has"),
        ({"tracker": 1}, "is a group"),
        ({"tracker.track.sigma_px": -1}, "sigma_px"),
    ):
        with pytest.raises(InputError, match=what):
            with_loop_overrides(ImageLoopParams(), bad)
    jobs = image_jobs("roe3", 2, loop={"clutter_factor": 0})
    assert all(j.spec()["meta"]["loop"] == {"clutter_factor": 0} for j in jobs)
    with pytest.raises(InputError, match="unknown image-loop option"):
        image_jobs("roe3", 2, loop={"nope": 1})
    r = runner.invoke(app, ["run", "--loop-set", "clutter_factor=3"])
    assert r.exit_code == 2 and "--loop-set needs --images" in r.output
    r = runner.invoke(app, ["run", "--images", "--loop-set", "nope=3"])
    assert r.exit_code == 2 and "unknown image-loop option 'nope'" in r.output


def test_image_stress_options_are_checked_with_one_error_line(tmp_path):
    """`stress KIND --images` and `reproduce stress --images`: a kind the image loop has no
    meaning for, a level that is not a multiple of the step, or sky options without --images
    get one error line (no run starts)."""
    for args, word in (
        (["stress", "init-error", "--images"], "initialises itself"),
        (["stress", "interval", "--images", "--levels", "1.5"], "multiple"),
        (["stress", "noise", "--images", "--levels", "-5"], "noise levels must be > 0"),
        (["stress", "noise", "--clutter"], "need --images"),
        (["stress", "noise", "--images", "--loop-set", "nope=1"], "unknown image-loop option"),
        (["reproduce", "stress", "--earth"], "need --images"),
    ):
        r = runner.invoke(app, [*args, "--out", str(tmp_path / "s")])
        lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
        assert r.exit_code == 2 and len(lines) == 1 and word in lines[0], (args, r.output)
        assert not (tmp_path / "s" / "runs").exists() or not any(
            (tmp_path / "s" / "runs").iterdir()
        )
