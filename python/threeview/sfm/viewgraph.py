"""The view graph: SIFT once per image (one executor task each: the worker reads the image file
and writes its features into a folder of the run), matching of the chosen pairs (every
pair, or a sliding window for a sequence) and a robust F per pair (``features.pair_fundamental``),
on threads in this process or, on a cluster, in executor tasks that read the features' files;
the pairs with enough F inliers are its edges."""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DegenerateConfigurationError
from ..features import Features, detect, match, pair_fundamental
from ..images import read_image
from .progress import progress
from .retrieval import RETRIEVAL_NEIGHBOURS, retrieval_pairs, transitive_pairs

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


class FeatureStore(Sequence):
    """Each image's features in its file (``save_features``), read when asked for, the
    ``cached`` most recently used kept (None: all): a long video's run then holds a window's
    features, not every frame's (0.7 MB each at 5,000 SIFT features). Safe for threads."""

    def __init__(self, files, cached: int | None = None):
        self.files = [str(f) for f in files]
        self.cached = cached
        self._cache: OrderedDict[int, Features] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, v):
        if isinstance(v, slice):
            return [self[k] for k in range(*v.indices(len(self)))]
        v = range(len(self))[v]
        with self._lock:
            if v in self._cache:
                self._cache.move_to_end(v)
                return self._cache[v]
        feats = load_features(self.files[v])
        with self._lock:
            self._cache[v] = feats
            while self.cached is not None and len(self._cache) > self.cached:
                self._cache.popitem(last=False)
        return feats


def cache_size(window: int | None) -> int | None:
    """Features a store keeps for matching each image with the next ``window`` (None: every
    pair, all kept): the pairs in flight on the threads span a few windows."""
    return None if window is None else 4 * (window + 1) + 2 * (os.cpu_count() or 1)


@dataclass
class ViewGraph:
    image_sizes: list[tuple[int, int]]
    #: Per image (a ``FeatureStore`` over ``feature_files`` while a run has them, a list otherwise).
    features: Sequence[Features]
    edges: dict[tuple[int, int], Edge]
    #: Every pair that was matched, with its match and inlier counts (edge or not).
    tried: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    #: Each image's features as written by ``extract_features`` (None: only in memory), which
    #: the triplet tasks read instead of receiving the descriptors.
    feature_files: list[str] | None = None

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


@dataclass(frozen=True)
class FeatureSettings:
    n_features: int = 8000
    contrast_threshold: float | None = None
    max_size: int | None = 1536
    clahe: bool = False


def compact(feats: Features) -> Features:
    """``feats`` with its descriptors as bytes when that loses nothing (OpenCV's SIFT values are
    whole numbers 0-255 held as float32): a long video keeps every frame's features, now a
    quarter of the memory; the matcher and the initialiser take them as they are."""
    d = feats.descriptors
    if d.dtype == np.uint8 or not np.array_equal(d, as_bytes := d.astype(np.uint8)):
        return feats
    return Features(feats.keypoints, as_bytes)


def save_features(path, feats: Features) -> None:
    np.savez(path, keypoints=feats.keypoints, descriptors=feats.descriptors)


def load_features(path) -> Features:
    with np.load(path) as data:
        return Features(data["keypoints"], data["descriptors"])


def extract_features(task: tuple[str, str, str | None, FeatureSettings]) -> str:
    """One executor task: (image file, features file to write, mask ``.npy`` file or None,
    settings) -> the features file. Runs on a worker, which reads its own inputs."""
    image, out, mask, settings = task
    # Not strict: ``read_inputs`` decoded the run's files strictly, or the run wrote them.
    feats = detect(read_image(Path(image), strict=False), n_features=settings.n_features, max_size=settings.max_size,
                   mask=None if mask is None else np.load(mask), clahe=settings.clahe, contrast_threshold=settings.contrast_threshold)
    save_features(out, compact(feats))
    return out


def verify_pair(a: Features, b: Features, threshold: float = 1.0, seed: int = 0):
    """Ratio-test matches of two images' features and a robust F on them: (matches, F, inlier
    mask), F and mask None when there are too few matches or they determine no F (a video's
    repeated frames: every match in place)."""
    m = match(a, b)
    if len(m) < max(8, MIN_INLIERS):
        return m, None, None
    try:
        F, inliers, _ = pair_fundamental(a, b, m, threshold, seed)
    except DegenerateConfigurationError:
        return m, None, None
    return m, F, np.asarray(inliers, bool)


def is_edge(matches, inliers) -> bool:
    """Whether a verified pair is an edge: enough F inliers, and a large enough share of the matches."""
    n_in = 0 if inliers is None else int(inliers.sum())
    return n_in >= MIN_INLIERS and n_in >= MIN_INLIER_RATIO * len(matches)


#: How the pairs to match are chosen: every pair (or a sequence's window), or image retrieval
#: (``retrieval``; with a window, its pairs beside the window's: loops of a video).
PAIR_SELECTIONS = ("exhaustive", "retrieval")


