"""Bad input, hostile or careless (issue 14): one test per case and per class of case.

Every rejected input gives one line `error: ...` naming the field or path, exit code 2, in under
2 s, with nothing written and any previous output intact; a result that no measurement backs
exits 1 (or, when the user asked for it, says so with exit 0); Ctrl-C exits 130 with the old
result intact. Most cases are refused before any computation, so the file runs in seconds.
"""

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from spacepose import validation
from spacepose.analysis import report
from spacepose.analysis.run import run_scenario
from spacepose.cli import app
from spacepose.errors import ConfigError, InputError
from spacepose.navigation import (
    FilterConfig,
    LineMeasurements,
    ServicerGeometry,
    initialize_state,
    predict,
    update_lines,
)
from spacepose.orbits import KeplerianElements
from spacepose.simulation.scenario import CameraConfig, load_scenario, with_overrides

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = (ROOT / "examples" / "my_scenario.toml").read_text()
runner = CliRunner()


_ROOT: list[Path] = []


@pytest.fixture(autouse=True)
def _test_root(tmp_path):
    """The folder each test works in: a refused command must leave it exactly as it was."""
    _ROOT[:] = [tmp_path]
    yield


def tree(folder: Path) -> dict:
    return {
        p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else None)
        for p in folder.rglob("*")
    }


def cli(args, code=2, contains=None):
    """Invoke the CLI; assert the exit code and, for code 2: one `error:` line, < 2 s, nothing
    written or changed in the test's folder."""
    before = tree(_ROOT[0])
    t0 = time.perf_counter()
    res = runner.invoke(app, [str(a) for a in args])
    dt = time.perf_counter() - t0
    assert res.exit_code == code, (args, res.output, res.exception)
    if os.environ.get("SPACEPOSE_CASE_LOG"):  # for counting the cases (closing note)
        with open(os.environ["SPACEPOSE_CASE_LOG"], "a") as f:
            f.write(f"{code}\t{' '.join(str(a) for a in args[:2])}\t{dt:.2f}\n")
    if code == 2:
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), (args, res.output)
        assert dt < 2.0, (args, dt)
        assert tree(_ROOT[0]) == before, f"{args}: files written or changed"
    if contains is not None:
        assert contains in res.output, (args, res.output)
    return res


def toml(tmp_path, *replacements, name="s.toml"):
    text = EXAMPLE.replace("duration_s = 3000.0", "duration_s = 30.0")
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text)
    return p


def snapshot(folder: Path) -> dict:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


@pytest.fixture
def old_result(tmp_path):
    """A folder holding a 'previous result' that must survive every failure."""
    d = tmp_path / "prev"
    d.mkdir()
    (d / "summary.json").write_text('{"old": true}')
    (d / "report.md").write_text("old report")
    return d


@pytest.fixture
def fast_report(monkeypatch):
    """Plots replaced by tiny files (the CSV/JSON/Markdown writers stay real): runs that must
    compute take ~1 s."""

    def plot_errors(out, name, run, outages):
        for f in ("position_error.png", "attitude_error.png"):
            (Path(out) / f).write_text(f"stub {run.t_s[-1]}")
        return ["position_error.png", "attitude_error.png"]

    def plot_trajectory(out, truths):
        (Path(out) / "trajectory.png").write_text("stub")
        return "trajectory.png"

    monkeypatch.setattr(report, "plot_errors", plot_errors)
    monkeypatch.setattr(report, "plot_trajectory", plot_trajectory)


def no_partials(parent: Path):
    left = [p.name for p in parent.iterdir() if ".partial-" in p.name or ".old-" in p.name]
    assert not left, left


# =============================================================================================
# A. output paths, seeds and sizes: refused before computing
# =============================================================================================
def test_run_out_is_an_existing_file(tmp_path):
    f = _file(tmp_path, "file.txt")
    cli(["run", "--set", "duration_s=30", "--out", f], contains="is an existing file")
    assert f.read_text() == "keep"


def test_run_out_under_a_file(tmp_path):
    f = _file(tmp_path, "file.txt")
    cli(["run", "--set", "duration_s=30", "--out", f / "sub"], contains="which is a file")


def _read_only(monkeypatch, folder: Path):
    """Root ignores permission bits: make `folder` read-only for the checks' os.access."""
    real = os.access
    folder = folder.resolve()

    def access(path, mode, *a, **k):
        p = Path(path).resolve()
        if (p == folder or folder in p.parents) and mode & os.W_OK:
            return False
        return real(path, mode, *a, **k)

    monkeypatch.setattr(validation.os, "access", access)


