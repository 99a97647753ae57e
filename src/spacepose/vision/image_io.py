"""Images in: reading a file or an array into a grey float image with clear errors
(`load_image`), the size limits (`check_image_size`) and the rectification of a distorted
camera's image to its ideal pinhole image (`rectify_image`), and the dark end of a frame
against space stretched (`stretch_dark`)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError, NoPoseFound
from ..validation import check_image_complete, check_input_file


class ImageSizeError(NoPoseFound, InputError):
    """The image does not have the camera's size (both a NoPoseFound and an InputError)."""


def load_image(image) -> np.ndarray:
    """A uint8 grayscale (H, W) image from an array or an image file path.

    Colour arrays/files are converted to grayscale. InputError for unreadable files, empty
    arrays, wrong dtypes/shapes or non-finite values.
    """
    if isinstance(image, str | Path):
        path = check_input_file(image, "image file")
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"image file {path} is not a readable image")
        check_image_complete(path)
        return img
    if not isinstance(image, np.ndarray):
        raise InputError(f"image must be a numpy array or a file path, got {type(image).__name__}")
    img = image
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype != np.uint8:
            raise InputError(f"colour images must be uint8, got {img.dtype}")
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(img, code)
    if img.ndim != 2 or img.shape[0] < 16 or img.shape[1] < 16:
        raise InputError(
            f"image must be a grayscale (H, W) array of at least 16x16, got {img.shape}"
        )
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.bool_ or not np.issubdtype(img.dtype, np.number):
        raise InputError(f"image must be numeric (uint8 preferred), got {img.dtype}")
    if not np.all(np.isfinite(img)):
        raise InputError("image contains non-finite values")
    if np.issubdtype(img.dtype, np.floating) and float(img.max(initial=0.0)) <= 1.0:
        img = img * 255.0
    elif img.dtype == np.uint16:
        img = img / 257.0
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def check_image_size(image: np.ndarray, camera: Camera | None) -> None:
    if camera is not None and image.shape != (camera.height, camera.width):
        raise ImageSizeError(
            f"image is {image.shape[1]}x{image.shape[0]} px but camera '{camera.name}' is "
            f"{camera.width}x{camera.height} px"
        )


_RECTIFY_CACHE: dict = {}


def _rectify_maps(camera: Camera):
    key = (camera.width, camera.height, camera.K.tobytes(), camera.dist.tobytes())
    maps = _RECTIFY_CACHE.get(key)
    if maps is None:
        m1, m2 = cv2.initUndistortRectifyMap(
            camera.K, camera.dist, None, camera.K, (camera.width, camera.height), cv2.CV_16SC2
        )
        ones = np.full((camera.height, camera.width), 255, np.uint8)
        valid = cv2.remap(ones, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        valid = cv2.erode(valid, np.ones((5, 5), np.uint8)) == 255
        if len(_RECTIFY_CACHE) > 8:
            _RECTIFY_CACHE.clear()
        maps = _RECTIFY_CACHE[key] = (m1, m2, valid)
    return maps


def rectify_image(image: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted (ideal pinhole, same K) image and its valid-pixel mask."""
    m1, m2, valid = _rectify_maps(camera)
    out = cv2.remap(image, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out, valid


def stretch_dark(image: np.ndarray, scale_dn: float, blur_px: float = 1.5) -> np.ndarray:
    """The image with its dark end stretched by a log tone map: 255 log(1 + x / s) /
    log(1 + (255 - b) / s), x = max(G(I) - b, 0), G a Gaussian of `blur_px`, b the frame's
    median (the black sky), s = `scale_dn`. A back-lit target's shadowed faces sit 4-6 DN above
    the sky with ~1.5 DN of noise, invisible to the edge detector, while their outline fixes
    the pose that a single lit face leaves ambiguous; the map lifts them ~12x (s = 8) and keeps
    the lit faces' edges (compressed ~3x). Use only with space behind the target (the median
    is then the sky)."""
    img = np.asarray(image)
    s = float(scale_dn)
    if not s > 0:
        raise InputError(f"scale_dn must be > 0, got {scale_dn}")
    sm = cv2.GaussianBlur(img.astype(np.float32), (0, 0), float(blur_px))
    sky = float(np.median(sm[::2, ::2]))
    x = np.maximum(sm - sky, 0.0)
    out = 255.0 * np.log1p(x / s) / np.log1p(max(255.0 - sky, 1.0) / s)
    return np.clip(out, 0.0, 255.0).astype(np.uint8)
