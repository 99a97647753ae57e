"""Where pose initialization loses the right pose, per labelled image (docs/pose_init.md, "Where
the refusals come from"): the search and the decision of `initialize_pose` (default
`InitParams`, or a JSON of overrides) are run with the label at hand, and each image is put in
one class:

- `answer_right` / `answer_wrong`: the decision answers (a single pose), right or not
  (rotation < 10 deg and position < 5 % of the range, as `init-eval`);
- `refused_best_right`: refused, though the best verified candidate is right (its confidence or
  a floor refuses it);
- `refused_truth_in_pool`: refused, a right candidate in the verified pool but not first;
- `refused_truth_absent`: refused, no verified candidate is right; for these the labelled pose
  itself is fitted densely and verified like a candidate (`truth_outscores`: whether it scores
  higher than the best candidate, i.e. the whole-image score would have picked it had the
  search offered it);
- `no_candidate`: the image checks or the search end before a verified pool (an unreadable
  image, too few segments, no groups, blank, cluttered frame, nothing left after refinement).

Run: .venv/bin/python benchmarks/pose_init_refusals.py FOLDER [--camera prisma]
[--model tango-speed] [--set '{"n_view_refine": 6}'] [--limit N] [--out out.json]

Prints the counts (JSON) and writes the per-image records to --out. A folder of
`render.realism.make_realistic_dataset` renders or any labelled folder that `init-eval` reads.
The decision here is `_verdict` on the first attempt (no dark-end retry; the retry only runs
with `dark_background`, which this script leaves as the overrides set it).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from spacepose.camera import load_camera
from spacepose.errors import InputError, NoPoseFound
from spacepose.models import load_wireframe
from spacepose.rotations import dcm_from_quat
from spacepose.vision import pose_init
from spacepose.vision.evaluate import _errors, read_labels
from spacepose.vision.image_io import check_image_size, load_image
from spacepose.vision.init_decision import _verdict, refusal_reasons
from spacepose.vision.init_params import InitParams
from spacepose.vision.init_refine import _dense_candidate


def classify(img, camera, model, q_true, t_true, params: InitParams = InitParams()) -> dict:
    """The class of one image (uint8 array or file; module docstring) and the figures behind
    it, for the labelled pose (q_true, t_true)."""
    R_true = dcm_from_quat(q_true)
    try:
        img = load_image(img)
        check_image_size(img, camera)
        sr = pose_init._search(img, camera, model, params)
    except (NoPoseFound, InputError) as exc:  # the image's checks, or an unreadable image
        return {"class": "no_candidate", "reason": str(exc)[:160]}
    if not sr.candidates:
        return {"class": "no_candidate", "reason": "no candidate left after refinement"}
    cands, _, _, conf, problems = _verdict(model, camera, sr.evidence, sr.candidates, params)
    right = [_errors(c.q_c_t, c.t_c, q_true, t_true)[5] for c in cands]
    best = cands[0]
    if best.outside_fraction > params.max_outside_fraction:  # as `_initialize_on`
        problems = ["target mostly outside the frame"]
    else:
        problems = refusal_reasons(
            best, problems, params, np.hypot(*img.shape) / pose_init.REF_DIAG_PX
        )
    out = {"confidence": float(conf), "best_score": float(best.score), "n_pool": len(cands)}
    if not problems:
        return {**out, "class": "answer_right" if right[0] else "answer_wrong"}
    out["reason"] = "; ".join(problems)[:160]
    if right[0]:
        return {**out, "class": "refused_best_right"}
    if any(right):
        return {**out, "class": "refused_truth_in_pool", "truth_rank": right.index(True)}
    truth = _dense_candidate(
        model, camera, sr.image, sr.evidence, R_true, np.asarray(t_true, float), params,
        "truth", "truth",
    )  # fmt: skip
    score = float(truth.score) if truth is not None else float("nan")
    stays = truth is not None and _errors(truth.q_c_t, truth.t_c, q_true, t_true)[2] < 5.0
    return {
        **out,
        "class": "refused_truth_absent",
        "truth_score": score,
        "truth_outscores": bool(score > best.score),
        "truth_fit_stays_within_5_deg": bool(stays),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--camera", default="prisma")
    ap.add_argument("--model", default="tango-speed")
    ap.add_argument("--set", default="{}", help="InitParams overrides as JSON")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    over = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(a.set).items()}
    params = replace(InitParams(), **over)
    camera, model = load_camera(a.camera), load_wireframe(a.model)
    folder = Path(a.folder)
    labels = {k: v for k, v in read_labels(folder).items() if v is not None}
    records = []
    with threadpool_limits(1):
        for name in sorted(labels)[: a.limit]:
            q_true, t_true, _ = labels[name]
            rec = {"image": name, **classify(folder / name, camera, model, q_true, t_true, params)}
            records.append(rec)
    counts = Counter(r["class"] for r in records)
    absent = [r for r in records if r["class"] == "refused_truth_absent"]
    summary = {
        "folder": str(folder),
        "images": len(records),
        "classes": dict(counts),
        "truth_absent_but_outscores": sum(r["truth_outscores"] for r in absent),
        "of_which_fit_stays_within_5_deg": sum(
            r["truth_outscores"] and r["truth_fit_stays_within_5_deg"] for r in absent
        ),
    }
    print(json.dumps(summary, indent=1))
    if a.out:
        Path(a.out).write_text(json.dumps({"summary": summary, "images": records}, indent=1))
    return summary


if __name__ == "__main__":
    main()