def _ro(tmp_path, monkeypatch) -> Path:
    ro = tmp_path / "ro"
    ro.mkdir()
    _read_only(monkeypatch, ro)
    return ro


def _file(tmp_path, name: str) -> Path:
    f = tmp_path / name
    f.write_text("keep")
    return f


def test_run_out_in_a_read_only_folder(tmp_path, monkeypatch):
    ro = _ro(tmp_path, monkeypatch)
    cli(["run", "--set", "duration_s=30", "--out", ro / "out"], contains="is not writable")
    assert not (ro / "out").exists()


def test_run_default_out_in_a_read_only_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _read_only(monkeypatch, tmp_path)
    cli(["run", "--set", "duration_s=30"], contains="is not writable")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("seed", ["-1", "-5"])
def test_run_negative_seed(tmp_path, seed):
    cli(
        ["run", "--set", "duration_s=30", "--seed", seed, "--out", tmp_path / "o"],
        contains="--seed",
    )
    assert not (tmp_path / "o").exists()


def test_table4_negative_seed_leaves_no_folder(tmp_path):
    cli(["reproduce", "table4", "--seed", "-1", "--out", tmp_path / "t4"], contains="--seed")
    assert not (tmp_path / "t4").exists()


def test_table4_out_is_a_file(tmp_path):
    f = _file(tmp_path, "t4")
    cli(["reproduce", "table4", "--out", f], contains="is an existing file")


@pytest.mark.parametrize("spec", ["duration_s=1e15", "step_s=1e-6"])
def test_run_size_beyond_the_stated_maximum(tmp_path, spec):
    cli(["run", "--set", spec, "--out", tmp_path / "o"], contains="more than the maximum")
    assert not (tmp_path / "o").exists()


@pytest.fixture
def image(tmp_path):
    p = tmp_path / "img.png"
    cv2.imwrite(str(p), np.zeros((580, 752), np.uint8))
    return p


def test_init_out_is_an_existing_folder(tmp_path, image):
    cli(["init", image, "--out", tmp_path], contains="is an existing folder")


def test_init_out_under_a_file(tmp_path, image):
    cli(["init", image, "--out", image / "pose.json"], contains="which is a file")


def test_init_out_read_only(tmp_path, image, monkeypatch):
    ro = _ro(tmp_path, monkeypatch)
    cli(["init", image, "--out", ro / "pose.json"], contains="is not writable")


def test_init_debug_is_an_existing_file(tmp_path, image):
    f = _file(tmp_path, "dbg")
    cli(["init", image, "--debug", f], contains="is an existing file")


def _stub_pose(monkeypatch):
    est = SimpleNamespace(
        to_dict=lambda: {"q_c_t": [1.0, 0, 0, 0], "t_c_m": [0, 0, 5.0]},
        hypotheses_tried=1,
        candidates=[],
        reprojection_error_px=0.5,
        runtime_s=0.1,
    )
    import spacepose.vision.pose_init as pi

    monkeypatch.setattr(pi, "initialize_pose", lambda *a, **k: est)


def test_init_on_a_full_device_is_one_line(tmp_path, image, monkeypatch):
    _stub_pose(monkeypatch)

    def full(path, text):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(report, "write_text_atomic", full)
    cli(["init", image, "--out", tmp_path / "pose.json"], contains="No space left on device")


def _eval_folder(tmp_path, labels=None, side=None):
    d = tmp_path / "set"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.zeros((580, 752), np.uint8))
    if labels is not None:
        (d / "labels.json").write_text(json.dumps(labels))
    if side is not None:
        (d / "a.json").write_text(json.dumps(side))
    return d


@pytest.mark.parametrize(
    "q, word",
    [([1.0, 0.0, 0.0], "q_c_t must be a list of 4"), ("1,0,0,0", "q_c_t must be a list of 4")],
)
def test_init_eval_bad_label_quaternion(tmp_path, q, word):
    d = _eval_folder(tmp_path, {"images": [{"image": "a.png", "q_c_t": q, "t_c_m": [0, 0, 5]}]})
    cli(["init-eval", d, "--out", tmp_path / "o"], contains=word)
    assert not (tmp_path / "o").exists()


