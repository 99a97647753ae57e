"""Right and wrong matches with and without the outline test, on the same predictions.

An image-loop run (`analysis.image_run.run_images`, black sky, the loop's defaults) in which,
on every frame the filter updates (TRACK, CONFIRM, COAST), the association is also run with the
outline test off and on (`TrackParams.outline_probe_px` 0 and 3 px) from the very prediction
and covariance the run used, and each match is compared with its model line projected at the
TRUE pose (`rival_association.wrong_matches`): more than 3 px (RMS) off it is wrong, else
right. The test should remove wrong matches (edges inside the target taken for its outline)
and keep the right ones (a true rim whose outer side looks bright: blur, blooming).

Run: .venv/bin/python benchmarks/outline_association.py SCENARIO_OR_TOML [--seed 3801]
     [--duration 300] [--out DIR]   (prints JSON: per variant frames, matches, wrong, right)

Measured: docs/images_loop.md, "The outline test and the symmetric rival's start".
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from rival_association import compare  # noqa: E402

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--seed", type=int, default=3801)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="outline_association_"))
    variants = {"off": 0.0, "on": 3.0}
    res = compare(a.scenario, a.seed, a.duration, out, "outline_probe_px", variants)
    print(json.dumps(res, indent=1))
