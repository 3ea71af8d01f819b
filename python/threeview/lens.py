"""Lenses: COLMAP's camera models as threeview names them, and the radial distortion
self-calibrated from a lens's pairs before the three-view decomposition (the core's
``distortion`` module: a one-parameter division model, Fitzgibbon 2001, docs/lens.md).

The paper's decomposition needs pinhole F's. A lens that bends lines biases the F's of raw
pixels and the focal lengths decomposed from them (a compact camera's 8-26 %), so each lens's
distortion is estimated from the matches of its pairs first, the triplets run on undistorted
points, and the mapper starts from the estimate converted to its model's first radial term."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _core
from ._validate import as_points
from .errors import InvalidInputError

#: COLMAP's camera models that threeview maps with, and their parameters in COLMAP's order.
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "OPENCV_FISHEYE": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}
#: The default of ``sfm`` and ``calibrate``'s view: COLMAP's own, one radial term. Measured
#: against SIMPLE_PINHOLE on undistorted and warped sets in docs/lens.md.
DEFAULT_CAMERA_MODEL = "SIMPLE_RADIAL"
#: The default of the three-image commands (``reconstruct``, ``batch``): three views pin a
#: radial term down poorly, and refining one beside the focal lengths made them worse on the
#: undistorted Strecha triplets (median 0.42 % against 0.29 %, castle-P19 0.65 % against 0.39 %;
#: docs/lens.md), so it is asked for, not assumed.
THREE_VIEW_CAMERA_MODEL = "SIMPLE_PINHOLE"
#: Models whose radial distortion is a polynomial in the pinhole radius (``k1`` its first term),
#: which the division model's estimate converts to; a fisheye model's is in the ray's angle.
PERSPECTIVE_DISTORTION = ("SIMPLE_RADIAL", "RADIAL", "OPENCV")

#: lambda is about the relative change of scale the lens makes at the image's corners. A lens
#: whose |lambda| is below this is treated as a pinhole: it is the estimate's floor on scenes of
#: a few planes, where an F can mimic some distortion (a rendered pinhole set of three planes at
#: 320 x 240 gives +0.006 +- 0.001; fountain-P11, distributed undistorted, -0.001). Above it a
#: pinhole model cannot explain the images (fountain-P11 warped by k1 = -0.08: lambda = -0.039,
#: the focal lengths decomposed from raw pixels 0.4-6.5 % off).
NEGLIGIBLE_LAMBDA = 0.01
#: The largest standard deviation of lambda with which a focal length decomposed from the
#: undistorted points may still be called determined: lambda is about the relative scale error
#: at the corners, so 0.005 spends half of the 1 % that "determined" promises.
MAX_LAMBDA_STD = 0.005
#: The pairs' dispersion (``DivisionEstimate.pair_dispersion``, the Birge ratio of their own
#: lambdas about the joint one) beyond which they show distortions that differ between images:
#: one lambda is then no image's lens (a zoom lens without EXIF, whose distortion in pixels
#: scales with each image's focal length: the rendered zoom set through k1 = -0.15, 16 views at
#: 0.8-1.8 x the width, gives 8.7; at +0.05, 4.6). One lens shared by every image stays below it:
#: 80 random worlds (``lens_worlds``) gave 1.35 median, 3.39 at the 99th percentile, 4.0 at most.
DISAGREEING_PAIRS = 4.0


#: The pinhole model a lens of a perspective model is mapped with when the pairs show no
#: distortion that they determine: a radial term that bundle adjustment refines with nothing to
#: pin it down trades with the focal length and the poses (the undistorted sinus endoscopy frames:
#: 0.148 deg with SIMPLE_RADIAL, 0.113 deg with SIMPLE_PINHOLE).
PINHOLE_OF = {"SIMPLE_RADIAL": "SIMPLE_PINHOLE", "RADIAL": "SIMPLE_PINHOLE", "OPENCV": "PINHOLE"}


def mapped_model(camera_model: str, lens) -> str:
    """The model a camera of ``camera_model`` is mapped with, given its ``LensCalibration`` (or
    None): its pinhole counterpart (``PINHOLE_OF``) when the lens's distortion was estimated and
    not removed (negligible, or not determined) and its pairs agree on it, else ``camera_model``:
    where they disagree, the images' distortions differ, and each camera's radial term is
    bundle adjustment's to find (the zoom set through k1 = -0.15 mapped as SIMPLE_PINHOLE: 9.9 %
    median focal error)."""
    if lens is not None and lens.estimate is not None and not lens.applied and not lens.estimate.disagrees:
        return PINHOLE_OF.get(camera_model, camera_model)
    return camera_model


def has_distortion(camera_model: str) -> bool:
    """The model has terms of lens distortion (every one but the pinholes)."""
    return camera_model not in ("SIMPLE_PINHOLE", "PINHOLE")


def check_camera_model(name) -> str:
    """``name`` if it is one of ``CAMERA_MODELS``, else an ``InvalidInputError`` naming it."""
    if name not in CAMERA_MODELS:
        raise InvalidInputError(f"invalid camera_model: {name!r}, expected one of {', '.join(CAMERA_MODELS)}", "camera_model")
    return name


class DivisionEstimate(NamedTuple):
    """One lens's division model ``u = c + (d - c) / (1 + lambda |d - c|^2 / s^2)`` estimated
    from its pairs, with what it explains (built by the core)."""

    lambda_: float
    lambda_std: float  # inf when the pairs do not determine it; inflated by pair_dispersion > 1
    pair_dispersion: float  # the pairs' own lambdas' scatter about lambda_, in their sds (NaN: < 2 pairs)
    centre: list  # the distortion centre, the principal point (pixels, threeview's convention)
    scale: float  # s: half the image diagonal (pixels)
    rms_px: float  # the inliers' RMS Sampson error, undistorted and raw
    rms_px_pinhole: float
    inliers: int
    inliers_pinhole: int
    evaluations: int

    @property
    def corner_shift_px(self) -> float:
        """How far the model moves the image's corners (pixels; positive outwards, a barrel)."""
        return self.scale / (1.0 + self.lambda_) - self.scale

    @property
    def visible(self) -> bool:
        """The distortion can bias a focal length (``NEGLIGIBLE_LAMBDA``), and the pairs show it
        (three of its standard deviations)."""
        return abs(self.lambda_) > max(NEGLIGIBLE_LAMBDA, 3.0 * self.lambda_std)

    @property
    def determined(self) -> bool:
        return bool(np.isfinite(self.lambda_std) and self.lambda_std <= MAX_LAMBDA_STD)

    @property
    def disagrees(self) -> bool:
        """The pairs show distortions that differ between images (``DISAGREEING_PAIRS``)."""
        return bool(np.isfinite(self.pair_dispersion) and self.pair_dispersion > DISAGREEING_PAIRS)

    def undistort(self, pixels) -> np.ndarray:
        """The pinhole points of distorted pixels (N, 2)."""
        return _core.division_undistort(as_points(pixels, "pixels"), float(self.lambda_), tuple(map(float, self.centre)),
                                        float(self.scale))

    def distort(self, points) -> np.ndarray:
        """The distorted pixels of pinhole points (N, 2); NaN where a pincushion has none."""
        return _core.division_distort(as_points(points, "points"), float(self.lambda_), tuple(map(float, self.centre)),
                                      float(self.scale))

    def colmap_k1(self, focal_length: float) -> float:
        """The first radial term of COLMAP's perspective models (``x_d = x_u (1 + k1 |x_u|^2)`` in
        normalised coordinates) that matches the model to first order: ``k1 = lambda f^2 / s^2``."""
        return float(self.lambda_ * focal_length**2 / self.scale**2)

    def statement(self) -> str:
        how = f"+- {self.lambda_std:.2g}" if np.isfinite(self.lambda_std) else "(not determined by the pairs)"
        return (f"division model lambda = {self.lambda_:+.4f} {how}, {self.corner_shift_px:+.1f} px at the corners; "
                f"RMS epipolar error {self.rms_px:.3f} px undistorted, {self.rms_px_pinhole:.3f} px raw")