def test_init_eval_per_image_json_with_a_string_position(tmp_path):
    d = _eval_folder(tmp_path, side={"q_c_t": [1, 0, 0, 0], "t_c_m": "0 0 5"})
    cli(["init-eval", d, "--out", tmp_path / "o"], contains="t_c_m must be a list of 3")


def test_init_eval_malformed_labels_is_not_unlabelled(tmp_path):
    d = _eval_folder(tmp_path, {"images": {"a.png": {"pose": [1, 2, 3]}}})
    cli(["init-eval", d, "--out", tmp_path / "o"], contains="has neither q_c_t")


def test_init_eval_negative_limit(tmp_path):
    d = _eval_folder(tmp_path)
    cli(["init-eval", d, "--limit", "-1", "--out", tmp_path / "o"], contains="--limit")


def test_init_eval_out_is_a_file_or_read_only(tmp_path, monkeypatch):
    d = _eval_folder(tmp_path)
    f = _file(tmp_path, "f")
    cli(["init-eval", d, "--out", f], contains="is an existing file")
    ro = _ro(tmp_path, monkeypatch)
    cli(["init-eval", d, "--out", ro / "o"], contains="is not writable")


@pytest.mark.parametrize(
    "args",
    [
        ["stress", "noise", "--levels", "1", "--seeds", "1", "--workers", "0"],
        ["montecarlo", "--seeds", "1", "--workers", "0"],
        ["reproduce", "stress", "--seeds", "1", "--workers", "0"],
    ],
    ids=["stress", "montecarlo", "reproduce-stress"],
)
def test_campaign_out_is_a_file_or_read_only(tmp_path, monkeypatch, args):
    f = _file(tmp_path, "f")
    cli([*args, "--out", f], contains="is an existing file")
    ro = _ro(tmp_path, monkeypatch)
    cli([*args, "--out", ro / "o"], contains="is not writable")


def test_stress_window_longer_than_the_run(tmp_path):
    toml_p = toml(tmp_path)
    cli(
        ["stress", "noise", "--scenario", toml_p, "--levels", "1", "--seeds", "1"]
        + ["--workers", "0", "--window", "1000", "--out", tmp_path / "o"],
        contains="longer than the run",
    )
    assert not (tmp_path / "o").exists()


# =============================================================================================
# B. transactional output folders: all old or all new
# =============================================================================================
STAGES = ("write_time_series", "plot_errors", "plot_trajectory", "write_json", "write_run_report")


@pytest.mark.parametrize("stage", STAGES)
@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_interrupted_overwrite_leaves_the_previous_result(
    tmp_path, fast_report, monkeypatch, stage, exc
):
    """A failure (or Ctrl-C) injected at each write stage of `run` over a finished run."""
    sc = with_overrides(load_scenario("roe3"), {"duration_s": 20.0})
    out = tmp_path / "run"
    run_scenario(sc, out, seed=1)
    before = snapshot(out)
    assert {"summary.json", "report.md", "errors.csv", "trajectory.png"} <= set(before)
    real = getattr(report, stage)

    def boom(*a, **k):
        if stage == "write_json" or stage == "write_run_report":
            real(*a, **k)  # the file is written, then the failure: still all old
        raise exc("injected")

    monkeypatch.setattr(report, stage, boom)
    with pytest.raises(exc):
        run_scenario(sc, out, seed=2)
    assert snapshot(out) == before
    no_partials(tmp_path)


def test_disk_full_while_writing_a_run(tmp_path, fast_report, monkeypatch):
    """ENOSPC in the middle of the writing: one line, exit 2, the previous run intact."""
    out = tmp_path / "o"
    cli(["run", "--set", "duration_s=20", "--out", out], code=0)
    before = snapshot(out)

    def full(path, obj):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(report, "write_json", full)
    res = runner.invoke(app, ["run", "--set", "duration_s=20", "--seed", "4", "--out", str(out)])
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("error:")]
    assert res.exit_code == 2 and len(lines) == 1 and "No space left on device" in lines[0]
    assert snapshot(out) == before
    no_partials(tmp_path)


