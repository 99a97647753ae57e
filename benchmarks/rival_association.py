"""Mis-associations with and without the rival-detection test, on the same predictions.

An image-loop run (`analysis.image_run.run_images`, black sky) in which, on every frame the
filter updates (TRACK, CONFIRM, COAST), the association is also run with the rival test off and
on (`TrackParams.rival_offset_px`) from the very prediction and covariance the run used, and
each match is compared with its model line projected at the TRUE pose: a match whose detected
end-points lie more than 3 px (RMS) off it is counted as wrong. The run itself follows the
loop's defaults (`--rival` sets `ImageLoopParams.update_rival_offset_px` for it).

Run: .venv/bin/python benchmarks/rival_association.py SCENARIO_OR_TOML [--seed 3701]
     [--duration 300] [--out DIR]   (prints JSON: per variant frames, matches, wrong matches)

Measured on the held-out tumble_c (benchmarks/results/images_campaign_tumble_c_black_6x1200s_
s3701/tumble_c.toml), seed 3701, 300 s: off 113 of 2851 (4.0 %), on 88 of 2779 (3.2 %) before
the detections in the gate were dropped too, 77 of 2763 (2.8 %) with them
(docs/images_loop.md, "Rival detections (tried, off)").
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from spacepose.analysis.image_run import run_images
from spacepose.navigation import image_nav
from spacepose.navigation.image_loop_params import ImageLoopParams
from spacepose.rotations import dcm_from_quat
from spacepose.simulation import load_scenario, simulate_truth, with_overrides

WRONG_PX = 3.0


def wrong_matches(a, camera, R, t) -> tuple[int, int]:
    """(matches, matches more than WRONG_PX off their model line at the true pose (R, t))."""
    if not len(a):
        return 0, 0
    p1 = camera.project(a.model_p1_t @ R.T + t)
    p2 = camera.project(a.model_p2_t @ R.T + t)
    d = p2 - p1
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
    e1 = np.einsum("ij,ij->i", a.uv1 - p1, n)
    e2 = np.einsum("ij,ij->i", a.uv2 - p1, n)
    return len(a), int(np.count_nonzero(np.sqrt(0.5 * (e1**2 + e2**2)) > WRONG_PX))


def compare(scenario, seed, duration_s, out, field, variants, params=None) -> dict:
    """On every TRACK / CONFIRM / COAST frame of a black-sky run (`params`: its loop
    parameters), the association again with `TrackParams.<field>` set to each of `variants`
    {name: value}, from the same prediction, counted against the truth: per variant the frames,
    matches, wrong ones (> WRONG_PX off the true edge), right ones and the wrong fraction."""
    sc = with_overrides(
        load_scenario(scenario), {"duration_s": duration_s, "measurements.seed": seed}
    )
    truth = simulate_truth(sc)
    stats = {v: {"frames": 0, "matches": 0, "wrong": 0, "right": 0} for v in variants}
    now = {}
    call, track = image_nav.ImageNavigator.__call__, image_nav.track

    def spy_call(self, k, geom, state):
        now.update(k=k, mode=self.mode.mode.value)
        return call(self, k, geom, state)

    def spy_track(det, q, tc, P, camera, model, tp):
        res = track(det, q, tc, P, camera, model, tp)
        if now.get("mode") in ("track", "confirm", "coast"):
            R, t = dcm_from_quat(truth.q_c_t[now["k"]]), truth.t_c[now["k"]]
            for name, value in variants.items():
                tv = replace(tp, track=replace(tp.track, **{field: value}))
                n, bad = wrong_matches(track(det, q, tc, P, camera, model, tv).association,
                                       det.camera, R, t)  # fmt: skip
                s = stats[name]
                s["frames"] += 1
                s["matches"] += n
                s["wrong"] += bad
                s["right"] += n - bad
        return res

    image_nav.ImageNavigator.__call__, image_nav.track = spy_call, spy_track
    try:
        run_images(sc, out, earth=False, compare_simulated=False, contact_sheet=False,
                   truth=truth, params=params or ImageLoopParams())  # fmt: skip
    finally:
        image_nav.ImageNavigator.__call__, image_nav.track = call, track
    for s in stats.values():
        s["wrong_fraction"] = s["wrong"] / max(s["matches"], 1)
    return {"scenario": sc.name, "seed": seed, "duration_s": duration_s, "variants": stats}


def main(scenario: str, seed: int, duration_s: float, out: Path, rival_px: float) -> dict:
    params = ImageLoopParams(update_rival_offset_px=rival_px)
    variants = {"off": 0.0, "on": 2.5}
    return compare(scenario, seed, duration_s, out, "rival_offset_px", variants, params)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--seed", type=int, default=3701)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--rival", type=float, default=0.0, help="the run's own update_rival_offset_px")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="rival_association_"))
    print(json.dumps(main(a.scenario, a.seed, a.duration, out, a.rival), indent=1))