def estimate_lens(pairs, image_size, principal_point, inlier_px: float = 1.5) -> DivisionEstimate:
    """The division model of one lens from its pairs' matches ``[(points_a, points_b), ...]``
    (pixels of images of ``image_size`` (w, h); outliers allowed), centred on ``principal_point``,
    scale half the image diagonal. ``inlier_px`` is the least outlier threshold: the core raises
    it to three times the matches' noise."""
    w, h = image_size
    pairs = [(as_points(a, f"pairs[{k}][0]"), as_points(b, f"pairs[{k}][1]")) for k, (a, b) in enumerate(pairs)]
    cx, cy = (float(v) for v in principal_point)
    return _core.estimate_division_model(pairs, (cx, cy), 0.5 * float(np.hypot(w, h)), float(inlier_px))


def distortion_terms(model: str, params) -> dict[str, float]:
    """The distortion terms of a COLMAP camera of ``model`` among its ``params`` (COLMAP's
    order), by their names in ``CAMERA_MODELS``: {} for a pinhole."""
    names = CAMERA_MODELS[check_camera_model(model)]
    return {n: float(v) for n, v in zip(names, params) if n not in ("f", "fx", "fy", "cx", "cy")}


def colmap_params(model: str, focal_length: float, principal_point_colmap, k1: float = 0.0) -> list[float]:
    """The parameters of a COLMAP camera of ``model`` (COLMAP's order) from a focal length, a
    principal point in COLMAP's pixels and the first radial term where the model has one (a
    fisheye's terms start at 0: its radial function is of the angle)."""
    cx, cy = (float(v) for v in principal_point_colmap)
    f = float(focal_length)
    k = float(k1) if model in PERSPECTIVE_DISTORTION else 0.0
    return {
        "SIMPLE_PINHOLE": [f, cx, cy],
        "PINHOLE": [f, f, cx, cy],
        "SIMPLE_RADIAL": [f, cx, cy, k],
        "RADIAL": [f, cx, cy, k, 0.0],
        "OPENCV": [f, f, cx, cy, k, 0.0, 0.0, 0.0],
        "OPENCV_FISHEYE": [f, f, cx, cy, 0.0, 0.0, 0.0, 0.0],
    }[check_camera_model(model)]


