"""The one reader of images and masks, for every command (``reconstruct``, ``batch``, ``sfm``'s
photo sets, the CLI's ``--mask``): files decoded strictly (a truncated or corrupt file is
refused, not half-read) in their stored pixel order, arrays checked. Every failure is an
``InvalidInputError`` naming the file or the argument."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .errors import InvalidInputError

#: Smallest image side (pixels) SIFT and the initialiser can work with.
MIN_IMAGE_SIDE = 32


def _decode(path, flags: int, argument: str, strict: bool = True) -> np.ndarray:
    """The file decoded by OpenCV with ``flags``, after (``strict``) Pillow's strict decode:
    OpenCV returns whatever part of a cut-short JPEG it could decode, Pillow raises."""
    import cv2
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"invalid {argument} {path}: no such file", argument)
    try:
        if strict:
            with Image.open(path) as im:
                im.load()
    except UnidentifiedImageError:
        pass  # a format Pillow does not know: OpenCV's decoder decides alone
    except (OSError, SyntaxError, ValueError) as exc:
        raise InvalidInputError(f"invalid {argument} {path}: the file is truncated or corrupt ({exc})", argument) from None
    img = cv2.imread(str(path), flags | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise InvalidInputError(f"invalid {argument} {path}: not an image file OpenCV can read", argument)
    return img


def read_image(path, argument: str = "image", *, strict: bool = True) -> np.ndarray:
    """An image file as a BGR uint8 array in the file's stored pixel order: its EXIF orientation
    is not applied, as COLMAP does not apply it, so that keypoints, cameras and models refer to
    the pixels COLMAP's tools read from the same file (docs/conventions.md). ``strict=False``
    skips Pillow's decode, for a file this run has already read strictly or written itself
    (the same pixels, one decode fewer per image)."""
    import cv2

    return as_image(_decode(path, cv2.IMREAD_COLOR, argument, strict), f"{argument} {path}", argument)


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


def read_mask(mask, what: str, argument: str, *, size: tuple[int, int] | None = None, image: str = "the image") -> np.ndarray:
    """A validity mask, a file (read as grey) or an (H, W) numeric array, as a uint8 array of 0
    and 1 (non-zero = use). ``what`` names it in the errors about its pixels; ``size``: the
    (width, height) it must have, that of ``image``."""
    import cv2

    if isinstance(mask, (str, Path)):
        arr = _decode(mask, cv2.IMREAD_GRAYSCALE, argument)
    else:
        arr = np.asarray(mask)
        if arr.dtype.kind not in "biuf" or arr.ndim != 2:
            raise InvalidInputError(f"invalid {what}: expected an (H, W) numeric array, got shape {arr.shape}, dtype {arr.dtype}",
                                    argument)
    if size is not None and arr.shape != (size[1], size[0]):
        raise InvalidInputError(f"invalid {what}: {arr.shape[1]}x{arr.shape[0]} does not match {image} ({size[0]}x{size[1]})", argument)
    valid = np.nan_to_num(arr) > 0
    if not valid.any():
        raise InvalidInputError(f"invalid {what}: no pixel is marked usable (non-zero)", argument)
    return valid.astype(np.uint8)


def pixel_digest(img: np.ndarray) -> str:
    """A digest of an image's decoded pixels and shape: equal for the same image under two names
    or in two formats that decode alike (a lossless copy), different otherwise."""
    arr = np.ascontiguousarray(img)
    digest = hashlib.blake2b(repr((arr.shape, arr.dtype.str)).encode(), digest_size=16)
    digest.update(arr.data)
    return digest.hexdigest()
