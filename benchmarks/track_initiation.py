"""Median time of one track initiation (`navigation.initiation.initiate`): the batch fit of 5
epochs of the paper's 4 lines (5 px noise) from Table 3's a-priori state on roe3 (two-body truth,
the 17-state default filter), over 10 noise seeds; and of the same fit from 6 pose fixes without
a prior (the image loop's case).

Run: .venv/bin/python benchmarks/track_initiation.py  (prints JSON with the medians in ms)
"""

from __future__ import annotations

import json
import time

import numpy as np
from threadpoolctl import threadpool_limits

from spacepose.analysis.run import (
    geometry_at,
    prior_state,
    settings_from_scenario,
    simulated_source,
)
from spacepose.models import load_wireframe
from spacepose.navigation.initiation import LineFix, PoseFix, initiate
from spacepose.simulation.scenario import TWO_BODY_TRUTH, load_scenario, with_overrides
from spacepose.simulation.truth import simulate_truth

TWO_BODY = {**TWO_BODY_TRUTH, "duration_s": 20.0}


def main(seeds: int = 10) -> dict:
    sc = with_overrides(load_scenario("roe3"), TWO_BODY)
    truth = simulate_truth(sc)
    model, cam = load_wireframe("tango"), sc.camera.load()
    lines_ms, poses_ms = [], []
    C = np.diag([1e-4] * 3 + [np.deg2rad(0.5) ** 2] * 3)
    for seed in range(1, seeds + 1):
        st = settings_from_scenario(sc, seed=seed)
        src = simulated_source(truth, model, cam, st)
        fixes = [
            LineFix(
                float(truth.t_s[k]), src(k, geometry_at(truth, k), None)[0], geometry_at(truth, k)
            )
            for k in range(1, 6)
        ]
        prior = prior_state(truth, 0, st)
        t0 = time.perf_counter()
        res = initiate(fixes, st.filter, prior=prior)
        lines_ms.append(1e3 * (time.perf_counter() - t0))
        assert res.ok, res.reason
        pf = [
            PoseFix(float(truth.t_s[k]), truth.q_c_t[k], truth.t_c[k], C, geometry_at(truth, k))
            for k in range(0, 12, 2)
        ]
        t0 = time.perf_counter()
        res = initiate(pf, st.filter, inertia_prior=st.inertia_prior)
        poses_ms.append(1e3 * (time.perf_counter() - t0))
        assert res.ok, res.reason
    return {
        "5 line epochs + Table 3 prior": float(np.median(lines_ms)),
        "6 pose fixes, no prior": float(np.median(poses_ms)),
    }


if __name__ == "__main__":
    with threadpool_limits(1):
        print(json.dumps({"median_ms": main()}, indent=2))
