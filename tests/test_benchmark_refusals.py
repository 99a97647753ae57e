"""`benchmarks/pose_init_refusals.py`: the class of an image for its label, on one render (the
same search and decision as `initialize_pose`; docs/pose_init.md "Where the refusals come
from")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np

from conftest import TANGO_Q, TANGO_T
from spacepose.rotations import dcm_from_quat, quat_from_dcm
from spacepose.vision.init_params import InitParams

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "pose_init_refusals.py"
_spec = importlib.util.spec_from_file_location("pose_init_refusals", _PATH)
refusals = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(refusals)


def test_classes_follow_the_label_and_the_decision(tango_frame, tmp_path):
    cam, model, img = tango_frame
    assert refusals.classify(img, cam, model, TANGO_Q, TANGO_T)["class"] == "answer_right"
    # the same image and decision, but nothing may be answered: the right best is refused
    never = InitParams(min_confidence=1.01)
    rec = refusals.classify(img, cam, model, TANGO_Q, TANGO_T, never)
    assert rec["class"] == "refused_best_right" and "confidence" in rec["reason"]
    # a label 90 deg away: no candidate is "right", and that pose fitted to the image scores
    # lower than the answer (the image does not support it)
    q_far = quat_from_dcm(
        cv2.Rodrigues(np.array([np.pi / 2, 0.0, 0.0]))[0] @ dcm_from_quat(TANGO_Q)
    )
    rec = refusals.classify(img, cam, model, q_far, TANGO_T, never)
    assert rec["class"] == "refused_truth_absent"
    assert rec["truth_outscores"] is False and rec["truth_score"] < rec["best_score"]
    # an unreadable file is the image checks' class, with the reason
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    rec = refusals.classify(bad, cam, model, TANGO_Q, TANGO_T)
    assert rec["class"] == "no_candidate" and "readable" in rec["reason"]
