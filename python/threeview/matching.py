"""Exact mutual nearest-neighbour matching of SIFT descriptors with Lowe's ratio test.

The squared distances come from one BLAS product per block of rows,
``|a|^2 + |b|^2 - 2 a.b``, which is about ten times faster than OpenCV's brute-force
matcher on 12,000 descriptors (bench/bench_matching.py) and returns the same matches. Memory is
bounded by the block: ``ROWS_PER_BLOCK x len(b)`` float32 values.
"""

from __future__ import annotations

import numpy as np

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


#: Transfer matching: how far from a pair match's predicted position in the third image a
#: keypoint may lie (times the inlier threshold), how much closer its descriptor must be than
#: the next keypoint's within that radius, and the percentile of the pair's own match distances
#: it may not exceed.
TRANSFER_RADIUS = 3.0
TRANSFER_RATIO = 0.9
TRANSFER_DISTANCE_PERCENTILE = 90.0


def _two_view_points(pa: np.ndarray, pb: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of (N, 2) pixel pairs with 3x4 projections: (N, 4) homogeneous."""
    rows = np.stack([xa[:, :1] * pa[2] - pa[0], xa[:, 1:] * pa[2] - pa[1], xb[:, :1] * pb[2] - pb[0], xb[:, 1:] * pb[2] - pb[1]], axis=1)
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    return np.linalg.svd(rows)[2][:, -1]


def _neighbours(points: np.ndarray, queries: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All (query, point) index pairs closer than ``radius``, by a grid of cells of that size."""
    if len(points) == 0 or len(queries) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cells = np.floor(points / radius).astype(np.int64)
    lo_cell, hi_cell = cells.min(axis=0), cells.max(axis=0)
    height = int(hi_cell[1] - lo_cell[1]) + 1

    def key(c):
        inside = ((c >= lo_cell) & (c <= hi_cell)).all(axis=-1)
        return np.where(inside, (c[..., 0] - lo_cell[0]) * height + (c[..., 1] - lo_cell[1]), -1)

    keys = key(cells)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    offsets = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)])
    qcells = np.floor(np.clip(queries / radius, -1e9, 1e9)).astype(np.int64)
    qkeys = key(qcells[:, None, :] + offsets[None]).ravel()  # -1 (outside the grid) matches no point
    start = np.searchsorted(sorted_keys, qkeys, side="left")
    counts = np.where(qkeys >= 0, np.searchsorted(sorted_keys, qkeys, side="right") - start, 0)
    query = np.repeat(np.repeat(np.arange(len(queries)), 9), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    point = order[np.repeat(start, counts) + within]
    near = np.linalg.norm(points[point] - queries[query], axis=1) < radius
    return query[near], point[near]


def transfer_matches(cameras, keypoints, descriptors, matches, *, inlier_px: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matches that complete pair matches into three-view tracks (guided by the cameras).

    Each match (a, b) of a pair (0,1), (0,2), (1,2) whose keypoints have no match in the third
    image c is triangulated with ``cameras``, projected into c, and matched to the keypoint of
    c within ``TRANSFER_RADIUS`` x ``inlier_px`` whose descriptor is nearest a's, when it is
    ``TRANSFER_RATIO`` times nearer than the next keypoint there and no farther than the pair's
    ``TRANSFER_DISTANCE_PERCENTILE``-th match distance. Repeated texture defeats the ratio test
    of the unguided matcher; within a few pixels of the predicted position it rarely does.
    Returns, per pair, the (K, 2) keypoint index pairs to add (none conflicts with a given match
    of that pair or with another added one).
    """
    pairs = ((0, 1), (0, 2), (1, 2))
    if len(keypoints) != 3 or len(descriptors) != 3 or len(matches) != 3:
        raise InvalidInputError("give the keypoints and descriptors of three images and the matches of three pairs")
    keypoints = [np.asarray(k, np.float64).reshape(-1, 2) for k in keypoints]
    for v, (k, d) in enumerate(zip(keypoints, descriptors)):
        if np.ndim(d) != 2 or len(d) != len(k):
            raise InvalidInputError(f"invalid descriptors{v}: need one row per keypoint ({len(k)}), got shape {np.shape(d)}", f"descriptors{v}")
    if not (np.isfinite(inlier_px) and inlier_px > 0):
        raise InvalidInputError(f"invalid inlier_px: {inlier_px}, must be positive", "inlier_px")
    matches = [np.asarray(m, np.int64).reshape(-1, 2) for m in matches]
    radius = TRANSFER_RADIUS * inlier_px
    P = [c.P for c in cameras]
    desc = [np.asarray(d, np.float32) for d in descriptors]
    matched = [[set() for _ in range(3)] for _ in range(3)]  # matched[v][w]: keypoints of v matched in pair (v, w)
    for m, (i, j) in zip(matches, pairs):
        matched[i][j].update(m[:, 0].tolist())
        matched[j][i].update(m[:, 1].tolist())
    triples = []
    for m, (a, b) in zip(matches, pairs):
        c = 3 - a - b
        free = np.array([x not in matched[a][c] and y not in matched[b][c] for x, y in m.tolist()], dtype=bool).reshape(-1)
        m = m[free]
        if len(m) == 0 or len(keypoints[c]) == 0:
            continue
        X = _two_view_points(P[a], P[b], keypoints[a][m[:, 0]], keypoints[b][m[:, 1]])
        depth = np.stack([X @ P[v][2] * np.sign(X[:, 3]) for v in (a, b, c)], axis=1)
        q = X @ P[c].T
        front = (depth > 0).all(axis=1) & (np.abs(q[:, 2]) > 0)
        m, predicted = m[front], q[front, :2] / q[front, 2:]
        query, point = _neighbours(keypoints[c], predicted, radius)
        if len(query) == 0:
            continue
        dist = np.linalg.norm(desc[c][point] - desc[a][m[query, 0]], axis=1)
        limit = np.percentile(np.linalg.norm(desc[a][m[:, 0]] - desc[b][m[:, 1]], axis=1), TRANSFER_DISTANCE_PERCENTILE)
        order = np.lexsort((dist, query))
        query, point, dist = query[order], point[order], dist[order]
        first = np.flatnonzero(np.r_[True, query[1:] != query[:-1]])
        has_second = np.r_[first[1:], len(query)] - first > 1
        second = np.where(has_second, dist[np.minimum(first + 1, len(dist) - 1)], np.inf)
        ok = (dist[first] <= limit) & (dist[first] < TRANSFER_RATIO * second)
        for row, k in zip(query[first][ok].tolist(), point[first][ok].tolist()):
            ids = [0, 0, 0]
            ids[a], ids[b], ids[c] = int(m[row, 0]), int(m[row, 1]), k
            triples.append(tuple(ids))
    triples = np.array(sorted(set(triples)), dtype=np.int64).reshape(-1, 3)
    # A keypoint completed twice (by two pairs' matches or two matches) is ambiguous: drop all.
    for v in range(3):
        values, counts = np.unique(triples[:, v], return_counts=True)
        triples = triples[~np.isin(triples[:, v], values[counts > 1])]
    # Each pair of a triple must already have that match, or neither of its keypoints matched
    # in that pair (else the tracks would join two keypoints of one image).
    given = [{tuple(r) for r in m.tolist()} for m in matches]

    def fits(t):
        return all((t[i], t[j]) in given[k] or (t[i] not in matched[i][j] and t[j] not in matched[j][i])
                   for k, (i, j) in enumerate(pairs))

    triples = [t for t in triples.tolist() if fits(t)]
    return tuple(np.array([(t[i], t[j]) for t in triples if (t[i], t[j]) not in given[k]], dtype=np.int64).reshape(-1, 2)
                 for k, (i, j) in enumerate(pairs))
