"""How far the filter's dynamics alone drift over roe3's final eclipse (4356-5926 s).

The MEKF state is set to the exact truth at the eclipse entry (pose, relative velocity and
rate; `rate_model="inertial"`) and propagated with `navigation.predict` only, without any
measurement. The pose error against the truth is then what no vision could remove during the
eclipse: the coasting limit of the filter's constant-rate attitude and Keplerian ROE models
against the full-force truth and Euler's equations.

Run: .venv/bin/python benchmarks/eclipse_coast.py [--start 4356] [--attitude-dynamics euler]
         [--inertia-scale 1.1,1,0.9]   (prints JSON; the scale perturbs the filter's inertia)
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from spacepose.analysis.run import geometry_at
from spacepose.navigation import FilterConfig, initialize_state, predict
from spacepose.navigation.mekf import predicted_pose
from spacepose.rotations import dcm_from_quat
from spacepose.simulation import load_scenario, simulate_truth


def main(
    start_s: float = 4356.0,
    scenario: str = "roe3",
    attitude_dynamics: str = "constant_rate",
    inertia_scale=(1.0, 1.0, 1.0),
) -> dict:
    sc = load_scenario(scenario)
    truth = simulate_truth(sc)
    inertia = np.diag(sc.target.spacecraft.inertia) * np.asarray(inertia_scale, float)
    k0 = int(np.searchsorted(truth.t_s, start_s))
    geom = geometry_at(truth, k0)
    state = initialize_state(
        truth.t_s[k0],
        truth.q_c_t[k0],
        truth.t_c[k0],
        geom,
        v_c=geom.R_c_rtn @ truth.rho_dot_rtn[k0],
        omega_c=dcm_from_quat(truth.q_c_t[k0]) @ truth.omega_t[k0],
    )
    cfg = FilterConfig(attitude_dynamics=attitude_dynamics, inertia_kg_m2=tuple(inertia))
    t, pos, att = [], [], []
    for k in range(k0 + 1, len(truth.t_s)):
        state = predict(state, geom, truth.t_s[k] - truth.t_s[k - 1], cfg)
        geom = geometry_at(truth, k)
        q, t_c = predicted_pose(state, geom)
        dR = dcm_from_quat(q) @ dcm_from_quat(truth.q_c_t[k]).T
        t.append(truth.t_s[k])
        pos.append(float(np.linalg.norm(t_c - truth.t_c[k])))
        att.append(float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))))
    t, pos, att = map(np.asarray, (t, pos, att))
    return {
        "scenario": scenario,
        "attitude_dynamics": attitude_dynamics,
        "filter_inertia_kg_m2": inertia.tolist(),
        "truth_inertia_kg_m2": np.diag(sc.target.spacecraft.inertia).tolist(),
        "coast_s": [float(truth.t_s[k0]), float(t[-1])],
        "position_error_m": {"max": pos.max(), "end": pos[-1]},
        "attitude_error_deg": {"max": att.max(), "end": att[-1]},
        "every_200_s": [
            {"t_s": float(ti), "position_m": float(p), "attitude_deg": float(a)}
            for ti, p, a in zip(t[99::200], pos[99::200], att[99::200], strict=True)
        ],
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=float, default=4356.0, help="coast start [s]")
    ap.add_argument("--scenario", default="roe3")
    ap.add_argument("--attitude-dynamics", default="constant_rate", help="or euler")
    ap.add_argument(
        "--inertia-scale", default="1,1,1", help="filter inertia = truth's x these (euler)"
    )
    a = ap.parse_args()
    scale = [float(x) for x in a.inertia_scale.split(",")]
    print(json.dumps(main(a.start, a.scenario, a.attitude_dynamics, scale), indent=1))
