"""The options of three-image reconstruction (``pipeline.reconstruct``, ``threeview reconstruct``
and every job of ``threeview batch``) as one object, checked once when it is made: its
``validate()`` runs in ``__post_init__`` (COLMAP's ``Options::Check()``), so an options object
that exists is valid and no consumer checks it again. ``check_images`` adds the checks that need
the images' sizes. Every failure is an ``InvalidInputError`` naming the option. (sfm's and
calibrate's options: ``threeview.sfm.options``; bundle adjustment's: ``refine.RefineOptions``.)"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InvalidInputError
from .features import CONTRAST_THRESHOLD, N_FEATURES
from .images import MIN_IMAGE_SIDE
from .inputs import FOCAL_RANGE
from .lens import THREE_VIEW_CAMERA_MODEL, check_camera_model

#: Largest SIFT feature count (OpenCV takes an int).
MAX_FEATURES = 2**31 - 1
MODES = ("robust", "paper")


def positive_number(value, name: str, *, integer: bool = False, upper: float = math.inf) -> float | int:
    """``value`` as a positive finite number (an integer with ``integer``), at most ``upper``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInputError(f"invalid {name}: {value!r} is not a number", name)
    if integer and not isinstance(value, (int, np.integer)):
        raise InvalidInputError(f"invalid {name}: {value!r} is not an integer", name)
    if not (math.isfinite(value) and 0 < value <= upper):
        bound = "" if upper == math.inf else f" at most {upper:g}"
        raise InvalidInputError(f"invalid {name}: {value}, expected a positive finite number{bound}", name)
    return int(value) if integer else float(value)


def focal_values(values, name: str, sizes=None) -> np.ndarray | float | None:
    """One or three focal lengths (pixels), within ``FOCAL_RANGE`` of the images' ``sizes`` if given."""
    if values is None:
        return None
    arr = np.atleast_1d(np.asarray(values, dtype=object))
    if arr.ndim != 1 or len(arr) not in (1, 3):
        raise InvalidInputError(f"invalid {name}: give one or three focal lengths in pixels, got {values!r}", name)
    f = np.array([positive_number(v, name) for v in arr], dtype=float)
    if sizes is not None:
        sides = np.array([max(s) for s in sizes], float)
        lo, hi = FOCAL_RANGE
        ratio = np.broadcast_to(f, (3,)) / sides
        if np.any((ratio < lo) | (ratio > hi)):
            raise InvalidInputError(f"invalid {name}: {f.tolist()} px is outside {lo:g}-{hi:g} x the image size {sides.tolist()}", name)
    return f if len(f) == 3 else f[0]


