"""Exact mutual nearest-neighbour matching of SIFT descriptors with Lowe's ratio test, and the
transfer matching of the robust initialiser, both run in the Rust core.

The matcher (``threeview::matching``) computes squared distances ``|a|^2 + |b|^2 - 2 a.b`` with
one packed single-precision matrix product per block of 256 rows and finds the row and column
minima in the same pass, on every core; the distance matrix is never stored whole
(bench/bench_matching.py compares it with OpenCV's brute-force and FLANN matchers).
"""

from __future__ import annotations

import numpy as np

from . import _core
from .errors import InvalidInputError


def mutual_ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """Index pairs ``(i, j)``, shape (K, 2), such that b[j] is a[i]'s nearest neighbour, closer than
    ``ratio`` times the second nearest, and a[i] is b[j]'s nearest neighbour (L2)."""
    a = np.ascontiguousarray(desc_a, np.float32)
    b = np.ascontiguousarray(desc_b, np.float32)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise InvalidInputError(f"descriptors must be (N, D) and (M, D) arrays, got {a.shape} and {b.shape}")
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    return _core.mutual_ratio_matches(a, b, float(ratio))


def as_descriptors(descriptors, keypoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three images' descriptors, one numeric row per keypoint of ``keypoints``, as the core
    takes them (float32); ``InvalidInputError`` naming the image's array otherwise."""
    if len(descriptors) != 3:
        raise InvalidInputError("invalid descriptors: give one array per image", "descriptors")
    out = []
    for v, (d, k) in enumerate(zip(descriptors, keypoints)):
        d = np.asarray(d)
        if d.ndim != 2 or len(d) != len(k) or d.dtype.kind not in "fiu":
            raise InvalidInputError(f"invalid descriptors{v}: need one numeric row per keypoint ({len(k)}), got shape "
                                    f"{d.shape} of {d.dtype}", f"descriptors{v}")
        out.append(np.ascontiguousarray(d, dtype=np.float32))
    return tuple(out)  # type: ignore[return-value]


_OPTIONS = _core.init_options()
#: Transfer matching (the core's ``init::transfer``): search radius around a pair match's
#: predicted position in the third image (x the inlier threshold), the ratio of the nearest
#: descriptor there to the next, and the percentile of the pair's own match distances it may
#: not exceed.
TRANSFER_RADIUS = _OPTIONS["transfer_radius"]
TRANSFER_RATIO = _OPTIONS["transfer_ratio"]
TRANSFER_DISTANCE_PERCENTILE = _OPTIONS["transfer_distance_percentile"]


def transfer_matches(cameras, keypoints, descriptors, matches, *, inlier_px: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matches that complete pair matches into three-view tracks, guided by the cameras (the
    robust initialiser's last step, run in the core).

    Each match (a, b) of a pair (0,1), (0,2), (1,2) whose keypoints have no match in the third
    image c is triangulated with ``cameras``, projected into c, and matched to the keypoint of
    c within ``TRANSFER_RADIUS`` x ``inlier_px`` whose descriptor is nearest a's, when it is
    ``TRANSFER_RATIO`` times nearer than the next keypoint there and no farther than the pair's
    ``TRANSFER_DISTANCE_PERCENTILE``-th match distance. Returns, per pair, the (K, 2) keypoint
    index pairs to add (none conflicts with a given match of that pair or with another added one).
    """
    from ._validate import as_points
    from .points import as_index_pairs, camera_arrays

    if len(keypoints) != 3 or len(descriptors) != 3 or len(matches) != 3:
        raise InvalidInputError("give the keypoints and descriptors of three images and the matches of three pairs", "keypoints")
    kps = [as_points(k, f"keypoints{v}") for v, k in enumerate(keypoints)]
    desc = as_descriptors(descriptors, kps)
    if not (np.isfinite(inlier_px) and inlier_px > 0):
        raise InvalidInputError(f"invalid inlier_px: {inlier_px}, must be positive", "inlier_px")
    ms = [as_index_pairs(m, f"matches{n}") for m, n in zip(matches, ("01", "02", "12"))]
    return _core.transfer_matches(camera_arrays(cameras), tuple(kps), desc, tuple(ms), float(inlier_px))
