"""Median time of one filter step: propagate (1 s) + update with 4 line normals, for the
12-state filter (the paper's constant-rate model) and the 17-state one (Euler's equations with
the inertia estimated, adaptive process noise), with and without the gravity-gradient torque
(the scenarios' default), and with the empirical differential acceleration (3 more states,
the scenarios' default since stop 39).

Run: .venv/bin/python benchmarks/filter_step.py  (prints JSON with the medians in ms)
"""

from __future__ import annotations

import json
import time

import numpy as np
from threadpoolctl import threadpool_limits

from spacepose import rotations as rot
from spacepose.camera import load_camera
from spacepose.navigation import (
    FilterConfig,
    ServicerGeometry,
    initialize_state,
    line_normals_from_pixels,
    predict,
    update_lines,
)
from spacepose.orbits import KeplerianElements

_EULER = dict(iterations=1, attitude_dynamics="euler", estimate_inertia=True, adaptive_noise=True)
CONFIGS = {
    "12-state, constant rate": (
        dict(iterations=1, attitude_dynamics="constant_rate", adaptive_noise=False),
        False,
    ),
    "17-state, Euler + inertia + adaptive noise": (_EULER, True),
    "17-state, + gravity-gradient torque (the scenarios' default until stop 38)": (
        {**_EULER, "gravity_gradient": True},
        True,
    ),
    "20-state, + empirical acceleration (the scenarios' default since stop 39)": (
        {**_EULER, "gravity_gradient": True, "empirical_accel": True},
        True,
    ),
}


def main(repeats: int = 2000, config: dict | None = None, inertia: bool = False) -> dict:
    chief = KeplerianElements(7078100.0, 0.001, np.deg2rad(98.2), np.deg2rad(189.9), 0.0, 0.0)
    R_c_rtn = np.array([[0.0, 0, -1], [1.0, 0, 0], [0, -1.0, 0]])
    cam = load_camera("prisma")
    rng = np.random.default_rng(0)
    q_c_t = rot.random_quaternion(rng)
    t_c = np.array([0.1, -0.05, 10.0])
    # steady state: one pass (the IEKF only iterates on big steps)
    cfg = FilterConfig(**(config or {"iterations": 1}))
    opts = {}
    if inertia:
        from spacepose.navigation.inertia import InertiaPrior

        # a general tumble, so that the Euler model (and its 11x11 transition) is active
        opts["inertia_prior"] = InertiaPrior(((1.1, 0.05, 0), (0.05, 1.75, 0), (0, 0, 2.25)))
    p1 = rng.uniform(-0.3, 0.3, (4, 3))
    p2 = rng.uniform(-0.3, 0.3, (4, 3))
    R = rot.dcm_from_quat(q_c_t)
    uv1 = cam.project(p1 @ R.T + t_c) + rng.normal(0, 5, (4, 2))
    uv2 = cam.project(p2 @ R.T + t_c) + rng.normal(0, 5, (4, 2))
    times = {"propagate": [], "measurements": [], "update": [], "step": []}
    for i in range(repeats):
        geom0 = ServicerGeometry(chief=chief, R_c_rtn=R_c_rtn)
        state = initialize_state(
            0.0,
            q_c_t,
            t_c,
            geom0,
            omega_c=np.deg2rad([1.6, -1.7, 1.3]),
            sigma_omega_c=np.deg2rad([0.01] * 3),
            **opts,
        )
        if inertia:
            from dataclasses import replace

            state = replace(state, euler_active=True)
        geom = ServicerGeometry(chief=chief.propagate(1.0), R_c_rtn=R_c_rtn)
        t0 = time.perf_counter()
        state = predict(state, geom0, 1.0, cfg)
        t1 = time.perf_counter()
        meas = line_normals_from_pixels(uv1, uv2, cam, 5.0, p1, p2)
        t2 = time.perf_counter()
        state, _ = update_lines(state, geom, meas, cfg)
        t3 = time.perf_counter()
        if i >= 50:  # warm-up
            times["propagate"].append(t1 - t0)
            times["measurements"].append(t2 - t1)
            times["update"].append(t3 - t2)
            times["step"].append(t3 - t0)
    return {k: round(float(np.median(v)) * 1e3, 4) for k, v in times.items()}


if __name__ == "__main__":
    with threadpool_limits(1):  # 12x12 matrices: BLAS threads only add contention
        out = {name: main(1000, cfg, inertia) for name, (cfg, inertia) in CONFIGS.items()}
        print(json.dumps({"median_ms": out}, indent=2))
