"""The conventions every module shares about the views: the order of the three pairs of a
triplet, and the default principal point (the image centre in OpenCV's pixels, whose first
pixel's centre is at 0)."""

from __future__ import annotations

import numpy as np

#: The pairs of three views, in the order of every per-pair list (F's, matches, reports).
PAIRS = ((0, 1), (0, 2), (1, 2))


def image_centres(sizes) -> np.ndarray:
    """The centres ((w - 1) / 2, (h - 1) / 2) of images of ``sizes`` ((width, height) each), (n, 2)."""
    return (np.asarray(sizes, np.float64).reshape(-1, 2) - 1.0) / 2.0


def principal_points(sizes, given=None) -> np.ndarray:
    """One principal point per image: ``given`` (cx, cy) for all of them, else each image's centre."""
    if given is None:
        return image_centres(sizes)
    return np.tile(np.asarray(given, np.float64), (len(sizes), 1))
