"""Median time of one rendered 752 x 580 frame (PRISMA camera, Tango at 10 m, sensor on), per
backend, on black and in front of the Earth (700 km, looking 30 deg above nadir).

Cases: "gl" / "gl+earth" (target and Earth on the GL context), "numpy" / "numpy+earth", and
"gl+numpy-earth": the GL target over the numpy Earth, which is what "gl+earth" was before the
Earth had a shader (measured in the same run, so the two sit side by side); "gl+earth@0.25" shades
the Earth on a grid of every 4 x 4 pixels (RenderSettings.earth_resolution, default 0.5: a cheaper,
blurrier Earth, its limb still per pixel). The cases run
interleaved, frame by frame, so that a load from other jobs weighs on all of them alike; the
first frame of each case (GL context, shader compilation, texture caches) is not timed.

Run: .venv/bin/python benchmarks/render_frame.py [frames] [--out PATH]
(prints a table; writes JSON, medians in ms with the per-stage medians, to PATH, default
benchmarks/results/render_frame_<date>.json). "median"/"p90": wall time; "cpu": CPU time of the
process, all threads (llvmpipe renders on its own), which a load from other jobs inflates less.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time
from pathlib import Path

import numpy as np

from spacepose.camera import load_camera
from spacepose.models import load_mesh
from spacepose.render import EarthView, RenderSettings, gl_available, gl_backend, gl_earth, render
from spacepose.render.earth import EARTH_RADIUS_M, bluemarble_available
from spacepose.rotations import quat_from_rotvec

RESULTS = Path(__file__).resolve().parent / "results"


def scene():
    """(camera, mesh, q_c_t, t_c, sun_c, EarthView) of the benchmark frame."""
    cam = load_camera("prisma")
    mesh = load_mesh("tango-speed")
    q = quat_from_rotvec(np.array([2.2, -0.4, 0.3]))
    t = np.array([0.2, 0.1, 10.0])
    r_i = np.array([EARTH_RADIUS_M + 700e3, 0.0, 0.0])
    nadir = -r_i / np.linalg.norm(r_i)
    off = np.radians(30.0)
    earth = EarthView.looking(
        r_i, np.cos(off) * nadir + np.sin(off) * np.array([0.0, 0.0, 1.0]), up_i=[0, 0, 1]
    )
    return cam, mesh, q, t, earth.sun_c_from_eci([0.75, 0.35, 0.55]), earth


def _cases(with_gl: bool) -> dict:
    """name -> (backend, with Earth, GL Earth allowed, Earth shading grid scale)."""
    cases = {}
    if with_gl:
        cases |= {"gl": ("gl", False, True, 0.5), "gl+earth": ("gl", True, True, 0.5)}
        cases["gl+numpy-earth"] = ("gl", True, False, 0.5)
        cases["gl+earth@0.25"] = ("gl", True, True, 0.25)
    cases["numpy"] = ("numpy", False, True, 0.5)
    return cases | {"numpy+earth": ("numpy", True, True, 0.5)}


def _frame(case, args, seed):
    """(wall s, CPU s of the process (all threads, llvmpipe's too), per-stage wall s) of one
    render of `case`."""
    backend, with_earth, gl_earth_on, earth_res = case
    cam, mesh, q, t, sun, earth = args
    real = gl_earth.available
    if not gl_earth_on:
        gl_earth.available = lambda: False  # the numpy Earth behind the GL target
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        ev = earth if with_earth else None
        settings = RenderSettings(earth_resolution=earth_res)
        res = render(mesh, cam, q, t, sun, earth=ev, settings=settings, backend=backend, rng=seed)
        return time.perf_counter() - t0, time.process_time() - c0, res.timings_s
    finally:
        gl_earth.available = real


def main(frames: int = 30) -> dict:
    args = scene()
    cases = _cases(gl_available())
    for case in cases.values():
        _frame(case, args, 0)  # warm-up
    load0 = os.getloadavg()
    total = {k: [] for k in cases}
    cpu = {k: [] for k in cases}
    stages = {k: {} for k in cases}
    for i in range(frames):
        for name, case in cases.items():
            dt, dc, st = _frame(case, args, i + 1)
            total[name].append(dt)
            cpu[name].append(dc)
            for k, v in st.items():
                stages[name].setdefault(k, []).append(v)
    cam = args[0]
    return {
        "date": datetime.date.today().isoformat(),
        "image": f"{cam.width}x{cam.height}",
        "frames": frames,
        "earth_texture": "bluemarble" if bluemarble_available() else "procedural",
        "gl_renderer": gl_backend.renderer_name() if gl_available() else None,
        "cpu_count": os.cpu_count(),
        "loadavg_1min_before_after": [round(load0[0], 2), round(os.getloadavg()[0], 2)],
        "cases": {
            name: {
                "median_ms": round(1e3 * float(np.median(total[name])), 1),
                "p90_ms": round(1e3 * float(np.percentile(total[name], 90)), 1),
                "cpu_median_ms": round(1e3 * float(np.median(cpu[name])), 1),
                "stages_median_ms": {
                    k: round(1e3 * float(np.median(v)), 1) for k, v in stages[name].items()
                },
            }
            for name in cases
        },
    }


def table(out: dict) -> str:
    """The cases as a text table (ms)."""
    keys = sorted({k for c in out["cases"].values() for k in c["stages_median_ms"]})
    head = f"{'case':<16}{'median':>8}{'p90':>8}{'cpu':>8}" + "".join(f"{k:>12}" for k in keys)
    rows = [head]
    for name, c in out["cases"].items():
        st = "".join(f"{c['stages_median_ms'].get(k, float('nan')):>12.1f}" for k in keys)
        rows.append(
            f"{name:<16}{c['median_ms']:>8.1f}{c['p90_ms']:>8.1f}{c['cpu_median_ms']:>8.1f}{st}"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frames", nargs="?", type=int, default=30)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    res = main(a.frames)
    path = a.out or RESULTS / f"render_frame_{res['date']}.json"
    path.write_text(json.dumps(res, indent=2) + "\n")
    print(table(res))
    load = res["loadavg_1min_before_after"]
    print(f"({res['image']}, {res['frames']} frames, {res['gl_renderer']}, load {load}; {path})")