@dataclass
class LensCalibration:
    """One lens's estimate and what it means for the focal lengths of its images (``judge_lens``)."""

    images: list[int]
    estimate: DivisionEstimate | None
    #: Why there is no estimate (too few pairs, images that need not share a lens), else None.
    error: str | None
    #: The initialisations saw keypoints undistorted by ``estimate``, and bundle adjustment starts from it.
    applied: bool
    #: Why the focal lengths of its images cannot be called determined, else None.
    doubt: str | None
    #: Why the pairs alone do not confirm the estimate (``judge_lens``'s ``unconfirmed``), else None.
    unconfirmed: str | None = None

    @property
    def statement(self) -> str:
        if self.estimate is None:
            return f"lens distortion not estimated ({self.error})"
        use = "removed before the three-view initialisation" if self.applied else "not removed"
        return f"{self.estimate.statement()}; {use}" + (f" ({self.unconfirmed})" if self.unconfirmed else "")

    def k1(self, focal_length: float) -> float:
        """The first radial term a camera of this lens starts from: the estimate's where it is
        applied, else 0 (a lens treated as a pinhole)."""
        return self.estimate.colmap_k1(focal_length) if self.applied else 0.0

    def report(self, names) -> dict:
        """The lens as the reports record it, its images by ``names``."""
        est = self.estimate
        entry = {"images": [names[v] for v in self.images], "statement": self.statement, "removed_before_triplets": self.applied,
                 "doubt": self.doubt}
        if est is not None:
            entry |= {"division_lambda": est.lambda_, "division_lambda_std": est.lambda_std if np.isfinite(est.lambda_std) else None,
                      "division_pair_dispersion": est.pair_dispersion if np.isfinite(est.pair_dispersion) else None,
                      "division_scale_px": est.scale, "corner_shift_px": est.corner_shift_px, "rms_px": est.rms_px,
                      "rms_px_raw": est.rms_px_pinhole}
        return entry