@dataclass(frozen=True)
class ReconstructOptions:
    """How three images are reconstructed (see ``pipeline.reconstruct``)."""

    #: (cx, cy) for the three images, pixels; None: each image's centre (``views.principal_points``).
    principal_point: tuple[float, float] | None = None
    same_camera: bool = False  # one camera: one focal length (Eq. 8)
    threshold: float = 1.0  # RANSAC threshold, pixels of the full image
    n_features: int = N_FEATURES
    contrast_threshold: float | None = CONTRAST_THRESHOLD  # OpenCV SIFT's (None: CONTRAST_THRESHOLD)
    max_size: int | None = 1536  # features on images downscaled to this size (None: full size)
    clahe: bool = False  # CLAHE on the green channel (endoscopy)
    seed: int = 0  # RANSAC's
    mode: str = "robust"  # the initialiser: "robust" or "paper" (the paper's method exactly)
    focal_prior: float | tuple[float, ...] | None = None  # one or three approximate focal lengths, pixels
    known_focal: float | tuple[float, ...] | None = None  # one or three calibrated focal lengths, pixels
    #: COLMAP's camera model bundle adjustment refines (``lens.CAMERA_MODELS``); one with a
    #: radial term has the lens's distortion removed from the keypoints first (docs/lens.md).
    camera_model: str = THREE_VIEW_CAMERA_MODEL

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Every check that does not need the images."""
        for flag in ("same_camera", "clahe"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise InvalidInputError(f"invalid {flag}: {getattr(self, flag)!r} is not True or False", flag)
        positive_number(self.threshold, "threshold")
        positive_number(self.n_features, "n_features", integer=True, upper=MAX_FEATURES)
        if self.n_features < 8:
            raise InvalidInputError(f"invalid n_features: {self.n_features}, at least 8 are needed", "n_features")
        if self.contrast_threshold is not None and not positive_number(self.contrast_threshold, "contrast_threshold") < 1:
            raise InvalidInputError(f"invalid contrast_threshold: {self.contrast_threshold}, expected a value in (0, 1)",
                                    "contrast_threshold")
        if self.max_size is not None and positive_number(self.max_size, "max_size", integer=True) < MIN_IMAGE_SIDE:
            raise InvalidInputError(f"invalid max_size: {self.max_size}, at least {MIN_IMAGE_SIDE} (or None for full size)", "max_size")
        seed = self.seed
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
            raise InvalidInputError(f"invalid seed: {seed!r}, expected a non-negative integer", "seed")
        check_camera_model(self.camera_model)
        if self.mode not in MODES:
            raise InvalidInputError(f"invalid mode: {self.mode!r}, expected 'robust' or 'paper'", "mode")
        if self.focal_prior is not None and self.known_focal is not None:
            raise InvalidInputError("invalid focal_prior: give either focal_prior or known_focal, not both", "focal_prior")
        focal_values(self.focal_prior, "focal_prior")
        focal_values(self.known_focal, "known_focal")
        if self.principal_point is not None:
            pp = np.asarray(self.principal_point, dtype=object).ravel()
            if len(pp) != 2:
                raise InvalidInputError(f"invalid principal_point: give (cx, cy), got {self.principal_point!r}", "principal_point")
            for v in pp:
                if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                    raise InvalidInputError(f"invalid principal_point: {self.principal_point!r} is not two finite numbers",
                                            "principal_point")

    def check_images(self, sizes) -> None:
        """The checks that need the images' ``sizes`` ((width, height) each): one size for one
        camera, plausible focal lengths, a principal point inside the images."""
        if self.same_camera and len(set(sizes)) != 1:
            raise InvalidInputError(f"invalid same_camera: the images differ in size {sizes}", "same_camera")
        focal_values(self.focal_prior, "focal_prior", sizes)
        focal_values(self.known_focal, "known_focal", sizes)
        if self.principal_point is not None:
            cx, cy = np.asarray(self.principal_point, dtype=object).ravel()
            if any(not (0 <= cx <= w - 1 and 0 <= cy <= h - 1) for w, h in sizes):
                raise InvalidInputError(f"invalid principal_point: ({cx}, {cy}) lies outside the images {sizes}", "principal_point")


def reconstruct_call(options: ReconstructOptions | None, option_values: dict, *, names=None, verbose=False) -> ReconstructOptions:
    """The options of one ``pipeline.reconstruct`` call: ``options`` (default
    ``ReconstructOptions()``) with its fields given as keywords (``option_values``) replaced,
    and the call's own ``names`` and ``verbose`` checked."""
    from dataclasses import fields, replace

    known = {f.name for f in fields(ReconstructOptions)}
    unknown = sorted(set(option_values) - known)
    if unknown:
        raise TypeError(f"reconstruct() got an unexpected keyword argument {unknown[0]!r}")
    if options is not None and not isinstance(options, ReconstructOptions):
        raise InvalidInputError(f"invalid options: expected a ReconstructOptions, got {type(options).__name__}", "options")
    if not isinstance(verbose, (bool, np.bool_)):
        raise InvalidInputError(f"invalid verbose: {verbose!r} is not True or False", "verbose")
    if names is not None and (isinstance(names, (str, Path)) or len(list(names)) != 3):
        raise InvalidInputError(f"invalid names: give three image names, got {names!r}", "names")
    if options is None:
        return ReconstructOptions(**option_values)
    return replace(options, **option_values) if option_values else options
