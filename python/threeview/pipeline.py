"""From three images to a reconstruction: SIFT features (OpenCV), mutual ratio-test matching
with keypoint indices kept, robust optimal F per pair, the three-view decomposition, the
points of all three pairs in one frame, and bundle adjustment (pycolmap).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field

import numpy as np

from . import initialiser
from .cameras import ThreeViewResult, two_view
from .errors import InvalidInputError, ThreeViewError, TooFewMatchesError
from .fundamental import find_fundamental
from .inputs import as_image, as_images, as_masks, check_focal_lengths, check_inlier_support
from .matching import mutual_ratio_matches
from .options import CONTRAST_THRESHOLD, N_FEATURES, ReconstructOptions, reconstruct_call
from .points import PointCloud
from .refine import Refinement, RefineOptions, bundle_adjust
from .views import PAIRS, principal_points


@dataclass
class Features:
    keypoints: np.ndarray  # (N, 2) pixels of the full-resolution image
    descriptors: np.ndarray


@dataclass
class PairReport:
    pair: tuple[int, int]
    matches: int
    inliers: int
    mean_sampson_px: float
    F: np.ndarray
    inlier_matches: np.ndarray  # (K, 2) keypoint indices
    two_view: str  # "f_i=..., f_j=..." or the reason two-view self-calibration fails
    all_matches: np.ndarray | None = None  # (M, 2) keypoint indices of every match
    #: Inliers of the three cameras after the joint refinement (None: not refined).
    refined_inlier_matches: np.ndarray | None = None


@dataclass
class Reconstruction:
    image_sizes: list[tuple[int, int]]
    pairs: list[PairReport]
    cameras: ThreeViewResult
    points: PointCloud
    features: list[Features]
    names: list[str] = field(default_factory=lambda: ["image0", "image1", "image2"])
    refinement: Refinement | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    candidates: list = field(default_factory=list)
    #: False when the three-view diagnostics warn or the initialisation came from the focal sweep.
    initial_reliable: bool = True
    #: Why the initialisation is unreliable (empty when ``initial_reliable``).
    unreliable_reasons: list[str] = field(default_factory=list)

    @property
    def keypoints(self) -> list[np.ndarray]:
        return [f.keypoints for f in self.features]


class Stages:
    """Wall time per pipeline stage, with a one-line progress message per stage on stderr."""

    def __init__(self, verbose: bool = True):
        self.seconds: dict[str, float] = {}
        self.verbose = verbose

    @contextmanager
    def __call__(self, name: str):
        if self.verbose:
            print(f"  {name} ...", end="", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            yield
        except BaseException as exc:
            # The stage did not finish: say so, not its time (which would read as done).
            if self.verbose:
                print(" interrupted" if isinstance(exc, KeyboardInterrupt) else " failed", file=sys.stderr, flush=True)
            raise
        dt = time.perf_counter() - start
        self.seconds[name] = self.seconds.get(name, 0.0) + dt
        if self.verbose:
            print(f" {dt:.2f} s", file=sys.stderr, flush=True)


_opencv_lock = threading.Lock()
_opencv_users = 0  # stages inside _opencv_serial now
_opencv_threads = 0  # the setting they found, restored by the last one out


@contextmanager
def _opencv_serial():
    """OpenCV without its own worker threads while we run one image per thread: beside three
    concurrent SIFTs its parallel_for only adds workers that spin-wait (``bench/bench_sift.py``).
    ``cv2.setNumThreads`` is process-wide: concurrent uses (batch jobs on threads) share one
    count, so that the last to leave restores the caller's setting."""
    import cv2

    global _opencv_users, _opencv_threads
    with _opencv_lock:
        if _opencv_users == 0:
            _opencv_threads = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _opencv_users += 1
    try:
        yield
    finally:
        with _opencv_lock:
            _opencv_users -= 1
            if _opencv_users == 0:
                cv2.setNumThreads(_opencv_threads)


