"""The pipeline's inputs, checked before any work: images (arrays or paths; corrupt and
truncated files detected) and masks (the options: ``threeview.options``); and the support of a
pair's fundamental matrix and the plausibility of the focal lengths a reconstruction returns.
Every failure is an ``InvalidInputError`` naming the argument (or a
``DegenerateConfigurationError`` for focal lengths the images cannot have)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import DegenerateConfigurationError, InvalidInputError

#: Smallest image side (pixels) SIFT and the initialiser can work with.
MIN_IMAGE_SIDE = 32
#: Plausible focal lengths as a multiple of the image's larger side: 0.05 is a ~170 deg field of
#: view, 50 a ~1 deg one. A focal length outside is never returned as a result.
FOCAL_RANGE = (0.05, 50.0)
#: A pair's RANSAC inliers below this many, or below this fraction of its matches, do not
#: support a fundamental matrix: three images of different scenes give 10-12 of ~140 (8 %),
#: while the Strecha and endoscopy pairs keep more than half of theirs (docs/benchmarks.md).
MIN_F_INLIERS = 15
MIN_F_INLIER_FRACTION = 0.1


def _is_path(x) -> bool:
    return isinstance(x, (str, Path))


def read_image(path, argument: str = "image") -> np.ndarray:
    """An image file as a BGR uint8 array (OpenCV's decoder) in the file's stored pixel order:
    its EXIF orientation is not applied, as COLMAP does not apply it, so that keypoints, cameras
    and models refer to the pixels COLMAP's tools read from the same file (docs/conventions.md).
    A file that is cut short or corrupt is refused: OpenCV returns whatever part it could
    decode, so the file is first decoded strictly with Pillow."""
    import cv2
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"invalid {argument} {path}: no such file", argument)
    try:
        with Image.open(path) as im:
            im.load()
    except UnidentifiedImageError:
        pass  # a format Pillow does not know: OpenCV's decoder decides alone
    except (OSError, SyntaxError, ValueError) as exc:
        raise InvalidInputError(f"invalid {argument} {path}: the file is truncated or corrupt ({exc})", argument) from None
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise InvalidInputError(f"invalid {argument} {path}: not an image file OpenCV can read", argument)
    return as_image(img, f"{argument} {path}", argument)


def as_image(img, what: str, argument: str) -> np.ndarray:
    """A grey (H, W) or BGR (H, W, 3) uint8 array; uint16 is scaled to 8 bits and an alpha
    channel dropped."""
    try:
        arr = np.asarray(img)
    except Exception as exc:  # noqa: BLE001 - any conversion failure is the caller's input
        raise InvalidInputError(f"invalid {what}: cannot be converted to an array ({exc})", argument) from None
    if arr.ndim == 3 and arr.shape[2] in (1, 4):
        arr = arr[:, :, 0] if arr.shape[2] == 1 else arr[:, :, :3]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise InvalidInputError(f"invalid {what}: expected a grey (H, W) or colour (H, W, 3) image, got shape {arr.shape}", argument)
    if arr.dtype == np.uint16:
        arr = (arr // 257).astype(np.uint8)
    elif arr.dtype != np.uint8:
        raise InvalidInputError(f"invalid {what}: pixels must be uint8 (or uint16), got {arr.dtype}; "
                                "convert e.g. with np.clip(255 * img, 0, 255).astype(np.uint8)", argument)
    if min(arr.shape[:2]) < MIN_IMAGE_SIDE:
        raise InvalidInputError(f"invalid {what}: {arr.shape[1]}x{arr.shape[0]} pixels is too small "
                                f"(at least {MIN_IMAGE_SIDE} on each side)", argument)
    return np.ascontiguousarray(arr)


def as_images(images) -> tuple[list[np.ndarray], list[str] | None]:
    """Three images, each an array or a path -> (arrays, file names, or None for arrays)."""
    if _is_path(images):
        raise InvalidInputError("invalid images: give a sequence of three images (arrays or paths)", "images")
    try:
        items = list(images)
    except TypeError:
        raise InvalidInputError(f"invalid images: give a sequence of three images, got {type(images).__name__}", "images") from None
    if len(items) != 3:
        raise InvalidInputError(f"invalid images: need three, got {len(items)}", "images")
    out = [read_image(x, f"images[{k}]") if _is_path(x) else (_none_check(x, k) or as_image(x, f"images[{k}]", f"images[{k}]"))
           for k, x in enumerate(items)]
    names = [Path(x).name for x in items] if all(_is_path(x) for x in items) else None
    return out, names


def _none_check(x, k: int) -> None:
    if x is None:
        raise InvalidInputError(f"invalid images[{k}]: None is not an image", f"images[{k}]")


def as_masks(masks, sizes) -> list[np.ndarray] | None:
    """None, one mask for all three images, or three; each an array or a path of the image's
    size (width, height), non-zero = use."""
    if masks is None:
        return None
    if _is_path(masks) or isinstance(masks, np.ndarray):
        masks = [masks] * 3
    else:
        try:
            masks = list(masks)
        except TypeError:
            raise InvalidInputError(f"invalid masks: give one mask or three, got {type(masks).__name__}", "masks") from None
        if len(masks) == 1:
            masks = masks * 3
        if len(masks) != 3:
            raise InvalidInputError(f"invalid masks: give one mask (for all images) or three, got {len(masks)}", "masks")
    out = []
    for k, (m, (w, h)) in enumerate(zip(masks, sizes)):
        if _is_path(m):
            import cv2

            if not Path(m).is_file():
                raise InvalidInputError(f"invalid masks {m}: no such file", "masks")
            arr = cv2.imread(str(m), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
            if arr is None:
                raise InvalidInputError(f"invalid masks {m}: not an image file OpenCV can read", "masks")
        else:
            arr = np.asarray(m)
            if arr.dtype.kind not in "biuf" or arr.ndim != 2:
                raise InvalidInputError(f"invalid masks[{k}]: expected an (H, W) numeric array, got shape {arr.shape}, "
                                        f"dtype {arr.dtype}", "masks")
        if arr.shape != (h, w):
            raise InvalidInputError(f"invalid masks[{k}]: {arr.shape[1]}x{arr.shape[0]} does not match image {k} ({w}x{h})", "masks")
        valid = np.nan_to_num(arr) > 0
        if not valid.any():
            raise InvalidInputError(f"invalid masks[{k}]: no pixel is marked usable (non-zero)", "masks")
        out.append(valid.astype(np.uint8))
    return out


def check_inlier_support(pair, matches: int, inliers: int) -> None:
    """Raise when a pair's RANSAC inliers are too few to be anything but chance (the images do
    not overlap): below ``MIN_F_INLIERS`` or ``MIN_F_INLIER_FRACTION`` of the matches."""
    from .errors import TooFewMatchesError

    if inliers < MIN_F_INLIERS or inliers < MIN_F_INLIER_FRACTION * matches:
        i, j = pair
        raise TooFewMatchesError(f"pair ({i}, {j}): the matches do not support a fundamental matrix ({inliers} of {matches} inliers); "
                                 "do the images overlap?", pair=pair, got=inliers, needed=max(MIN_F_INLIERS, math.ceil(MIN_F_INLIER_FRACTION * matches)))


def check_focal_lengths(cameras, sizes, what: str = "the initialisation") -> None:
    """Focal lengths outside ``FOCAL_RANGE`` x the image size are no result: raise
    ``DegenerateConfigurationError`` naming the camera."""
    lo, hi = FOCAL_RANGE
    for k, (c, (w, h)) in enumerate(zip(cameras, sizes)):
        f, side = float(c.focal_length), max(w, h)
        if not (math.isfinite(f) and lo * side <= f <= hi * side):
            raise DegenerateConfigurationError(
                f"{what} gives camera {k} a focal length of {f:.3g} px, outside the plausible {lo:g}-{hi:g} x its "
                f"image size ({side} px): these images do not determine the cameras (do they show one scene?)")
