"""Camera frames along a scenario: the inputs of the renderer at each truth step, and
`render_scenario` (the `spacepose render --scenario` job)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..rotations import dcm_from_quat


def frame_geometry(truth, k: int, earth: bool = True):
    """(q_c_t, t_c, sun_c, EarthView | None) at truth step k. Camera = servicer frame, so
    R_c_i = R_i_s^T; the Sun direction is servicer -> Sun rotated into the camera."""
    from ..render import EarthView

    R_c_i = dcm_from_quat(truth.q_i_s[k]).T
    sun_c = R_c_i @ truth.sun_i[k]
    view = EarthView(r_i=np.asarray(truth.r_s_i[k]), R_c_i=R_c_i) if earth else None
    return truth.q_c_t[k], truth.t_c[k], sun_c, view


def render_scenario(
    scenario,
    out,
    times_s=None,
    every_s: float | None = None,
    camera=None,
    model: str | None = None,
    earth: bool = True,
    seed: int = 0,
    backend: str = "auto",
    progress=None,
) -> list[dict]:
    """Render the scenario's camera images at `times_s` (or every `every_s` seconds) with
    ground-truth labels. `out` is a PNG path for one frame or a folder for a sequence
    (frame_00000.png + .json, and labels.json). Returns the labels."""
    from ..camera import load_camera
    from ..models import load_mesh
    from ..render.labels import render_pose_to_files
    from ..simulation.truth import simulate_truth

    truth = simulate_truth(scenario)
    cam = load_camera(camera) if camera is not None else scenario.camera.load()
    model = model or scenario.target.spacecraft.model or "tango"
    mesh = load_mesh(model)
    t = np.asarray(truth.t_s)
    if every_s is not None:
        if not every_s > 0:
            raise InputError(f"--every must be > 0 s, got {every_s}")
        times_s = np.arange(t[0], t[-1] + 1e-9, every_s)
    times_s = np.atleast_1d(np.asarray([0.0] if times_s is None else times_s, float))
    if not np.all((times_s >= t[0]) & (times_s <= t[-1])):  # NaN fails too
        raise InputError(f"times must lie within the scenario, [{t[0]:g}, {t[-1]:g}] s")
    idx = np.searchsorted(t, times_s - 1e-9)
    out = Path(out)
    single = len(idx) == 1 and out.suffix.lower() == ".png"
    if not single:
        out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    labels = []
    for j, k in enumerate(idx):
        q, tc, sun, view = frame_geometry(truth, int(k), earth)
        if tc[2] <= 0:
            raise InputError(f"at t = {t[k]:g} s the target is behind the camera")
        png = out if single else out / f"frame_{j:05d}.png"
        _, lab = render_pose_to_files(
            png, mesh, cam, q, tc, sun, view, rng=rng, model=model, backend=backend
        )
        lab["t_s"] = float(t[k])
        lab["scenario"] = scenario.name
        png.with_suffix(".json").write_text(json.dumps(lab, indent=1))
        labels.append(lab)
        if progress is not None:
            progress((j + 1) / len(idx))
    if not single:
        (out / "labels.json").write_text(
            json.dumps({"scenario": scenario.name, "images": labels}, indent=1)
        )
    return labels
