"""The options of ``threeview sfm`` (``SfmOptions``) and ``threeview calibrate``
(``CalibrateOptions``), each checked once when it is made (``validate`` in ``__post_init__``,
COLMAP's ``Options::Check()``): an options object that exists is valid. Every failure is an
``InvalidInputError`` naming the option."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import InvalidInputError
from ..features import CONTRAST_THRESHOLD
from ..images import read_mask
from ..lens import DEFAULT_CAMERA_MODEL, check_camera_model
from ..options import positive_number
from .triplets import PER_IMAGE
from .viewgraph import PAIR_SELECTIONS

#: SIFT features per image: COLMAP's default (``max_num_features``). Exhaustive matching grows
#: with its square; the three-image pipeline's 12,000 made fountain-P11's view graph take
#: twice pycolmap's extraction and matching (docs/sfm.md).
SFM_FEATURES = 8192
MAPPERS = ("incremental", "global")
CAMERAS = ("per-image", "single", "zoom")


@dataclass(frozen=True)
class SfmOptions:
    """The options of ``threeview sfm`` (``sfm.sfm``), checked once when made (``validate`` in
    ``__post_init__``)."""

    #: "per-image" (default for photo sets), "single" (default for videos) or "zoom" (a video:
    #: one camera per frame, its focal length a smooth fit over time, ``sfm.zoom``).
    camera: str | None = None
    #: COLMAP's camera model the mapper refines (``lens.CAMERA_MODELS``); a model with a radial
    #: term has each lens's distortion self-calibrated before the triplets (docs/lens.md).
    camera_model: str = DEFAULT_CAMERA_MODEL
    #: Each image matched with the next ``window`` (None: every pair; default for videos VIDEO_WINDOW).
    window: int | None = None
    sequence: bool = False  # photo set in order: match with a window like a video
    #: "auto" (retrieval for a photo set of more than ``EXHAUSTIVE_UP_TO`` images, else every
    #: pair or the window), "exhaustive" or "retrieval" (with a window: beside it, for loops).
    pairs: str = "auto"
    per_image: int | None = PER_IMAGE  # triplets kept per image (None: every triangle)
    focal_prior: float | None = None  # pixels: used where the images do not determine the focal length
    #: The images' EXIF focal lengths as the prior where the images do not determine it (below ``focal_prior``).
    use_exif: bool = True
    known_focal: float | None = None  # pixels: a calibration, held by the mapper
    principal_point: tuple[float, float] | None = None
    n_features: int = SFM_FEATURES
    contrast_threshold: float = CONTRAST_THRESHOLD
    max_size: int | None = 1536
    threshold: float = 1.0
    clahe: bool = False
    mask: np.ndarray | str | None = None  # an (H, W) array or an image file; read as 0/1 when made
    step: int = 1
    keyframes: bool | None = None
    #: "incremental" (pycolmap's incremental mapping seeded with the best triplet) or "global" (GLOMAP).
    mapper: str = "incremental"
    seed: int = 0
    #: COLMAP's threads in the mapping and the principal point's bundle adjustment (0: every
    #: core, its default). Its threads change the last
    #: digits of a model from run to run, which an incremental mapping can amplify (the zoom set:
    #: largest focal error 0.67 or 1.15 %); 1 gives the same model every time, and on 2 cores
    #: was no slower (docs/sfm.md).
    mapper_threads: int = 0
    #: COLMAP's dense workspace OUT/dense/ too: the registered images undistorted with their
    #: PINHOLE model (for MVS, Gaussian splatting, NeRF); it costs time and disk (docs/sfm.md).
    undistort: bool = False
    verbose: bool = True

    def __post_init__(self) -> None:
        if self.mask is not None:
            # The one mask reader, as for the CLI's --mask: a file or an array, non-zero = use.
            object.__setattr__(self, "mask", read_mask(self.mask, "mask", "mask"))
        self.validate()

    def validate(self) -> None:
        if self.camera not in (None, *CAMERAS):
            raise InvalidInputError(f"invalid camera: {self.camera!r}, expected 'per-image', 'single' or 'zoom'", "camera")
        if self.camera == "zoom" and self.known_focal is not None:
            raise InvalidInputError("invalid known_focal: one known focal length contradicts camera 'zoom'", "known_focal")
        check_camera_model(self.camera_model)
        if self.pairs not in ("auto", *PAIR_SELECTIONS):
            raise InvalidInputError(f"invalid pairs: {self.pairs!r}, expected 'auto', 'exhaustive' or 'retrieval'", "pairs")
        if self.mapper not in MAPPERS:
            raise InvalidInputError(f"invalid mapper: {self.mapper!r}, expected 'incremental' or 'global'", "mapper")
        for name in ("focal_prior", "known_focal"):
            _focal_length(getattr(self, name), name)
        if self.window is not None and self.window < 2:
            raise InvalidInputError(f"invalid window: {self.window}, at least 2 are needed for triplets", "window")
        _per_image(self.per_image)
        if self.n_features < 8:
            raise InvalidInputError(f"invalid n_features: {self.n_features}, at least 8 are needed", "n_features")
        threads = self.mapper_threads
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
            raise InvalidInputError(f"invalid mapper_threads: {threads!r}, expected 0 (every core) or more", "mapper_threads")


@dataclass(frozen=True)
class CalibrateOptions:
    """The options of ``threeview calibrate`` (``sfm.calibrate``), checked once when made."""

    single_camera: bool = False  # one focal length for all images (default: one per camera of the database)
    per_image: int | None = PER_IMAGE  # triplets kept per image (None: every triangle)
    focal_prior: float | None = None  # pixels: written where the images do not determine the focal length
    write: bool = True  # the focal lengths written into the database as priors (False: a dry run)
    threshold: float = 1.0  # the F's inlier threshold, pixels
    verbose: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for flag in ("single_camera", "write", "verbose"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise InvalidInputError(f"invalid {flag}: {getattr(self, flag)!r} is not True or False", flag)
        _per_image(self.per_image)
        _focal_length(self.focal_prior, "focal_prior")
        positive_number(self.threshold, "threshold")


def calibrate_call(options: CalibrateOptions | None, option_values: dict) -> CalibrateOptions:
    """The options of one ``sfm.calibrate`` call: ``options`` with its fields given as keywords replaced."""
    unknown = sorted(set(option_values) - {f.name for f in fields(CalibrateOptions)})
    if unknown:
        raise TypeError(f"calibrate() got an unexpected keyword argument {unknown[0]!r}")
    if options is None:
        return CalibrateOptions(**option_values)
    return replace(options, **option_values) if option_values else options


def _focal_length(value, name: str) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise InvalidInputError(f"invalid {name}: {value}, expected a positive focal length in pixels", name)


def _per_image(value) -> None:
    if value is not None and value < 1:
        raise InvalidInputError(f"invalid per_image: {value}, expected at least 1", "per_image")
