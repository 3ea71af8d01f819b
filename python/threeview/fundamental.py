"""Fundamental matrices from matches, OpenCV's convention ``x2^T F x1 = 0``.

- ``find_fundamental``: robust (LO-RANSAC, 7-point, MSAC, DEGENSAC test, optional real-focal
  check) with the maximum-likelihood EFNS refinement on the inliers; call shape of
  ``cv2.findFundamentalMat``.
- ``fundamental_optimal``: maximum-likelihood F of inlier matches (EFNS, Kanatani & Sugaya).
- ``fundamental_8point``: the normalised linear 8-point method.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _core
from ._validate import as_points, image_geometry
from .errors import InvalidInputError


class FundamentalInfo(NamedTuple):
    num_inliers: int
    mean_sampson_px: float
    iterations: int
    degenerate_samples: int
    imaginary_rejected: int
    local_optimisations: int
    refined: bool


class FundamentalResult(NamedTuple):
    """Unpacks as ``F, mask, info``; ``mask`` is an (N,) bool array of inliers."""

    F: np.ndarray
    mask: np.ndarray
    info: FundamentalInfo


class OptimalFundamental(NamedTuple):
    """``rms_px``: RMS reprojection error per image point; ``fallback``: EFNS did not converge
    and F is the Levenberg-Marquardt minimum of the Sampson error (rank 2)."""

    F: np.ndarray
    rms_px: float
    efns_iterations: int
    outer_iterations: int
    converged: bool
    fallback: bool


def _pair(points1, points2) -> tuple[np.ndarray, np.ndarray]:
    a, b = as_points(points1, "points1"), as_points(points2, "points2")
    if len(a) != len(b):
        raise InvalidInputError(f"invalid points2: {len(a)} points in points1 but {len(b)} in points2", "points2")
    return a, b


def find_fundamental(
    points1,
    points2,
    threshold: float = 1.0,
    confidence: float = 0.999,
    max_iterations: int = 10_000,
    *,
    seed: int = 0,
    refine: bool = True,
    real_focal_check: bool = False,
    image_size=None,
    principal_points=None,
) -> FundamentalResult:
    """Robust fundamental matrix, ``x2^T F x1 = 0`` (like ``cv2.findFundamentalMat(points1,
    points2, method, threshold, confidence, max_iterations)``).

    Args:
        points1, points2: (N, 2) matched pixel positions (N >= 8).
        threshold: inlier threshold on the Sampson distance, pixels.
        confidence: stop when an all-inlier sample has been drawn with this probability.
        seed: seeds the sampler (the result is reproducible).
        refine: maximum-likelihood (EFNS) refinement on the inliers.
        real_focal_check: reject hypotheses whose two-view focal lengths are imaginary
            (Kocur et al. 2024); needs ``image_size`` or ``principal_points``.
    """
    a, b = _pair(points1, points2)
    pp = None
    f0 = 0.0
    if real_focal_check:
        pp, f0 = image_geometry(2, image_size, principal_points, None if image_size is not None else 1000.0)
    return _core.find_fundamental(a, b, float(threshold), float(confidence), int(max_iterations), int(seed), bool(refine), pp, float(f0))


def fundamental_optimal(points1, points2) -> OptimalFundamental:
    """Maximum-likelihood F of inlier matches (minimum reprojection error under the rank
    constraint): EFNS inside Kanatani and Sugaya's correction loop, from the 8-point start."""
    return _core.fundamental_optimal(*_pair(points1, points2))


def fundamental_8point(points1, points2) -> np.ndarray:
    """Hartley-normalised linear 8-point F (rank 2, unit norm), ``x2^T F x1 = 0``. Not optimal,
    not robust: the initial value of the estimators above."""
    return _core.fundamental_8point(*_pair(points1, points2))