def detect(image: np.ndarray, *, n_features: int = N_FEATURES, max_size: int | None = 1536, mask=None, clahe: bool = False,
           contrast_threshold: float | None = None) -> Features:
    """SIFT on the grey (or CLAHE-enhanced green) image, downscaled so that its larger side is at
    most ``max_size``; keypoints are mapped back to full-resolution pixels. ``contrast_threshold``
    is OpenCV's SIFT parameter (default ``CONTRAST_THRESHOLD``)."""
    import cv2

    img = as_image(image, "image", "image")
    if mask is not None and np.shape(mask) != img.shape[:2]:
        raise InvalidInputError(f"invalid mask: shape {np.shape(mask)} does not match the image {img.shape[:2]}", "mask")
    if img.ndim == 3:
        img = img[:, :, 1] if clahe else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if clahe:
        img = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(img)
    scale = 1.0
    if max_size and max(img.shape) > max_size:
        scale = max_size / max(img.shape)
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if mask is not None:
            mask = cv2.resize(np.asarray(mask, np.uint8), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
    if contrast_threshold is None:
        contrast_threshold = CONTRAST_THRESHOLD
    sift = cv2.SIFT_create(nfeatures=n_features, contrastThreshold=contrast_threshold)
    kps, desc = sift.detectAndCompute(img, None if mask is None else (np.asarray(mask) > 0).astype(np.uint8))
    # OpenCV's own conversion: the same float32 coordinates as each KeyPoint.pt, without 12,000
    # Python objects under the GIL (it returns () when there are none).
    pts = np.asarray(cv2.KeyPoint_convert(kps) if kps else (), dtype=np.float64).reshape(-1, 2)
    # Pixel centres at integers: x_full = (x_small + 0.5) / scale - 0.5.
    pts = (pts + 0.5) / scale - 0.5
    return Features(pts, desc if desc is not None else np.zeros((0, 128), np.float32))


def _usable_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def detect_images(images, *, masks=None, **options) -> list[Features]:
    """:func:`detect` on each image (``masks``: None or one per image), one thread per image
    (OpenCV releases the GIL); OpenCV's own threading is off when these threads already fill
    the cores. The features are those of :func:`detect` called one by one."""
    serial = _opencv_serial() if len(images) >= _usable_cores() else nullcontext()
    with serial, ThreadPoolExecutor(max(1, len(images))) as pool:
        return list(pool.map(lambda k: detect(images[k], mask=None if masks is None else masks[k], **options), range(len(images))))


def match(a: Features, b: Features, ratio: float = 0.8) -> np.ndarray:
    """Mutual nearest neighbours passing Lowe's ratio test: (K, 2) index pairs (exact, see
    ``threeview.matching``)."""
    return mutual_ratio_matches(a.descriptors, b.descriptors, ratio)


#: The robust initialiser is one call into the Rust core (``threeview.initialiser``).
initialise = initialiser.initialise
chosen_candidate = initialiser.chosen_candidate
Candidate = initialiser.Candidate


def _percent(fraction: float) -> str:
    """A relative standard deviation as a percentage for a note: '0.31', '12', '>1000', 'undetermined'."""
    if not np.isfinite(fraction):
        return "undetermined"
    return f"{100 * fraction:.2g}" if fraction < 10 else ">1000"


def reconstruct(images, options: ReconstructOptions | None = None, *, masks=None, names=None, verbose: bool = False,
                **option_values) -> Reconstruction:
    """Three images (numpy arrays, BGR or grey, uint8 or uint16; or image file paths) -> the
    three-view initialisation (no bundle adjustment: see :func:`refine`). ``options``: a
    :class:`~threeview.options.ReconstructOptions`, whose fields may also be given as keywords
    (``reconstruct(images, max_size=None)``; they replace those of ``options``): the initialiser's
    ``mode``, "robust" or "paper" (see :func:`initialise`); ``focal_prior`` adds candidates
    with known focal lengths (pixels); ``known_focal`` (a calibration, pixels) is used by every
    candidate. ``masks``: one mask for all images or three, arrays or paths of the images' size
    (non-zero = use).

    Every argument is checked before any work (``InvalidInputError`` naming it; see
    ``threeview.options``). Raises ``TooFewMatchesError`` naming the pair when a pair's matches
    do not support a fundamental matrix (the images do not overlap), ``DegenerateConfigurationError``
    when the initialisation's focal lengths lie outside ``inputs.FOCAL_RANGE`` x the image size,
    and the core's typed errors when the cameras cannot be determined."""
    opts = reconstruct_call(options, option_values, names=names, verbose=verbose)
    images, file_names = as_images(images)
    names = names or file_names
    sizes = [(int(im.shape[1]), int(im.shape[0])) for im in images]
    opts.check_images(sizes)
    masks = as_masks(masks, sizes)
    stage = Stages(verbose)
    with stage("features (SIFT)"):
        feats = detect_images(images, masks=masks, n_features=opts.n_features, max_size=opts.max_size, clahe=opts.clahe,
                              contrast_threshold=opts.contrast_threshold)
    pp = principal_points(sizes, opts.principal_point)
    f0 = float(np.mean([max(s) for s in sizes]))
    reports = []
    for i, j in PAIRS:
        with stage(f"matching {i}-{j}"):
            m = match(feats[i], feats[j])
        if len(m) < 8:
            raise TooFewMatchesError(f"pair ({i}, {j}) has {len(m)} matches, at least 8 are needed", pair=(i, j), got=len(m), needed=8)
        a, b = feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]
        with stage(f"fundamental matrix {i}-{j}"):
            F, mask, info = find_fundamental(a, b, opts.threshold, 0.999, 10_000, seed=opts.seed)
        check_inlier_support((i, j), len(m), int(info.num_inliers))
        try:
            tv = two_view(F, a[mask], b[mask], principal_points=pp[[i, j]], f0=f0, cameras=(i, j))
            tv_text = f"f{i}={tv.focal_lengths[0]:.1f}, f{j}={tv.focal_lengths[1]:.1f}"
        except ThreeViewError as exc:
            tv_text = f"fails: {exc}"
        reports.append(PairReport((i, j), len(m), int(info.num_inliers), info.mean_sampson_px, F, m[mask], tv_text, all_matches=m))
    colour_images = [np.asarray(im)[:, :, ::-1] if np.asarray(im).ndim == 3 else np.asarray(im) for im in images]
    with stage(f"three-view initialisation ({opts.mode}) and points"):
        cams, cloud, candidates = initialise([r.F for r in reports], [f.keypoints for f in feats], [r.inlier_matches for r in reports],
                                             image_sizes=sizes, principal_points=pp, mode=opts.mode, focal_prior=opts.focal_prior,
                                             known_focal=opts.known_focal, matches=[r.all_matches for r in reports], inlier_px=opts.threshold,
                                             descriptors=[f.descriptors for f in feats],
                                             focal_mode="equal-project" if opts.same_camera else "free", images=colour_images)
    check_focal_lengths(cams.cameras, sizes)
    # The initialiser's one verdict: the cameras' reliable flag and warnings.
    reliable, reasons = bool(cams.reliable), list(cams.warnings)
    notes = []
    if candidates:
        chosen = chosen_candidate(candidates)
        notes.append("initialisation candidates (mean truncated squared reprojection error, px^2): " + "; ".join(
            f"{c.label}: {c.score:.3g}" + (f" f=({', '.join(f'{f:.0f}' for f in c.focal_lengths)})" if c.focal_lengths else f" failed ({c.failure})")
            for c in candidates) + f"; chosen: {chosen.label}")
        if chosen.inlier_matches is not None:
            for r, im in zip(reports, chosen.inlier_matches):
                r.refined_inlier_matches = im
            notes.append("cameras refined jointly on the matches of the three pairs and the three-view tracks; inliers before -> after: "
                         + ", ".join(f"{r.pair[0]}{r.pair[1]} {r.inliers} -> {len(r.refined_inlier_matches)}" for r in reports)
                         + "; focal lengths determined by the matches to +-"
                         + "/".join(_percent(v) for v in chosen.focal_std) + " % (one standard deviation)")
        if chosen.label.startswith("focal sweep"):
            notes.append("no focal lengths from the fundamental matrices explained the matches: the initialisation is the best "
                         "of a sweep over equal focal lengths; only bundle adjustment determines the focal lengths")
        if chosen.label.startswith("focal prior"):
            notes.append("the focal prior was used: it explains the matches better than the focal lengths from the F's")
    return Reconstruction(sizes, reports, cams, cloud, feats, list(names) if names else ["image0", "image1", "image2"],
                          stage_seconds=stage.seconds, notes=notes, candidates=candidates, initial_reliable=reliable,
                          unreliable_reasons=reasons)


def refine(rec: Reconstruction, options: RefineOptions = RefineOptions(), *, verbose: bool = False) -> Reconstruction:
    """Bundle-adjust the initialisation (pycolmap); the result is in ``rec.refinement``."""
    stage = Stages(verbose)
    with stage("bundle adjustment"):
        rec.refinement = bundle_adjust(rec.points, rec.keypoints, rec.image_sizes, options, names=rec.names)
    rec.stage_seconds.update(stage.seconds)
    return rec


# Moved to ``threeview.report``; kept importable from here for existing callers.
from .report import to_json, write_outputs  # noqa: E402,F401