def build_view_graph(image_files, image_sizes, feature_dir, *, mask=None, settings: FeatureSettings = FeatureSettings(),
                     executor=None, window: int | None = None, pairs: str = "exhaustive", threshold: float = 1.0, seed: int = 0,
                     verbose: bool = True) -> ViewGraph:
    """Features, matches and robust F's of the images in ``image_files`` (of sizes
    ``image_sizes``, (w, h)); ``window`` None matches every pair, otherwise each image with the
    next ``window`` (videos); ``pairs`` "retrieval" matches instead (or, with a window, besides)
    each image's retrieved neighbours, then a bounded round of transitive pairs
    (``sfm.retrieval``). The features are extracted on ``executor`` (default serial) into
    ``feature_dir``, which its workers must see at the same path (on a cluster they match the
    pairs from there too); ``mask`` (one array for every image) is written there for them."""
    from ..executor import Executor

    feature_dir = Path(feature_dir)
    feature_dir.mkdir(parents=True, exist_ok=True)
    mask_file = None
    if mask is not None:
        mask_file = str(feature_dir / "mask.npy")
        np.save(mask_file, np.asarray(mask))
    files = [str(feature_dir / f"{k:05d}.npz") for k in range(len(image_files))]
    tasks = [(str(image), out, mask_file, settings) for image, out in zip(image_files, files)]
    for outcome in progress((executor or Executor(workers=0)).map(extract_features, tasks, name="features"), total=len(tasks),
                            desc="features", verbose=verbose):
        if outcome.error is not None:
            raise outcome.error
    if pairs not in PAIR_SELECTIONS:
        raise ValueError(f"pairs must be one of {PAIR_SELECTIONS}, not {pairs!r}")
    n = len(files)
    if pairs == "exhaustive":
        feats = FeatureStore(files, cache_size(window))
        candidates = candidate_pairs(n, window)
    else:
        # Retrieval's pairs are not in a window's order, but each image's neighbours are few.
        feats = FeatureStore(files, cache_size(max(window or 0, RETRIEVAL_NEIGHBOURS)))
        retrieved = retrieval_pairs(feats, feature_dir, seed=seed)
        candidates = sorted(set(retrieved) | (set(candidate_pairs(n, window)) if window is not None else set()))
    edges, tried = match_pairs(feats, candidates, threshold=threshold, seed=seed, verbose=verbose, executor=executor, files=files)
    if pairs == "retrieval":
        more = transitive_pairs(edges, tried, n)
        more_edges, more_tried = match_pairs(feats, more, threshold=threshold, seed=seed, verbose=verbose, desc="transitive pairs",
                                             executor=executor, files=files)
        edges = dict(sorted((edges | more_edges).items()))
        tried = dict(sorted((tried | more_tried).items()))
    return ViewGraph([tuple(s) for s in image_sizes], feats, edges, tried, files)


#: Pairs per matching task on a cluster, at most: enough work (~0.1 s a pair) to amortise a
#: task's scheduling and its feature files' reading; fewer when that would leave a worker fewer
#: than ``TASKS_PER_WORKER`` tasks, so that the last ones still spread over the workers.
PAIRS_PER_TASK, TASKS_PER_WORKER = 16, 4


def match_pairs(feats: Sequence[Features], pairs, *, threshold: float = 1.0, seed: int = 0, verbose: bool = True,
                desc: str = "matching + F", executor=None, files=None):
    """``verify_pair`` on each pair (i, j) of ``pairs`` (indices into ``feats``): (edges by
    ``is_edge``, tried: pair -> (matches, F inliers)). On a cluster ``executor`` (with the
    features' ``files``, which its workers must see) in tasks of up to ``PAIRS_PER_TASK`` pairs;
    else on threads here. The results are the same either way."""
    pairs = list(pairs)
    if executor is not None and executor.client is not None and files is not None:
        size = max(1, min(PAIRS_PER_TASK, len(pairs) // (TASKS_PER_WORKER * executor.workers)))
        chunks = [pairs[k:k + size] for k in range(0, len(pairs), size)]
        tasks = [([(files[i], files[j]) for i, j in chunk], threshold, seed) for chunk in chunks]
        found: dict = {}
        for outcome in progress(executor.map(verify_file_pairs, tasks, name="matching"), total=len(tasks), desc=desc,
                                verbose=verbose):
            if outcome.error is not None:
                raise outcome.error
            found.update(zip(chunks[outcome.index], outcome.value))
        return _edges((pair, *found[pair]) for pair in pairs)

    def verify(pair):
        return (pair, *verify_pair(feats[pair[0]], feats[pair[1]], threshold, seed))

    # Threads in this process (the BLAS products and the RANSAC release the GIL), in the pairs'
    # order, so that a store's window of features serves them.
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        return _edges(progress(pool.map(verify, pairs), total=len(pairs), desc=desc, verbose=verbose))


def _edges(verified):
    """(edges, tried) of ``((i, j), matches, F, inliers)`` in the pairs' order."""
    edges, tried = {}, {}
    for (i, j), m, F, inliers in verified:
        tried[(i, j)] = (len(m), 0 if inliers is None else int(inliers.sum()))
        if is_edge(m, inliers):
            edges[(i, j)] = Edge(i, j, F, m, inliers)
    return edges, tried


def verify_file_pairs(task) -> list:
    """One executor task: ([(features file i, features file j), ...], threshold, seed) ->
    ``verify_pair`` of each pair, (matches, F, inliers). Runs on a worker, which reads the files."""
    file_pairs, threshold, seed = task
    loaded: dict[str, Features] = {}

    def feats(path):
        if path not in loaded:
            loaded[path] = load_features(path)
        return loaded[path]

    return [verify_pair(feats(a), feats(b), threshold, seed) for a, b in file_pairs]
