"""Random tumble scenarios nobody tuned on: random inertia (products included), rate, attitude,
orbit and along-track separation; one TOML per seed (seed = measurement seed too).
Set 1 of docs/navigation.md "Random tumbles nobody designed": 5001 12 --a-min-km 6800 --dl-max-m 10
and 5101 12; set 2: 5201 24; set 3 (held out): 5301 24. Run: .venv/bin/python make_scenarios.py
FIRST N --out DIR, then `spacepose run --scenario DIR/rtN.toml` for each."""

import argparse
import pathlib

import numpy as np
from scipy.spatial.transform import Rotation as Rot

ap = argparse.ArgumentParser(description=__doc__)
ap.add_argument("first", type=int)
ap.add_argument("n", type=int)
ap.add_argument("--out", default=".")
ap.add_argument("--a-min-km", type=float, default=6700.0)
ap.add_argument("--dl-max-m", type=float, default=20.0)
args = ap.parse_args()
seed0, n = args.first, args.n
out = pathlib.Path(args.out)
for k in range(n):
    s = seed0 + k
    rng = np.random.default_rng(s)
    while True:
        m = rng.uniform(0.8, 3.0, 3)
        if m[0] + m[1] > m[2] and m[1] + m[2] > m[0] and m[0] + m[2] > m[1]:
            break
    R = Rot.random(random_state=s).as_matrix() if rng.uniform() < 0.7 else np.eye(3)
    if rng.uniform() < 0.5:
        # small principal-axes offset
        R = Rot.from_rotvec(rng.normal(0, np.radians(12), 3)).as_matrix()
    J = R @ np.diag(m) @ R.T
    w = rng.normal(size=3)
    w = w / np.linalg.norm(w) * rng.uniform(1.0, 5.0)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a = rng.uniform(args.a_min_km * 1e3, 7300e3)
    e = rng.uniform(0, 0.01)
    inc = rng.uniform(20, 100)
    dl = -rng.uniform(4.0, args.dl_max_m)
    dex = rng.uniform(-0.3, 0.3)
    dey = rng.uniform(-0.3, 0.3)
    dix = rng.uniform(-0.3, 0.3)
    diy = rng.uniform(-0.3, 0.3)
    Jt = "[" + ", ".join("[" + ", ".join(f"{v:.4f}" for v in row) + "]" for row in J) + "]"
    txt = f"""name = "rt{s}"
description = "random tumble {s}"
epoch = "2026-0{1 + s % 9}-1{s % 10}T0{s % 10}:00:00Z"
duration_s = 1500.0
step_s = 1.0

[servicer.orbit]
a_m = {a:.1f}
e = {e:.5f}
i_deg = {inc:.2f}
raan_deg = {rng.uniform(0, 360):.2f}
argp_deg = {rng.uniform(0, 360):.2f}
mean_anomaly_deg = {rng.uniform(0, 360):.2f}

[target.roe_m]
da = 0.0
dlambda = {dl:.3f}
dex = {dex:.3f}
dey = {dey:.3f}
dix = {dix:.3f}
diy = {diy:.3f}

[target.attitude]
q_s_t = [{q[0]:.5f}, {q[1]:.5f}, {q[2]:.5f}, {q[3]:.5f}]
omega_deg_s = [{w[0]:.4f}, {w[1]:.4f}, {w[2]:.4f}]

[target.spacecraft]
model = "tango"
mass_kg = 40.0
drag_area_m2 = 0.53
cd = 2.2
srp_area_m2 = 0.53
cr = 1.3
body_size_m = [0.56, 0.55, 0.30]
inertia_kg_m2 = {Jt}

[camera]
preset = "prisma"
boresight_rtn = [0.0, -1.0, 0.0]
image_down_rtn = [0.0, 0.0, 1.0]

[measurements]
seed = {s}
"""
    (out / f"rt{s}.toml").write_text(txt)
    print(f"rt{s}: |w|={np.linalg.norm(w):.2f} m={m.round(2)} dl={dl:.1f}")