def test_ctrl_c_exits_130_and_keeps_the_old_folder(tmp_path, fast_report, monkeypatch):
    """Ctrl-C during CSV formatting: exit 130, not swallowed, old folder intact."""
    sc_out = tmp_path / "o"
    cli(["run", "--set", "duration_s=20", "--out", sc_out], code=0)
    before = snapshot(sc_out)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_csv", interrupted)
    res = cli(["run", "--set", "duration_s=20", "--seed", "9", "--out", sc_out], code=130)
    assert "interrupted" in res.output
    assert snapshot(sc_out) == before
    no_partials(tmp_path)


def test_killed_run_leaves_a_consistent_folder(tmp_path):
    """The real thing: `spacepose run` in a subprocess over a finished run, interrupted by
    SIGINT during the computation and by SIGTERM while it writes its files."""
    out = tmp_path / "o"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    base = [sys.executable, "-m", "spacepose.cli", "run", "--set", "duration_s=20"]
    base += ["--out", str(out)]
    run_scenario(with_overrides(load_scenario("roe3"), {"duration_s": 20.0}), out, seed=1)
    old = snapshot(out)
    for k, (sig, when) in enumerate([(signal.SIGINT, "truth"), (signal.SIGTERM, "write")]):
        log = tmp_path / f"stderr{k}.txt"
        with log.open("w") as err:
            p = subprocess.Popen(base + ["--seed", str(10 + k)], env=env, stdout=err, stderr=err)
            t0 = time.time()
            while time.time() - t0 < 60 and p.poll() is None:
                if when == "write":
                    if any(".partial-" in q.name for q in tmp_path.iterdir()):
                        break
                elif when in log.read_text():
                    break
                time.sleep(0.01)
            p.send_signal(sig)
            rc = p.wait(timeout=60)
        now = snapshot(out)
        text = log.read_text()
        # the folder is all old or all new, never a mix, whenever the signal lands
        assert set(now) == set(old), (rc, text)
        if now == old:  # interrupted before the swap: it must say so (not exit 0)
            assert rc != 0, f"{sig!r} during {when}: exit 0 but the old folder is left"
            assert rc != 130 or "interrupted" in text, text
        else:  # finished (or swapped in) before the signal took effect: all new
            assert all(now[f] != old[f] for f in ("summary.json", "errors.csv")), (rc, text)
            old = now
        no_partials(tmp_path)


_NEAR = "dlambda = -0.5\ndex = 0.0\ndey = 0.0\ndix = 0.0\ndiy = 0.0"


# =============================================================================================
# C. a result that means nothing: refused, or a loud status
# =============================================================================================
@pytest.mark.parametrize(
    "repl, word",
    [
        (("boresight_rtn = [0.0, -1.0, 0.0]", "boresight_rtn = [0.0, 1.0, 0.0]"), "behind"),
        (("dlambda = -15.0", "dlambda = -100000.0"), "no line can be measured"),
        (("dlambda = -15.0\ndex = 0.0\ndey = 1.0\ndix = 0.0\ndiy = 1.0", _NEAR), "inside"),
        (("boresight_rtn = [0.0, -1.0, 0.0]", "boresight_rtn = [1.0, -1.0, 0.0]"), "field of view"),
        (("width = 1024\nheight = 768", "width = 1\nheight = 1"), "too small"),
        (("a_m = 6978137.0", "a_m = 6478137.0"), "sensible atmosphere"),
        (("a_m = 6978137.0", "a_m = 6000000.0"), "inside the Earth"),
    ],
    ids=["behind", "100km", "inside-servicer", "out-of-fov", "1px-camera", "atmosphere", "earth"],
)
def test_implausible_geometry_is_refused(tmp_path, repl, word):
    cli(["run", "--scenario", toml(tmp_path, repl), "--out", tmp_path / "o"], contains=word)
    assert not (tmp_path / "o").exists()


def test_requested_whole_run_outage_is_said(tmp_path, fast_report):
    out = tmp_path / "o"
    res = cli(["run", "--set", "duration_s=20", "--outage", "0:20", "--out", out], code=0)
    assert "warning:" in res.output and "outages cover every measurement time" in res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "warning" and s["evidence"]["epochs_with_lines_used"] == 0


def test_no_measurement_used_fails_loudly(tmp_path, fast_report):
    """Every line gated out (not asked for): exit 1 with the reason; status failed on disk."""
    out = tmp_path / "o"
    res = cli(
        ["run", "--set", "duration_s=20", "--set", "filter.gate_sigma=1e-9", "--out", out], code=1
    )
    assert "not backed by measurements" in res.output and "no line measurement" in res.output
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"


