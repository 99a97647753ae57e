"""Pose initialization on close-range realistic renders: the target at 3-6 m, larger than the
752 x 580 PRISMA frame and cut by its borders (the image loop's regime at the start of roe3),
black sky or half over the Earth. The other realistic sets (`render.realism`) keep the whole
target inside the frame; this one does not (`make_realistic_dataset(..., margin_px=-250)`: every
vertex within 250 px outside the frame).

Run: .venv/bin/python benchmarks/pose_init_close_range.py [n_images] [seed] [earth_fraction]
     [--out PATH]

Prints JSON, once with the background unknown (`InitParams()`) and once known from the labels
(`dark_background` where no Earth is behind the target, as the image loop knows it): answered,
right (rotation < 10 deg and position < 5 % of the range), precision, and the median / p95
wall time per image; writes it to PATH (default
benchmarks/results/pose_init_close_range_<date>_s<seed>.json). Defaults: 40 images, seed 7117,
earth fraction 0.5 (the set reported in docs/pose_init.md; seed 111, black sky, was the one
looked at while changing the code).
"""

from __future__ import annotations

import argparse
import datetime
import json
import tempfile
from pathlib import Path

from spacepose.camera import load_camera
from spacepose.models import load_wireframe
from spacepose.render.realism import make_realistic_dataset
from spacepose.vision.evaluate import evaluate_folder

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", nargs="?", type=int, default=40)
    ap.add_argument("seed", nargs="?", type=int, default=7117)
    ap.add_argument("earth_fraction", nargs="?", type=float, default=0.5)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    cam = load_camera("prisma")
    model = load_wireframe("tango-speed")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "close"
        make_realistic_dataset(
            a.n, folder, cam, ranges_m=(3.0, 6.0), earth_fraction=a.earth_fraction,
            seed=a.seed, margin_px=-250.0,
        )  # fmt: skip
        blocks = {}
        for bg in ("unknown", "labels"):
            res = evaluate_folder(folder, cam, model, out_dir=Path(tmp) / bg, overlays=False,
                                  background=bg)  # fmt: skip
            blocks[bg] = res.summary["all"]
    out = {
        "date": datetime.date.today().isoformat(),
        "set": {"n": a.n, "seed": a.seed, "earth_fraction": a.earth_fraction,
                "ranges_m": [3.0, 6.0], "margin_px": -250.0},
    }  # fmt: skip
    for bg, s in blocks.items():
        out[f"background_{bg}"] = {
            "answered": s["n_found"],
            "right": s["n_success"],
            "precision": s["precision"],
            "median_runtime_s": s["median_runtime_s"],
            "p95_runtime_s": s["p95_runtime_s"],
        }
    text = json.dumps(out, indent=1)
    print(text)
    path = a.out or RESULTS / f"pose_init_close_range_{out['date']}_s{a.seed}.json"
    path.write_text(text + "\n")


if __name__ == "__main__":
    main()
