"""The pipeline's inputs, checked before any work: three images and their masks (arrays or
paths, read by ``threeview.images``), the options of ``pipeline.reconstruct`` and of the CLI,
and the plausibility of the focal lengths a reconstruction returns. Every failure is an
``InvalidInputError`` naming the argument (or a ``DegenerateConfigurationError`` for focal
lengths the images cannot have)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import DegenerateConfigurationError, InvalidInputError
from .images import MIN_IMAGE_SIDE, as_image, read_image, read_mask

#: Plausible focal lengths as a multiple of the image's larger side: 0.05 is a ~170 deg field of
#: view, 50 a ~1 deg one. A focal length outside is never returned as a result.
FOCAL_RANGE = (0.05, 50.0)
#: A pair's RANSAC inliers below this many, or below this fraction of its matches, do not
#: support a fundamental matrix: three images of different scenes give 10-12 of ~140 (8 %),
#: while the Strecha and endoscopy pairs keep more than half of theirs (docs/benchmarks.md).
MIN_F_INLIERS = 15
MIN_F_INLIER_FRACTION = 0.1
#: Largest SIFT feature count (OpenCV takes an int).
MAX_FEATURES = 2**31 - 1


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


def _positive(value, name: str, *, integer: bool = False, upper: float = math.inf, allow_none: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInputError(f"invalid {name}: {value!r} is not a number", name)
    if integer and not isinstance(value, (int, np.integer)):
        raise InvalidInputError(f"invalid {name}: {value!r} is not an integer", name)
    if not (math.isfinite(value) and 0 < value <= upper):
        bound = "" if upper == math.inf else f" at most {upper:g}"
        raise InvalidInputError(f"invalid {name}: {value}, expected a positive finite number{bound}", name)
    return int(value) if integer else float(value)


def focal_values(values, name: str, sizes) -> np.ndarray | None:
    """One or three focal lengths (pixels), within ``FOCAL_RANGE`` of the images' ``sizes`` if given."""
    if values is None:
        return None
    arr = np.atleast_1d(np.asarray(values, dtype=object))
    if arr.ndim != 1 or len(arr) not in (1, 3):
        raise InvalidInputError(f"invalid {name}: give one or three focal lengths in pixels, got {values!r}", name)
    f = np.array([_positive(v, name) for v in arr], dtype=float)
    if sizes is not None:
        sides = np.array([max(s) for s in sizes], float)
        lo, hi = FOCAL_RANGE
        ratio = np.broadcast_to(f, (3,)) / sides
        if np.any((ratio < lo) | (ratio > hi)):
            raise InvalidInputError(f"invalid {name}: {f.tolist()} px is outside {lo:g}-{hi:g} x the image size {sides.tolist()}", name)
    return f if len(f) == 3 else f[0]


def check_options(*, principal_point=None, same_camera=False, threshold=1.0, n_features=8, contrast_threshold=None,
                  max_size=None, seed=0, names=None, mode="robust", focal_prior=None, known_focal=None, clahe=False,
                  verbose=False, sizes=None) -> None:
    """The options of ``pipeline.reconstruct`` (``sizes``: the images' (width, height), for the
    checks that depend on them)."""
    for flag, value in (("same_camera", same_camera), ("clahe", clahe), ("verbose", verbose)):
        if not isinstance(value, (bool, np.bool_)):
            raise InvalidInputError(f"invalid {flag}: {value!r} is not True or False", flag)
    _positive(threshold, "threshold")
    _positive(n_features, "n_features", integer=True, upper=MAX_FEATURES)
    if n_features < 8:
        raise InvalidInputError(f"invalid n_features: {n_features}, at least 8 are needed", "n_features")
    if contrast_threshold is not None and not (_positive(contrast_threshold, "contrast_threshold") < 1):
        raise InvalidInputError(f"invalid contrast_threshold: {contrast_threshold}, expected a value in (0, 1)", "contrast_threshold")
    if max_size is not None and _positive(max_size, "max_size", integer=True) < MIN_IMAGE_SIDE:
        raise InvalidInputError(f"invalid max_size: {max_size}, at least {MIN_IMAGE_SIDE} (or None for full size)", "max_size")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise InvalidInputError(f"invalid seed: {seed!r}, expected a non-negative integer", "seed")
    if names is not None and (_is_path(names) or len(list(names)) != 3):
        raise InvalidInputError(f"invalid names: give three image names, got {names!r}", "names")
    if mode not in ("robust", "paper"):
        raise InvalidInputError(f"invalid mode: {mode!r}, expected 'robust' or 'paper'", "mode")
    if focal_prior is not None and known_focal is not None:
        raise InvalidInputError("invalid focal_prior: give either focal_prior or known_focal, not both", "focal_prior")
    focal_values(focal_prior, "focal_prior", sizes)
    focal_values(known_focal, "known_focal", sizes)
    if principal_point is not None:
        pp = np.asarray(principal_point, dtype=object).ravel()
        if len(pp) != 2:
            raise InvalidInputError(f"invalid principal_point: give (cx, cy), got {principal_point!r}", "principal_point")
        for v in pp:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise InvalidInputError(f"invalid principal_point: {principal_point!r} is not two finite numbers", "principal_point")
    if sizes is None:
        return
    if same_camera and len(set(sizes)) != 1:
        raise InvalidInputError(f"invalid same_camera: the images differ in size {sizes}", "same_camera")
    if principal_point is not None:
        if any(not (0 <= pp[0] <= w - 1 and 0 <= pp[1] <= h - 1) for w, h in sizes):
            raise InvalidInputError(f"invalid principal_point: ({pp[0]}, {pp[1]}) lies outside the images {sizes}", "principal_point")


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