def test_a_diverging_filter_is_a_result_not_bad_input(tmp_path, fast_report, monkeypatch):
    """The filter's own covariance turning NaN: exit 1 naming the time, old folder intact."""
    from spacepose.navigation import inertia_bank  # the run's loop propagates through it

    real = inertia_bank.predict

    def nan_after_5s(state, geom, dt, cfg):
        new = real(state, geom, dt, cfg)
        return replace(new, P=new.P * np.nan) if new.t > 5 else new

    monkeypatch.setattr(inertia_bank, "predict", nan_after_5s)
    res = cli(["run", "--set", "duration_s=20", "--out", tmp_path / "o"], code=1)
    assert "filter diverged at t = 6 s" in res.output and "state.P" in res.output
    assert not (tmp_path / "o").exists()


def test_short_run_says_its_window_is_the_whole_run(tmp_path, fast_report):
    out = tmp_path / "o"
    res = cli(["run", "--set", "duration_s=20", "--out", out], code=0)
    assert "shorter than the steady-state window" in res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "warning" and s["steady_state_window_s"] == 20.0


def test_unreachable_scheduler_that_answers_otherwise(tmp_path, monkeypatch):
    """A TCP port that accepts and stays silent: refused within the timeout, not hung."""
    import socket
    import threading

    from spacepose.analysis import campaign

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    conns = []
    threading.Thread(target=lambda: conns.append(srv.accept()), daemon=True).start()
    monkeypatch.setattr(campaign, "CONNECT_TIMEOUT_S", 1.0)
    t0 = time.perf_counter()
    res = runner.invoke(
        app,
        ["stress", "noise", "--levels", "1", "--seeds", "1", "--out", str(tmp_path / "o")]
        + ["--scheduler", f"tcp://127.0.0.1:{srv.getsockname()[1]}"],
    )
    # 1 s connect timeout; the bound leaves room for a loaded machine (Dask's own default
    # would wait 30 s and more)
    assert time.perf_counter() - t0 < 10.0
    assert res.exit_code == 2 and "cannot reach the Dask scheduler" in res.output
    srv.close()


# =============================================================================================
# D. messages that name the field
# =============================================================================================
@pytest.mark.parametrize(
    "repl, word",
    [
        (("width = 1024", 'width = "wide"'), "camera.width must be an integer"),
        (("width = 1024", "width = 752.7"), "camera.width must be a whole number"),
        (("pixel_pitch_m = 5.5e-6", 'pixel_pitch_m = "5.5e-6"'), "camera.pixel_pitch_m"),
        (("pixel_pitch_m = 5.5e-6", "pixel_pitch_m = [5.5e-6, 1e-6, 2e-6]"), "pixel_pitch_m"),
        (("focal_length_m = 0.025", "K = [[1.0, 2.0], [3.0, 4.0]]"), "camera.K must be numeric"),
        (("pixel_noise_px = 2.0", "pixel_noise_px = 0.0"), "pixel_noise_px must be > 0"),
    ],
    ids=["width-str", "width-float", "pitch-str", "pitch-3", "K-shape", "noise-0"],
)
def test_field_errors_name_the_field(tmp_path, repl, word):
    cli(["run", "--scenario", toml(tmp_path, repl), "--out", tmp_path / "o"], contains=word)


def test_set_unknown_key_blames_the_override_not_the_file(tmp_path):
    res = cli(["run", "--set", "nosuch.key=3", "--out", tmp_path / "o"], contains="nosuch")
    assert "with overrides nosuch.key" in res.output and "roe3.toml" not in res.output


