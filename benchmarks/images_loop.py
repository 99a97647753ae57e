"""Per-frame cost of images in the loop at 752 x 580 (PRISMA camera, roe3 geometry) and the
end-point residuals of the associated lines against the truth (how TrackParams.sigma_px is
chosen, docs/images_loop.md).

For N frames spread over the sunlit part of roe3's orbit: render the truth (timed), detect lines
(timed), associate them with a prediction perturbed by steady-state-like filter errors
(`--pos-err` m, `--att-err` deg per axis, the same as its covariance; timed) and run the filter's
measurement update on them (timed). The first frame (GL context, caches) is not timed. As in the
loop while it tracks, the lines are searched in the box around the prediction
(`vision.tracker.detection_roi`, ImageLoopParams' pad; `--whole-frame`: the whole frame).

Run: .venv/bin/python benchmarks/images_loop.py [--frames 60] [--earth none|physical|background]
[--whole-frame]
Prints JSON: medians and p90 in ms of render, detect, associate, update and vision
(detect + associate), lines per frame, the searched fraction of the frame, and the residual
statistics.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from spacepose.analysis.run import geometry_at, settings_from_scenario
from spacepose.models import load_mesh, load_wireframe
from spacepose.navigation import initialize_state, update_lines
from spacepose.navigation.image_loop_params import ImageLoopParams
from spacepose.rotations import dcm_from_quat, quat_from_rotvec, quat_multiply
from spacepose.simulation import load_scenario, simulate_truth
from spacepose.simulation.camera_feed import TruthRenderer
from spacepose.vision.tracker import detection_roi
from spacepose.vision.tracking import (
    TrackParams,
    _pair_geometry,
    associate,
    detect_lines,
    model_lines,
)


def main(
    n_frames=60, earth="none", pos_err=0.005, att_err_deg=0.3, seed=0, whole_frame=False
) -> dict:
    sc = load_scenario("roe3")
    truth = simulate_truth(sc)
    cam = sc.camera.load()
    model = load_wireframe("tango")
    mesh = load_mesh("tango")
    cfg = settings_from_scenario(sc).filter
    tp = TrackParams()
    tp_detect = ImageLoopParams().tracker.detect
    ev = {"none": False, "physical": True, "background": "background"}[earth]
    renderer = TruthRenderer(truth, mesh, cam, ev)
    lit = np.flatnonzero(truth.illumination_t >= 1.0)
    ks = lit[np.linspace(0, len(lit) - 1, n_frames + 1).round().astype(int)]
    rng = np.random.default_rng(seed)
    P = np.diag([pos_err**2] * 3 + [np.deg2rad(att_err_deg) ** 2] * 3)
    t = {k: [] for k in ("render", "detect", "associate", "update", "vision")}
    lines, res, per_tag, gross, searched = [], [], {}, 0, []
    lp = ImageLoopParams()
    for i, k in enumerate(ks):
        frame = renderer.frame(int(k))
        dq = quat_from_rotvec(np.deg2rad(att_err_deg) * rng.normal(size=3))
        q_pred = quat_multiply(dq, truth.q_c_t[k])
        t_pred = truth.t_c[k] + pos_err * rng.normal(size=3)
        t1 = time.perf_counter()
        roi = None
        if not whole_frame:
            roi = detection_roi(model, cam, q_pred, t_pred, P, lp.detect_roi_pad_px,
                                lp.detect_roi_max_area)  # fmt: skip
        seg, c = detect_lines(frame.image, cam, tp_detect, roi)
        t2 = time.perf_counter()
        A = associate(seg, model, c, q_pred, t_pred, P, tp)
        t3 = time.perf_counter()
        geom = geometry_at(truth, int(k))
        state = initialize_state(
            truth.t_s[k],
            q_pred,
            t_pred,
            geom,
            v_c=geom.R_c_rtn @ truth.rho_dot_rtn[k],
            omega_c=dcm_from_quat(truth.q_c_t[k]) @ truth.omega_t[k],
            sigma_pos_c=[pos_err] * 3,
            sigma_att_c=np.deg2rad([att_err_deg] * 3),
            sigma_vel_c=[1e-3] * 3,
            sigma_omega_c=np.deg2rad([0.05] * 3),
        )
        meas = A.measurements(c)
        t4 = time.perf_counter()
        if len(meas):
            update_lines(state, geom, meas, cfg)
        t5 = time.perf_counter()
        if i == 0:
            continue  # warm-up (GL context, caches)
        t["render"].append(frame.timings_s.get("render", np.nan))
        t["detect"].append(t2 - t1)
        t["associate"].append(t3 - t2)
        t["update"].append(t5 - t4)
        t["vision"].append(t3 - t1)
        lines.append(len(A))
        searched.append(
            1.0 if roi is None else (roi[2] - roi[0]) * (roi[3] - roi[1]) / (cam.width * cam.height)
        )
        mlt = model_lines(model, c, dcm_from_quat(truth.q_c_t[k]), truth.t_c[k], None, tp)
        pairs = zip(mlt.edge_index.tolist(), mlt.side.tolist(), strict=True)
        key = {kk: j for j, kk in enumerate(pairs)}
        for j in range(len(A)):
            jj = key.get((int(A.edge_index[j]), int(A.side[j])))
            if jj is None:
                continue
            g = _pair_geometry(A.uv1[j : j + 1], A.uv2[j : j + 1], mlt, np.array([jj]))
            d = [abs(float(g[0][0])), abs(float(g[1][0]))]
            res += d
            per_tag.setdefault(model.edge_tags[int(A.edge_index[j])], []).extend(d)
            gross += max(d) > 5.0
    r = np.asarray(res)

    def stats(v):
        v = 1e3 * np.asarray(v)
        return {
            "median": round(float(np.median(v)), 2),
            "p90": round(float(np.percentile(v, 90)), 2),
        }

    return {
        "image": f"{cam.width}x{cam.height}",
        "earth": earth,
        "frames": len(lines),
        "backend": "auto",
        "ms": {k: stats(v) for k, v in t.items()},
        "lines_per_frame": {"mean": float(np.mean(lines)), "min": int(np.min(lines))},
        "searched_fraction_median": float(np.median(searched)),
        "endpoint_residual_vs_truth_px": {
            "n": len(r),
            "rms": float(np.sqrt(np.mean(r**2))),
            "median": float(np.median(r)),
            "p68": float(np.percentile(r, 68)),
            "p90": float(np.percentile(r, 90)),
            "p95": float(np.percentile(r, 95)),
            "mad_sigma": float(1.4826 * np.median(r)),
            "rms_below_5px": float(np.sqrt(np.mean(r[r < 5] ** 2))),
            "lines_off_by_more_than_5px": int(gross),
            "rms_by_tag": {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in per_tag.items()},
        },
        "prediction_error": {"position_m": pos_err, "attitude_deg": att_err_deg},
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--earth", choices=("none", "physical", "background"), default="none")
    ap.add_argument("--pos-err", type=float, default=0.005)
    ap.add_argument("--att-err", type=float, default=0.3)
    ap.add_argument("--whole-frame", action="store_true", help="search the whole frame")
    a = ap.parse_args()
    print(json.dumps(main(a.frames, a.earth, a.pos_err, a.att_err, 0, a.whole_frame), indent=2))
