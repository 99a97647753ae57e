"""Runtime of the pose initialization (`vision.initialize_pose`) per image, at 752 x 580 (PRISMA
camera) and 1920 x 1200 (SPEED+ camera), on realistic renders (`render.realism`: random Sun
including back-lit, MLI texture, small parts, blooming, sensor noise; half over the Earth).

Run: .venv/bin/python benchmarks/pose_init_speed.py [n_images] [out.json]

Prints JSON: per resolution the median and 95th percentile of the wall-clock time and of the
process CPU time per image (answered or refused alike; on a loaded machine the CPU time is the
fairer figure), the median time per stage, and how many images were answered. The images are
rendered first (seeded, not timed) into a temporary folder.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from spacepose.camera import load_camera
from spacepose.errors import NoPoseFound
from spacepose.models import load_wireframe
from spacepose.render.realism import make_realistic_dataset
from spacepose.vision import initialize_pose

STAGES = ("image_processing", "hypotheses", "refinement", "verification", "view_sphere")


def bench(camera_name: str, n: int, seed: int, folder: Path) -> dict:
    cam = load_camera(camera_name)
    model = load_wireframe("tango-speed")
    index = make_realistic_dataset(n, folder, cam, earth_fraction=0.5, seed=seed)
    wall, cpu, stages, answered = [], [], [], 0
    for lab in index["images"]:
        img = cv2.imread(str(folder / lab["image"]), cv2.IMREAD_GRAYSCALE)
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            est = initialize_pose(img, cam, model)
            answered += 1
            stages.append(est.timings)
        except NoPoseFound:
            pass
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)

    def stats(v):
        return {"median_s": float(np.median(v)), "p95_s": float(np.percentile(v, 95))}

    return {
        "image": f"{cam.width}x{cam.height}",
        "n_images": n,
        "answered": answered,
        "wall": stats(wall),
        "cpu": stats(cpu),
        "median_stage_s (answered)": {
            k: float(np.median([s.get(k, np.nan) for s in stages])) for k in STAGES
        }
        if stages
        else {},
    }


def main(n: int = 30, out: str | None = None) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, seed in (("prisma", 7001), ("speedplus", 7002)):
            res[name] = bench(name, n, seed, Path(tmp) / name)
    text = json.dumps(res, indent=1)
    print(text)
    if out:
        Path(out).write_text(text + "\n")
    return res


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30, sys.argv[2] if len(sys.argv) > 2 else None)
