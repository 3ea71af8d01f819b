"""The view graph: SIFT once per image (in parallel), matching of the chosen pairs (every pair,
or a sliding window for a sequence), a robust F per pair (``threeview.find_fundamental``); the
pairs with enough F inliers are its edges."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..fundamental import find_fundamental
from ..pipeline import Features, detect, match
from .progress import progress

#: A pair with fewer F inliers than this is not an edge (COLMAP's default is 15; a three-view
#: initialisation needs more to be worth running).
MIN_INLIERS = 30
#: Below this inlier ratio an F is likely fitted to repeated texture or noise.
MIN_INLIER_RATIO = 0.2


@dataclass
class Edge:
    i: int
    j: int
    F: np.ndarray  # x_j^T F x_i = 0
    matches: np.ndarray  # (M, 2) keypoint indices, every ratio-test match
    inliers: np.ndarray  # (M,) bool: F inliers

    @property
    def inlier_matches(self) -> np.ndarray:
        return self.matches[self.inliers]

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


@dataclass
class ViewGraph:
    image_sizes: list[tuple[int, int]]
    features: list[Features]
    edges: dict[tuple[int, int], Edge]
    #: Every pair that was matched, with its match and inlier counts (edge or not).
    tried: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)

    @property
    def n_images(self) -> int:
        return len(self.image_sizes)

    def edge(self, i: int, j: int):
        """(F, inlier matches) oriented from image i to image j, or None."""
        if (i, j) in self.edges:
            e = self.edges[(i, j)]
            return e.F, e.inlier_matches, e.matches
        if (j, i) in self.edges:
            e = self.edges[(j, i)]
            return e.F.T, e.inlier_matches[:, ::-1], e.matches[:, ::-1]
        return None

    def neighbours(self, v: int) -> list[int]:
        return sorted({j for i, j in self.edges if i == v} | {i for i, j in self.edges if j == v})

    def isolated_reason(self, v: int) -> str | None:
        """Why image ``v`` has no edge, or None when it has one."""
        if self.neighbours(v):
            return None
        counts = [(m, n) for (i, j), (m, n) in self.tried.items() if v in (i, j)]
        if not counts:
            return "not matched with any other image"
        best = max(counts, key=lambda c: c[1])
        return (f"does not overlap the other images: at most {best[1]} F inliers ({best[0]} matches) with any of them, "
                f"{MIN_INLIERS} needed")


def candidate_pairs(n: int, window: int | None) -> list[tuple[int, int]]:
    """Every pair (``window`` None) or each image with the next ``window`` ones (a sequence)."""
    if window is None:
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + window))]


def build_view_graph(images, *, masks=None, clahe: bool = False, n_features: int = 8000, contrast_threshold: float | None = None,
                     max_size: int | None = 1536, window: int | None = None, threshold: float = 1.0, seed: int = 0,
                     verbose: bool = True) -> ViewGraph:
    """Features, matches and robust F's of ``images`` (BGR/grey arrays); ``window`` None
    matches every pair, otherwise each image with the next ``window`` (videos)."""
    sizes = [(int(im.shape[1]), int(im.shape[0])) for im in images]
    workers = os.cpu_count() or 1

    def features(k):
        return detect(images[k], n_features=n_features, max_size=max_size, mask=None if masks is None else masks[k], clahe=clahe,
                      contrast_threshold=contrast_threshold)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        feats = list(progress(pool.map(features, range(len(images))), total=len(images), desc="features", verbose=verbose))
    pairs = candidate_pairs(len(images), window)

    def verify(pair):
        i, j = pair
        m = match(feats[i], feats[j])
        if len(m) < max(8, MIN_INLIERS):
            return pair, m, None, None
        a, b = feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]
        F, mask, _ = find_fundamental(a, b, threshold, 0.999, 10_000, seed=seed)
        return pair, m, F, np.asarray(mask, bool)

    edges, tried = {}, {}
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for (i, j), m, F, mask in progress(pool.map(verify, pairs), total=len(pairs), desc="matching + F", verbose=verbose):
            n_in = 0 if mask is None else int(mask.sum())
            tried[(i, j)] = (len(m), n_in)
            if mask is not None and n_in >= MIN_INLIERS and n_in >= MIN_INLIER_RATIO * len(m):
                edges[(i, j)] = Edge(i, j, F, m, mask)
    return ViewGraph(sizes, feats, edges, tried)