@pytest.mark.parametrize(
    "args, word",
    [
        (["render", "--out", "{t}/r.png", "--scenario", "roe3", "--time", "nan"], "--time"),
        (["render", "--out", "{t}/r.png", "--scenario", "roe3", "--every", "0"], "--every"),
        (["render", "--out", "{t}/f/x.png", "--scenario", "roe3", "--time", "1"], "a file"),
        (["render", "--out", "{t}/r.png", "--pose", "{t}/f"], "pose file"),
        (["dataset", "--out", "{t}/d", "--n", "1", "--min-range", "nan"], "ranges_m"),
        (["dataset", "--out", "{t}/d", "--n", "1", "--min-range", "30", "--max-range", "3"], "min"),
        (["dataset", "--out", "{t}/f", "--n", "1"], "is an existing file"),
        (["run", "--set", "duration_s=nan", "--out", "{t}/o"], "duration_s must be finite"),
        (["run", "--outage", "5:inf", "--out", "{t}/o"], "must be finite"),
        (["run", "--images", "--every", "-1", "--out", "{t}/o"], "--every"),
        (["run", "--seed", "99999999999999999999", "--out", "{t}/o"], "--seed"),
        (["stress", "noise", "--levels", "nan", "--workers", "0", "--out", "{t}/s"], "levels"),
        (["stress", "noise", "--window", "nan", "--workers", "0", "--out", "{t}/s"], "window"),
        (["montecarlo", "--seeds", "0", "--out", "{t}/m"], "--seeds"),
        (["init", "{t}/f", "--camera", "nope"], "unknown camera"),
        (["init-eval", "{t}/nonexist"], "not a folder"),
    ],
)
def test_other_options_are_checked_first(tmp_path, args, word):
    (tmp_path / "f").write_bytes(b"\x89PNG not json")
    cli([a.format(t=tmp_path) for a in args], contains=word)


def test_init_on_a_folder(tmp_path):
    cli(["init", tmp_path], contains="is a folder, not a file")


