"""How well the image loop tells a pose from its 180 deg flips (the hypothesis test of parallel
filters, navigation.image_nav): on rendered roe3 frames (lit, usable), the true pose and each
of its three body-axis flips (about the model's box centre), both perturbed like a
hypothesis that is not yet converged (2 cm / 2 deg, 5 cm in range) and fitted to the frame's
lines (three `track` passes, as a filter that tracked it would be), are weighed by

- the line track score (`TrackResult.log_likelihood`, one frame) and
- the edges where the two differ (`vision.tracker.discriminate`), without and with the Sun
  direction (Sun-aware observability: a lit edge on the dark sky counts against its pose).

A decision is right when it favours the true pose, undecided when |margin| < 0.2 (edges) or
when the edge evidence is under 20 reference pixels. Reported: fractions per method, the
margin summed over frames per flip axis (what the loop's sequential test sees), time per call.

Run: .venv/bin/python benchmarks/flip_discrimination.py [--frames 60] [--earth] [--seed 7]
(prints JSON; the frames are a random sample of the lit frames, seeded; none was used to
choose a parameter).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from threadpoolctl import threadpool_limits

from spacepose.models import load_mesh, load_wireframe
from spacepose.rotations import dcm_from_quat, quat_from_dcm, quat_from_rotvec, quat_multiply
from spacepose.simulation.camera_feed import FrameChecks, TruthRenderer, frame_condition
from spacepose.simulation.scenario import load_scenario, with_overrides
from spacepose.simulation.truth import simulate_truth
from spacepose.vision.tracker import detect, discriminate, track


def _perturb(rng, q, t, sig_pos=(0.02, 0.02, 0.05), sig_att_deg=2.0):
    dw = np.deg2rad(sig_att_deg) * rng.standard_normal(3)
    return quat_multiply(quat_from_rotvec(dw), q), t + np.asarray(sig_pos) * rng.standard_normal(3)


def _flip(q, t, axis: int, centre_t):
    """The pose rotated 180 deg about body axis `axis` through the model point centre_t."""
    R = dcm_from_quat(q)
    F = np.diag([-1.0, -1.0, -1.0])
    F[axis, axis] = 1.0
    Rf = R @ F
    # keep the centre where it was: R c + t = Rf c + tf
    tf = t + R @ centre_t - Rf @ centre_t
    return quat_from_dcm(Rf), tf


def _refit(det, pose, P, cam, model, passes: int = 3):
    q, t = pose
    for _ in range(passes):
        r = track(det, q, t, P, cam, model)
        q, t = r.q_c_t, r.t_c
    return q, t


def main(frames: int = 60, earth: bool = False, seed: int = 7, duration_s: float = 3000.0):
    sc = with_overrides(load_scenario("roe3"), {"duration_s": duration_s})
    truth = simulate_truth(sc)
    model = load_wireframe(sc.target.spacecraft.model or "tango")
    mesh = load_mesh("tango")
    cam = sc.camera.load()
    feed = TruthRenderer(truth, mesh, cam, "background" if earth else False, seed=seed)
    checks = FrameChecks(half_fov_deg=60.0)
    rng = np.random.default_rng(seed)
    ks = [k for k in range(0, len(truth.t_s), 5) if feed.conditions(k)[1] > 0.2]
    ks = sorted(rng.choice(ks, size=min(frames, len(ks)), replace=False))
    v = np.asarray(model.vertices, float)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    P = np.diag(np.r_[[0.02**2] * 2, 0.05**2, [np.deg2rad(3.0) ** 2] * 3])
    stats = {m: {"right": 0, "wrong": 0, "undecided": 0} for m in ("lines", "edges", "edges_sun")}
    summed = {m: np.zeros((3, 2)) for m in ("edges", "edges_sun")}
    ms = []
    used = 0
    for k in ks:
        fr = feed.frame(int(k))
        if fr.image is None or frame_condition(fr, checks) is not None:
            continue
        used += 1
        det = detect(fr.image, cam)
        sun_c = feed.sun_c(int(k))
        qt, tt = truth.q_c_t[k], truth.t_c[k]
        for axis in range(3):
            a = _perturb(rng, qt, tt)
            b = _perturb(rng, *_flip(qt, tt, axis, centre))
            # each hypothesis fitted to the frame's lines first (as a filter that tracked it),
            # then scored at its fitted pose
            ra = track(det, *_refit(det, a, P, cam, model), P, cam, model)
            rb = track(det, *_refit(det, b, P, cam, model), P, cam, model)
            d_ll = ra.log_likelihood - rb.log_likelihood
            key = "right" if d_ll > 0 else "wrong" if d_ll < 0 else "undecided"
            stats["lines"][key] += 1
            for name, s in (("edges", None), ("edges_sun", sun_c)):
                t0 = time.perf_counter()
                d = discriminate(fr.image, cam, model, (ra.q_c_t, ra.t_c), (rb.q_c_t, rb.t_c),
                                 sun_c=s)  # fmt: skip
                ms.append(1e3 * (time.perf_counter() - t0))
                m = d.margin
                key = (
                    "undecided"
                    if d.weight < 20.0 or abs(m) < 0.2
                    else "right"
                    if m > 0
                    else "wrong"
                )
                stats[name][key] += 1
                summed[name][axis] += (d.net_a - d.net_b, d.weight)
    out = {
        "frames": used,
        "comparisons": 3 * used,
        "earth": earth,
        "seed": seed,
        "decisions": stats,
        "summed_margin_per_flip_axis": {
            n: [float(x / max(w, 1e-9)) for x, w in s] for n, s in summed.items()
        },
        "discriminate_ms_median": float(np.median(ms)) if ms else None,
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--earth", action="store_true")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    with threadpool_limits(1):
        main(a.frames, a.earth, a.seed)
