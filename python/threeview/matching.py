"""Exact mutual nearest-neighbour matching of SIFT descriptors with Lowe's ratio test.

The squared distances come from one BLAS product per block of rows,
``|a|^2 + |b|^2 - 2 a.b``, which is about ten times faster than OpenCV's brute-force
matcher on 12,000 descriptors (bench/bench_matching.py) and returns the same matches. Memory is
bounded by the block: ``ROWS_PER_BLOCK x len(b)`` float32 values.
"""

from __future__ import annotations

import numpy as np

from . import _core
from .errors import InvalidInputError

ROWS_PER_BLOCK = 512


def mutual_ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """Index pairs ``(i, j)``, shape (K, 2), such that b[j] is a[i]'s nearest neighbour, closer than
    ``ratio`` times the second nearest, and a[i] is b[j]'s nearest neighbour (L2)."""
    a = np.ascontiguousarray(desc_a, np.float32)
    b = np.ascontiguousarray(desc_b, np.float32)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise InvalidInputError(f"descriptors must be (N, D) and (M, D) arrays, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InvalidInputError("descriptors contain NaN or infinite values")
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    norm_a = np.einsum("ij,ij->i", a, a)
    norm_b = np.einsum("ij,ij->i", b, b)
    nearest = np.empty(len(a), np.int64)
    first = np.empty(len(a), np.float32)
    second = np.empty(len(a), np.float32)
    column_min = np.full(len(b), np.inf, np.float32)
    for start in range(0, len(a), ROWS_PER_BLOCK):
        stop = min(start + ROWS_PER_BLOCK, len(a))
        d = a[start:stop] @ b.T
        d *= -2.0
        d += norm_b
        d += norm_a[start:stop, None]
        rows = np.arange(stop - start)
        best = d.argmin(1)
        nearest[start:stop] = best
        first[start:stop] = d[rows, best]
        np.minimum(column_min, d.min(0), out=column_min)
        d[rows, best] = np.inf
        second[start:stop] = d.min(1)
    # Squared distances may round below zero for near-identical descriptors.
    first = np.maximum(first, 0.0)
    second = np.maximum(second, 0.0)
    # a[i] is b[j]'s nearest neighbour iff its distance equals b[j]'s column minimum (the same
    # float32 value, computed once), so no column argmin is needed.
    keep = (first < ratio * ratio * second) & (first <= column_min[nearest])
    rows = np.nonzero(keep)[0]
    return np.stack([rows, nearest[rows]], axis=1).astype(np.int64)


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
    from .points import _as_index_pairs, _camera_arrays

    if len(keypoints) != 3 or len(descriptors) != 3 or len(matches) != 3:
        raise InvalidInputError("give the keypoints and descriptors of three images and the matches of three pairs", "keypoints")
    kps = [as_points(k, f"keypoints{v}") for v, k in enumerate(keypoints)]
    desc = []
    for v, (d, k) in enumerate(zip(descriptors, kps)):
        d = np.asarray(d)
        if d.ndim != 2 or len(d) != len(k) or d.dtype.kind not in "fiu":
            raise InvalidInputError(f"invalid descriptors{v}: need one numeric row per keypoint ({len(k)}), got shape {d.shape}", f"descriptors{v}")
        desc.append(np.ascontiguousarray(d, dtype=np.float32))
    if not (np.isfinite(inlier_px) and inlier_px > 0):
        raise InvalidInputError(f"invalid inlier_px: {inlier_px}, must be positive", "inlier_px")
    ms = [_as_index_pairs(m, f"matches{n}") for m, n in zip(matches, ("01", "02", "12"))]
    return _core.transfer_matches(_camera_arrays(cameras), tuple(kps), tuple(desc), tuple(ms), float(inlier_px))