def test_truncated_jpeg_is_refused(tmp_path):
    img = np.full((580, 752), 80, np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    p = tmp_path / "cut.jpg"
    p.write_bytes(buf.tobytes()[: len(buf) // 2])
    cli(["init", p], contains="truncated")


# =============================================================================================
# E. the Python API raises InputError with the CLI's messages
# =============================================================================================
@pytest.fixture
def geom():
    chief = KeplerianElements(6.978e6, 0.001, 1.7, 0.1, 0.2, 0.3)
    return ServicerGeometry(chief=chief, R_c_rtn=CameraConfig().R_c_rtn)


@pytest.fixture
def state(geom):
    return initialize_state(0.0, [1.0, 0, 0, 0], [0.0, 0.0, 5.0], geom, omega_c=[0.01, 0, 0])


@pytest.mark.parametrize("dt", [1e15, 1e6, math.inf, math.nan, -1.0])
def test_predict_refuses_a_huge_or_bad_step_at_once(state, geom, dt):
    t0 = time.perf_counter()
    with pytest.raises(InputError, match="propagation step dt"):
        predict(state, geom, dt, FilterConfig())
    assert time.perf_counter() - t0 < 0.5


def test_update_with_end_points_not_matching_the_line_count(state, geom):
    k = 2
    meas = LineMeasurements(
        model_p1_t=np.zeros((3, 3)),
        model_p2_t=np.ones((k, 3)),
        normals_c=np.tile([1.0, 0, 0], (k, 1)),
        basis_c=np.zeros((k, 2, 3)),
        variances=np.ones((k, 2)),
        length_px=np.full(k, 50.0),
        edge_index=np.arange(k),
    )
    with pytest.raises(InputError, match="meas.model_p1_t has shape"):
        update_lines(state, geom, meas, FilterConfig())


@pytest.mark.parametrize("seed, word", [(-1, ">= 0"), ("abc", "integer"), (1.5, "integer")])
def test_run_scenario_bad_seed(seed, word, tmp_path):
    sc = with_overrides(load_scenario("roe3"), {"duration_s": 20.0})
    with pytest.raises(InputError, match=f"seed must be .*{word}"):
        run_scenario(sc, tmp_path / "o", seed=seed)
    assert not (tmp_path / "o").exists()


def test_nan_attitude_or_covariance_is_refused(state, geom):
    bad_geom = replace(geom, R_c_rtn=np.full((3, 3), np.nan))
    with pytest.raises(InputError, match="geom.R_c_rtn contains non-finite"):
        predict(state, bad_geom, 1.0, FilterConfig())
    P = state.P.copy()
    P[3, 3] = np.nan
    with pytest.raises(InputError, match="state.P contains non-finite"):
        predict(replace(state, P=P), geom, 1.0, FilterConfig())


def test_initialize_state_nan_time_or_target_behind(geom):
    with pytest.raises(InputError, match="t must be finite"):
        initialize_state(math.nan, [1.0, 0, 0, 0], [0, 0, 5.0], geom)
    with pytest.raises(InputError, match="behind the camera"):
        initialize_state(0.0, [1.0, 0, 0, 0], [0, 0, -5.0], geom)


def test_filter_config_gate_sigma_zero_as_the_loader():
    with pytest.raises(InputError, match="filter.gate_sigma must be finite and > 0"):
        FilterConfig(gate_sigma=0.0)
    with pytest.raises(ConfigError, match="filter.gate_sigma must be > 0"):
        with_overrides(load_scenario("roe3"), {"filter.gate_sigma": 0.0})


def test_with_overrides_accepts_numpy_integers():
    sc = with_overrides(
        load_scenario("roe3"), {"measurements.lines": np.int64(6), "measurements.seed": np.int32(3)}
    )
    assert sc.measurements.lines == 6 and type(sc.measurements.lines) is int
    assert sc.measurements.seed == 3


# =============================================================================================
# the transaction and evidence helpers themselves
# =============================================================================================
def test_staged_dir_all_old_or_all_new(old_result):
    from spacepose.io_atomic import staged_dir

    before = snapshot(old_result)
    with pytest.raises(RuntimeError), staged_dir(old_result) as tmp:
        (tmp / "summary.json").write_text("new")
        raise RuntimeError("half way")
    assert snapshot(old_result) == before
    with staged_dir(old_result) as tmp:
        (tmp / "summary.json").write_text("new")
    assert snapshot(old_result) == {"summary.json": b"new"}
    no_partials(old_result.parent)


def test_staged_dir_recovers_what_a_killed_process_left(old_result):
    """SIGKILL between the two renames: the result set aside is put back, partials removed."""
    from spacepose.io_atomic import staged_dir

    before = snapshot(old_result)
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True
    )
    pid = int(dead.stdout)
    aside = old_result.parent / f".{old_result.name}.old-{pid}-abcdef"
    old_result.rename(aside)
    (old_result.parent / f".{old_result.name}.partial-{pid}-123456").mkdir()
    with pytest.raises(RuntimeError), staged_dir(old_result):
        raise RuntimeError("the next run fails too")
    assert snapshot(old_result) == before
    no_partials(old_result.parent)


def test_campaign_report_files_change_together(tmp_path):
    from spacepose.io_atomic import staged_files

    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "a.json").write_text("run a")
    (tmp_path / "report.md").write_text("old")
    (tmp_path / "table.csv").write_text("old")
    before = snapshot(tmp_path)
    with pytest.raises(KeyboardInterrupt), staged_files(tmp_path) as tmp:
        assert (tmp / "runs" / "a.json").read_text() == "run a"  # run files readable
        (tmp / "table.csv").write_text("new")
        raise KeyboardInterrupt
    assert snapshot(tmp_path) == before
    with staged_files(tmp_path) as tmp:
        (tmp / "table.csv").write_text("new")
        (tmp / "report.md").write_text("new")
    after = snapshot(tmp_path)
    assert after["table.csv"] == after["report.md"] == b"new"
    assert after["runs/a.json"] == b"run a" and len(after) == 3


def test_signals_are_held_during_the_swap():
    from spacepose.io_atomic import held_signals

    done = False
    from spacepose.io_atomic import InterruptedAfterCommit

    with pytest.raises(InterruptedAfterCommit):
        with held_signals():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            done = True
    assert done


def _fake_run(used, t_end=100.0, skipped=None):
    t = np.arange(0.0, t_end + 1.0)
    u = np.zeros(len(t), int)
    u[1:] = used(t[1:])
    return SimpleNamespace(t_s=t, used=u, skipped=skipped or {})


@pytest.mark.parametrize(
    "used, outages, status, word",
    [
        (lambda t: 4, (), "ok", None),
        (lambda t: 0, (), "failed", "no line measurement at any"),
        (lambda t: 4 * (t < 5), (), "failed", "only 4 of 100"),
        (lambda t: 4 * (t < 50), (), "failed", "steady-state window"),
        (lambda t: 0, ((0.0, 200.0),), "warning", "cover every measurement time"),
        (lambda t: 4 * (t < 50), ((50.0, 200.0),), "warning", "whole steady-state window"),
    ],
    ids=["ok", "none", "almost-none", "none-in-window", "asked-whole-run", "asked-window"],
)
def test_evidence_status(used, outages, status, word):
    from spacepose.analysis.evidence import evidence_status

    s = evidence_status(_fake_run(used, skipped={"nothing_visible": 3}), 1.0, outages, 40.0)
    assert s["status"] == status, s
    if word:
        assert any(word in r for r in s["status_reasons"]), s
