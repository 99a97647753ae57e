import sys

import numpy as np

for d in sys.argv[1:]:
    e = np.genfromtxt(d + "/errors.csv", delimiter=",", names=True)
    s = np.genfromtxt(d + "/estimate.csv", delimiter=",", names=True, dtype=None, encoding=None)
    er = np.c_[e["er_c1_deg"], e["er_c2_deg"], e["er_c3_deg"]]
    et = np.c_[e["et_c1_m"], e["et_c2_m"], e["et_c3_m"]]
    sr = np.c_[s["sigma_r_c1_deg"], s["sigma_r_c2_deg"], s["sigma_r_c3_deg"]]
    st = np.c_[s["sigma_t_c1_m"], s["sigma_t_c2_m"], s["sigma_t_c3_m"]]
    tr = s["tracking"] > 0.5
    bad = ((np.abs(er) > 3 * sr) | (np.abs(et) > 3 * st)).any(1) & tr
    t = e["t_s"]
    print(
        d,
        "tracking",
        tr.sum(),
        "beyond3s",
        bad.sum(),
        "times",
        t[bad][:3],
        t[bad][-3:] if bad.any() else "",
    )
    if bad.any():
        k = np.nonzero(bad)[0][0]
        for j in range(max(0, k - 3), min(len(t), k + 8)):
            print(
                "  ",
                t[j],
                np.round(et[j] * 1e3, 1),
                np.round(3 * st[j] * 1e3, 1),
                np.round(er[j], 2),
                np.round(3 * sr[j], 2),
                s["mode"][j],
            )
