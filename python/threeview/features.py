"""The one feature stage, for every command and bench: SIFT keypoints and descriptors (OpenCV),
one thread per image; the core's exact mutual ratio-test matching; and the robust F of a
pair's matches (``find_fundamental``: LO-RANSAC and EFNS)."""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError
from .fundamental import FundamentalResult, find_fundamental
from .images import as_image
from .matching import mutual_ratio_matches

#: SIFT defaults: at most 12,000 features at contrast threshold 0.02 (OpenCV's default is 0.04),
#: about COLMAP's density. Against 8,000 at 0.04 they take castle-P19 from 2.14 % median focal
#: error and 13 failed triplets before BA to 0.73 % and 9 (docs/benchmarks.md); the core's exact
#: matcher (``threeview.matching``) keeps their matching under 0.1 s per pair (section
#: "Descriptor matching" of docs/benchmarks.md).
N_FEATURES = 12000
CONTRAST_THRESHOLD = 0.02
#: The robust F's RANSAC stops when an all-inlier sample has been drawn with this probability,
#: or after this many samples.
F_CONFIDENCE, F_MAX_ITERATIONS = 0.999, 10_000


@dataclass
class Features:
    keypoints: np.ndarray  # (N, 2) pixels of the full-resolution image
    descriptors: np.ndarray


_opencv_lock = threading.Lock()
_opencv_users = 0  # stages inside opencv_serial now
_opencv_threads = 0  # the setting they found, restored by the last one out


@contextmanager
def opencv_serial():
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


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, where the system has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def detect_images(images, *, masks=None, **options) -> list[Features]:
    """:func:`detect` on each image (``masks``: None or one per image), one thread per image
    (OpenCV releases the GIL); OpenCV's own threading is off when these threads already fill
    the cores. The features are those of :func:`detect` called one by one."""
    serial = opencv_serial() if len(images) >= usable_cores() else nullcontext()
    with serial, ThreadPoolExecutor(max(1, len(images))) as pool:
        return list(pool.map(lambda k: detect(images[k], mask=None if masks is None else masks[k], **options), range(len(images))))


def match(a: Features, b: Features, ratio: float = 0.8) -> np.ndarray:
    """Mutual nearest neighbours passing Lowe's ratio test: (K, 2) index pairs (exact, see
    ``threeview.matching``)."""
    return mutual_ratio_matches(a.descriptors, b.descriptors, ratio)


def pair_fundamental(a: Features, b: Features, matches: np.ndarray, threshold: float = 1.0, seed: int = 0) -> FundamentalResult:
    """The robust F of two images' ``matches`` ((K, 2) keypoint indices, K >= 8), ``x_b^T F x_a
    = 0``: (F, inlier mask, info) of ``find_fundamental`` with Sampson ``threshold`` (pixels)."""
    return find_fundamental(a.keypoints[matches[:, 0]], b.keypoints[matches[:, 1]], threshold, F_CONFIDENCE, F_MAX_ITERATIONS,
                            seed=seed)
