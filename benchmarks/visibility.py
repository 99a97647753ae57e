"""Median time of `models.visible_segments` (hidden-line visibility of Tango, PRISMA camera) over
random poses at 5-20 m: the timing that used to be a wall-clock assert in tests/test_models.py
(spec: < 2 ms on an idle core).

Run: .venv/bin/python benchmarks/visibility.py [--poses 200]  (prints JSON, times in ms)
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from spacepose.camera import load_camera
from spacepose.models import load_wireframe, visible_segments
from spacepose.rotations import dcm_from_quat, random_quaternion


def main(n_poses: int = 200, seed: int = 3) -> dict:
    model, cam = load_wireframe("tango"), load_camera("prisma")
    rng = np.random.default_rng(seed)
    poses = [
        (dcm_from_quat(random_quaternion(rng)), np.array([0.0, 0.0, rng.uniform(5, 20)]))
        for _ in range(n_poses)
    ]
    visible_segments(model, *poses[0], cam)  # warm-up (caches)
    times = []
    for R, t in poses:
        t0 = time.perf_counter()
        visible_segments(model, R, t, cam)
        times.append(time.perf_counter() - t0)
    ms = 1e3 * np.asarray(times)
    return {
        "poses": n_poses,
        "median_ms": round(float(np.median(ms)), 3),
        "p90_ms": round(float(np.percentile(ms, 90)), 3),
        "spec_ms": 2.0,
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200)
    print(json.dumps(main(ap.parse_args().poses), indent=1))