def judge_lens(images, est: DivisionEstimate | None, error, camera_model: str, unconfirmed: str | None = None) -> LensCalibration:
    """The verdict of one lens's estimate (None: not estimated, ``error`` says why) for a camera
    of ``camera_model``: with a radial term, a visible distortion that the pairs determine is
    removed before the initialisations, and the focal lengths beside a lambda the pairs do not pin down, or
    that they disagree on (``DivisionEstimate.disagrees``: nothing is removed), are uncertain; with a pinhole
    model, a visible distortion biases them. ``unconfirmed``: why
    the pairs taken one by one do not show the estimate's distortion (``confirms``); it is
    then not taken as visible, and not as determined either."""
    if est is None:
        return LensCalibration(list(images), None, error, False, None)
    visible = est.visible and unconfirmed is None
    if not has_distortion(camera_model):
        # Pairs that disagree are not called biased here: three images' three pairs (reconstruct's
        # default model) scatter too much for their dispersion alone to condemn a pinhole.
        doubt = (f"biased: the lens distorts ({est.corner_shift_px:+.1f} px at the corners), which the {camera_model} model "
                 "cannot explain; use a model of lens distortion, e.g. SIMPLE_RADIAL") if visible else None
        return LensCalibration(list(images), est, None, False, doubt, unconfirmed)
    if est.disagrees:
        # One lambda is no image's lens: nothing is removed, and each camera's radial term is left to the mapper.
        doubt = (f"uncertain: the pairs show distortions that differ between the images (dispersion {est.pair_dispersion:.1f}), "
                 "e.g. a zoom lens without EXIF; each camera's distortion is left to bundle adjustment")
        return LensCalibration(list(images), est, None, False, doubt, unconfirmed)
    if unconfirmed is not None:
        doubt = f"uncertain: the pairs do not agree on the lens distortion ({unconfirmed}), which biases a focal length beside it"
    elif not est.determined:
        doubt = (f"uncertain: the pairs do not pin down the lens distortion (lambda = {est.lambda_:+.3f} +- {est.lambda_std:.2g}), "
                 "which biases a focal length beside it")
    else:
        doubt = None
    # Only a distortion the pairs pin down is removed: an undetermined one is a guess (the sinus
    # endoscopy's forward motion, undistorted frames: lambda = +0.28 +- 0.03, its pairs alone
    # -0.52 to +0.32; removed, the rotation error grew from 0.113 to 0.180 deg).
    return LensCalibration(list(images), est, None, bool(visible and est.determined), doubt, unconfirmed)


def confirms(est: DivisionEstimate, alone) -> str | None:
    """Why the lambdas of each pair ``alone`` (NaN: no estimate) do not confirm a visible joint
    estimate ``est`` (None: they do, or ``est`` is not visible): each must show a distortion of
    its sign beyond ``NEGLIGIBLE_LAMBDA``. For few pairs, the profile's standard deviation is far too small:
    the pairs of three undistorted castle-P19 images, alone, gave lambda from -0.11 to +0.16
    at +-0.001 to 0.016, and 8 of its 32 triplets a joint estimate 0.010-0.072 at 3 standard
    deviations; a lens's real distortion shows in every pair (docs/lens.md)."""
    if not est.visible or all(np.sign(lam) == np.sign(est.lambda_) and abs(lam) > NEGLIGIBLE_LAMBDA for lam in alone):
        return None
    return "each pair alone: lambda = " + ", ".join(f"{lam:+.3f}" for lam in alone)
