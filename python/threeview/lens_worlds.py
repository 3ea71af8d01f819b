"""The lens self-calibration (``threeview.lens``) on seeded random worlds: each world of
``threeview.worlds`` (scenes, paths, focal lengths, noise, outliers, image sizes) seen through a
random division-model lens, or through none, and the verdict ``judge_lens`` gives it.

Shared by ``bench/verdict_lens.py`` (the large run, docs/lens_verdict.md) and the CI test of a
fixed seed set (tests/test_lens_worlds.py), so that both judge the same thing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _core
from .errors import ThreeViewError
from .lens import DEFAULT_CAMERA_MODEL, NEGLIGIBLE_LAMBDA, estimate_lens, judge_lens
from .warp import half_diagonal
from .worlds import World, make_world

#: The share of worlds seen through a pinhole lens: where a removed distortion is always wrong.
PINHOLE_SHARE = 1 / 3
#: The distortions drawn for the others: from a strong barrel (-0.25, about 20 % of the corner's
#: radius) to a mild pincushion, uniform.
LAMBDA_RANGE = (-0.25, 0.10)
#: A removed distortion is wrong when it is off the truth by more than this: the same floor
#: below which a lens is treated as a pinhole (``NEGLIGIBLE_LAMBDA``), i.e. the residual
#: distortion left in the points would itself have been called visible.
WRONG_LAMBDA = NEGLIGIBLE_LAMBDA
#: The strongest pairs the estimate uses, as ``sfm.lenses.LENS_PAIRS``.
PAIRS = 30


@dataclass
class LensTrial:
    seed: int
    world: str  # World.describe()
    lambda_true: float
    lambda_est: float  # NaN: no estimate
    lambda_std: float
    pair_dispersion: float
    applied: bool  # removed before the triplets (the verdict for SIMPLE_RADIAL)
    determined: bool
    error: str | None

    @property
    def wrong(self) -> bool:
        """Removed, and off the truth by more than ``WRONG_LAMBDA``."""
        return self.applied and abs(self.lambda_est - self.lambda_true) > WRONG_LAMBDA

    @property
    def z(self) -> float:
        """The estimate's error in its own standard deviations."""
        return abs(self.lambda_est - self.lambda_true) / self.lambda_std if self.lambda_std > 0 else np.inf


def draw_lambda(seed: int) -> float:
    rng = np.random.default_rng([seed, 41])
    return 0.0 if rng.random() < PINHOLE_SHARE else float(rng.uniform(*LAMBDA_RANGE))


def distorted_world(world: World, lam: float) -> World:
    """``world`` with each detected keypoint moved from its exact projection through the division
    lens ``lam`` (about the principal point, scale half the diagonal), its noise kept as it was:
    the noise is the detector's, in the distorted image. Clutter keypoints stay where they are."""
    if lam == 0.0:
        return world
    centre, scale = tuple(map(float, world.principal_point)), half_diagonal(*world.image_size)
    for v, (kp, pid) in enumerate(zip(world.keypoints, world.point_ids)):
        seen = pid >= 0
        exact = world.project(v, world.points[pid[seen]])
        moved = _core.division_distort(np.ascontiguousarray(exact), lam, centre, scale)
        # A pincushion's reach ends (NaN): such a point would lie far outside the image.
        moved = np.where(np.isfinite(moved), moved, exact)
        kp = kp.copy()
        kp[seen] = moved + (kp[seen] - exact)
        world.keypoints[v] = kp
    return world


def lens_trial(seed: int) -> LensTrial:
    """One world of ``seed`` through its lens (``draw_lambda``), estimated from its ``PAIRS``
    pairs of most matches (outliers included) and judged for the default camera model."""
    lam = draw_lambda(seed)
    world = distorted_world(make_world(seed), lam)
    strongest = sorted(world.matches, key=lambda p: -len(world.matches[p]))[:PAIRS]
    pairs = [world.pair(i, j) for i, j in strongest if len(world.matches[(i, j)]) >= 16]
    try:
        est = estimate_lens(pairs, world.image_size, world.principal_point)
        error = None
    except ThreeViewError as exc:
        est, error = None, str(exc)
    verdict = judge_lens(list(range(world.n_cameras)), est, error, DEFAULT_CAMERA_MODEL)
    nan = float("nan")
    return LensTrial(seed, world.describe(), lam, est.lambda_ if est else nan, est.lambda_std if est else nan,
                     est.pair_dispersion if est else nan, verdict.applied, bool(est and est.determined), error)
