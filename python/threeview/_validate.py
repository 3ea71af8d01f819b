"""Shared argument checks: every public function converts its inputs here, so bad input is
rejected the same way everywhere with an error naming the argument."""

from __future__ import annotations

import functools
import math

import numpy as np

from .errors import InvalidInputError
from .views import image_centres


def as_float_array(a, name: str) -> np.ndarray:
    """A C-contiguous float64 array. NaN and infinity are rejected here for Python-side
    arguments; arrays handed to the core are checked there too (naming the point)."""
    if type(a) is np.ndarray and a.dtype.kind == "f":
        return np.ascontiguousarray(a, dtype=np.float64)  # fast path: the core checks finiteness
    try:
        arr = np.asarray(a)
    except Exception as exc:  # noqa: BLE001 - any conversion failure is the caller's input
        raise InvalidInputError(f"invalid {name}: cannot be converted to an array ({exc})", name) from None
    kind = arr.dtype.kind
    if kind == "c":
        raise InvalidInputError(f"invalid {name}: must be real, got dtype {arr.dtype}", name)
    if kind not in "fiub":
        raise InvalidInputError(f"invalid {name}: must be numeric, got dtype {arr.dtype}", name)
    return np.ascontiguousarray(arr, dtype=np.float64)


def _ready(a, shape1: int) -> bool:
    """Already a C-contiguous float64 (N, shape1) array: nothing to convert."""
    return type(a) is np.ndarray and a.dtype == np.float64 and a.ndim == 2 and a.shape[1] == shape1 and a.flags.c_contiguous


def as_matrix3(a, name: str) -> np.ndarray:
    if _ready(a, 3) and a.shape[0] == 3:
        return a
    arr = as_float_array(a, name)
    if arr.shape != (3, 3):
        raise InvalidInputError(f"invalid {name}: must have shape (3, 3), got {arr.shape}", name)
    return arr


def as_points(a, name: str) -> np.ndarray:
    """(N, 2) pixel points; OpenCV's (N, 1, 2) is accepted too."""
    if _ready(a, 2):
        return a
    arr = as_float_array(a, name)
    if arr.ndim == 3 and arr.shape[1] == 1:
        arr = np.ascontiguousarray(arr.reshape(-1, arr.shape[2]))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidInputError(f"invalid {name}: must have shape (N, 2), got {arr.shape}", name)
    return arr


def as_match_pair(m, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A pair's matches as ``(points_i, points_j)`` or one (N, 4) array."""
    if type(m) is tuple and len(m) == 2 and _ready(m[0], 2) and _ready(m[1], 2) and len(m[0]) == len(m[1]):
        return m  # fast path: nothing to convert
    if isinstance(m, (tuple, list)) and len(m) == 2:
        a, b = as_points(m[0], name), as_points(m[1], name)
        if len(a) == len(b):
            return a, b
    else:
        arr = as_float_array(m, name)
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise InvalidInputError(f"invalid {name}: give (points_i, points_j) or an (N, 4) array", name)
        a, b = np.ascontiguousarray(arr[:, :2]), np.ascontiguousarray(arr[:, 2:])
    if len(a) != len(b):
        raise InvalidInputError(f"invalid {name}: {len(a)} points in the first image, {len(b)} in the second", name)
    return a, b


#: Largest count the core takes (its integers are 64-bit signed).
MAX_COUNT = 2**63 - 1


def as_count(v, name: str) -> int:
    """A non-negative integer option (iteration bounds, indices); bool and float are refused."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise InvalidInputError(f"invalid {name}: {v!r} is not an integer", name)
    if v < 0:
        raise InvalidInputError(f"invalid {name}: {v} is negative", name)
    if v > MAX_COUNT:
        raise InvalidInputError(f"invalid {name}: {v} is larger than {MAX_COUNT}", name)
    return int(v)


def as_choice(v, name: str) -> str:
    """A string option; its allowed values are checked by the core, which names them."""
    if not isinstance(v, str):
        raise InvalidInputError(f"invalid {name}: {v!r} is not a string", name)
    return v


def _finite_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(v)


@functools.lru_cache(maxsize=64)
def _centres(n_images: int, w: float, h: float) -> np.ndarray:
    """Image centres ((w-1)/2, (h-1)/2) of n images of one size, read-only: cached, since
    building the small array was a tenth of a decomposition's Python overhead."""
    pp = np.tile(image_centres([(w, h)]), (n_images, 1))
    pp.flags.writeable = False
    return pp


def image_geometry(n_images: int, image_size, principal_points, f0) -> tuple[np.ndarray, float]:
    """Principal points (n, 2) and f0. Defaults: image centres ((w-1)/2, (h-1)/2) in OpenCV's
    pixel convention, and f0 = mean over the images of max(w, h)."""
    if principal_points is None and f0 is None and type(image_size) is tuple and len(image_size) == 2:
        w, h = image_size
        if type(w) in (int, float) and type(h) in (int, float) and 2 <= w < math.inf and 2 <= h < math.inf:
            return _centres(n_images, float(w), float(h)), float(max(w, h))  # fast path: one size for all images
    sizes = None
    if image_size is not None:
        s = as_float_array(image_size, "image_size")
        if s.shape == (2,):
            s = np.tile(s, (n_images, 1))
        if s.shape != (n_images, 2):
            raise InvalidInputError(f"invalid image_size: give (width, height) or {n_images} of them, got shape {s.shape}", "image_size")
        if not np.all(np.isfinite(s)) or np.any(s < 2):
            raise InvalidInputError(f"invalid image_size: sizes must be at least 2 pixels, got {s.tolist()}", "image_size")
        sizes = s
    if principal_points is None:
        if sizes is None:
            raise InvalidInputError("invalid image_size: give image_size or principal_points", "image_size")
        pp = image_centres(sizes)
    else:
        pp = as_float_array(principal_points, "principal_points")
        if pp.shape == (2,):
            pp = np.tile(pp, (n_images, 1))
        if pp.shape != (n_images, 2):
            raise InvalidInputError(f"invalid principal_points: give (cx, cy) or {n_images} of them, got shape {pp.shape}", "principal_points")
        if not np.all(np.isfinite(pp)):
            raise InvalidInputError("invalid principal_points: contains NaN or infinity", "principal_points")
        if sizes is not None and np.any((pp < 0) | (pp > sizes - 1)):
            raise InvalidInputError(f"invalid principal_points: {pp.tolist()} lie outside the images {sizes.tolist()}", "principal_points")
    if f0 is None:
        if sizes is None:
            raise InvalidInputError("invalid f0: give f0 when image_size is not given", "f0")
        f0 = float(np.mean(sizes.max(axis=1)))
    else:
        try:
            f0 = float(f0)
        except (TypeError, ValueError):
            raise InvalidInputError(f"invalid f0: {f0!r} is not a number", "f0") from None
        if not (np.isfinite(f0) and f0 > 0):
            raise InvalidInputError(f"invalid f0: {f0} is not a positive finite number", "f0")
    return np.ascontiguousarray(pp), f0
