"""Line detection for tracking: EDLines (or the pose initialisation's detector) on a uint8
frame, after rectification and a contrast stretch of dim frames (`detect_lines`)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError, check_fields

__all__ = [
    "DETECTORS",
    "DetectParams",
    "check_roi",
    "detect_lines",
    "ideal_camera",
    "stretch_contrast",
]

DETECTORS = ("edlines", "spacepose")


def ideal_camera(camera: Camera) -> Camera:
    """The same camera without lens distortion (pixels of a rectified image)."""
    if not camera.has_distortion:
        return camera
    return Camera(
        K=camera.K, width=camera.width, height=camera.height, dist=np.zeros(5), name=camera.name
    )


@dataclass(frozen=True)
class DetectParams:
    """Line detection for tracking (`detect_lines`).

    method: "edlines" (OpenCV ximgproc EdgeDrawing / EDLines, Akinlar & Topal 2011: a few ms per
        frame, sub-pixel line fits, no region of interest) or "spacepose" (the pose
        initialisation's detector, `vision.edges.detect_segments` with `edge_params`: WGE, ROI,
        two Hough streams, solar-cell texture removal; slower, made for single images).
    gradient_threshold / anchor_threshold / min_length_px / line_fit_error_px: EDLines
        parameters (gradient magnitude threshold of edge pixels, anchor threshold, shortest line,
        largest RMS distance of a line's pixels to its fit). Low thresholds: the tracker's gates
        reject the extra clutter, a missed dark edge cannot be recovered.
    edge_params: `vision.edges.EdgeParams` for method="spacepose" (None = defaults).
    stretch_percentile / stretch_target_dn / stretch_max_gain: contrast stretch before EDLines
        (its thresholds are absolute gradients): a dim frame (back-lit target) is scaled so that
        its `stretch_percentile` maps to `stretch_target_dn`, by at most `stretch_max_gain`;
        frames that are already bright are left alone (0 gain = off). On roe3's back-lit phase
        it raises the lines associated at the true pose from 6.0 to 8.5 per frame.
    """

    method: str = "edlines"
    gradient_threshold: float = 8.0
    anchor_threshold: float = 3.0
    min_length_px: float = 15.0
    line_fit_error_px: float = 1.0
    edge_params: object = None
    stretch_percentile: float = 99.5
    stretch_target_dn: float = 200.0
    stretch_max_gain: float = 8.0

    def __post_init__(self):
        if self.method not in DETECTORS:
            raise InputError(f"DetectParams.method must be one of {DETECTORS}, got {self.method!r}")
        check_fields(
            self,
            (
                "gradient_threshold",
                "anchor_threshold",
                "min_length_px",
                "line_fit_error_px",
            ),
            "DetectParams",
            positive=True,
        )
        check_fields(
            self, ("stretch_percentile", "stretch_target_dn", "stretch_max_gain"), "DetectParams"
        )
        if not 0 < self.stretch_percentile <= 100:
            raise InputError("DetectParams.stretch_percentile must be in (0, 100]")


def _stretch_gain(img: np.ndarray, params: DetectParams) -> float:
    """The gain of `stretch_contrast` for this image (1.0: left alone)."""
    if params.stretch_max_gain <= 1.0:
        return 1.0
    p = float(np.percentile(img[::4, ::4], params.stretch_percentile))
    gain = min(params.stretch_max_gain, params.stretch_target_dn / max(p, 1.0))
    return 1.0 if gain <= 1.05 else gain


def stretch_contrast(img: np.ndarray, params: DetectParams = DetectParams()) -> np.ndarray:
    """Scale a dim uint8 image up (DetectParams.stretch_*); bright images are returned as is."""
    gain = _stretch_gain(img, params)
    return img if gain == 1.0 else cv2.convertScaleAbs(img, alpha=gain)


def check_roi(roi, width: int, height: int) -> tuple[int, int, int, int]:
    """A region of interest (u0, v0, u1, v1) in pixels as integers clipped to the image (u1, v1
    exclusive); InputError when it is malformed or empty."""
    try:
        u0, v0, u1, v1 = (float(x) for x in roi)
    except (TypeError, ValueError):
        raise InputError(f"roi must be (u0, v0, u1, v1) pixels, got {roi!r}") from None
    if not all(np.isfinite([u0, v0, u1, v1])):
        raise InputError(f"roi must be finite, got {roi!r}")
    a = (max(0, int(np.floor(u0))), max(0, int(np.floor(v0))))
    b = (min(width, int(np.ceil(u1))), min(height, int(np.ceil(v1))))
    if b[0] - a[0] < 2 or b[1] - a[1] < 2:
        raise InputError(f"roi {roi!r} leaves nothing of the {width}x{height} image")
    return a[0], a[1], b[0], b[1]


def detect_lines(
    image: np.ndarray, camera: Camera, params: DetectParams = DetectParams(), roi=None
):
    """Line segments (N,4) [u1, v1, u2, v2] of a uint8 image and the camera their pixels belong
    to: with lens distortion the image is rectified first and the segments are in ideal pixels
    of `ideal_camera(camera)`. With `roi` (u0, v0, u1, v1) pixels of that image, EDLines runs
    on that part only (the contrast stretch's gain still from the whole image); the segments
    are in the whole image's pixels. The pose initialisation's detector ignores `roi`."""
    from .edges import EdgeParams, check_image_size, detect_segments, load_image, rectify_image

    img = load_image(image)
    check_image_size(img, camera)
    if params.method == "spacepose":
        seg = detect_segments(img, camera, params.edge_params or EdgeParams())
        cam = ideal_camera(camera) if seg.rectified else camera
        return np.asarray(seg.endpoints, float).reshape(-1, 4), cam
    cam = camera
    if camera.has_distortion:
        img, _ = rectify_image(img, camera)
        cam = ideal_camera(camera)
    gain = _stretch_gain(img, params)
    off = np.zeros(4)
    if roi is not None:
        u0, v0, u1, v1 = check_roi(roi, img.shape[1], img.shape[0])
        # a copy: EdgeDrawing misreads a strided view (half the lines lost on a bright frame)
        img = np.ascontiguousarray(img[v0:v1, u0:u1])
        off = np.array([u0, v0, u0, v0], float)
    if gain != 1.0:
        img = cv2.convertScaleAbs(img, alpha=gain)
    ed = cv2.ximgproc.createEdgeDrawing()
    ep = cv2.ximgproc.EdgeDrawing.Params()
    ep.GradientThresholdValue = int(round(params.gradient_threshold))
    ep.AnchorThresholdValue = int(round(params.anchor_threshold))
    ep.MinLineLength = int(round(params.min_length_px))
    ep.LineFitErrorThreshold = float(params.line_fit_error_px)
    ed.setParams(ep)
    ed.detectEdges(img)
    lines = ed.detectLines()
    if lines is None:
        return np.zeros((0, 4)), cam
    return np.asarray(lines, float).reshape(-1, 4) + off, cam
