"""The pipeline's inputs, checked before any work: three images (arrays or paths, read by
``threeview.images``: corrupt and truncated files refused) and their masks (the options:
``threeview.options``); and the support of a
pair's fundamental matrix and the plausibility of the focal lengths a reconstruction returns.
Every failure is an ``InvalidInputError`` naming the argument (or a
``DegenerateConfigurationError`` for focal lengths the images cannot have)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import DegenerateConfigurationError, InvalidInputError
from .images import as_image, read_image, read_mask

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
    return [read_mask(m, f"masks[{k}]", "masks", size=size, image=f"image {k}") for k, (m, size) in enumerate(zip(masks, sizes))]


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
