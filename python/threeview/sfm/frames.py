"""The frames of a video between its keyframes, for the mapper: the keyframes alone carry the
view graph's triplets (the three-view decomposition needs their baseline), while COLMAP's
incremental mapping registers every frame and its bundle adjustment refines all of them
jointly. Every frame is matched with the frames within the run's window, in frame order, as a
folder given as a sequence is (``candidate_pairs``, COLMAP's sequential matching), and each frame
between keyframes also with its nearest keyframes (the longer baselines of the triplets)."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..features import detect
from ..images import read_image
from .inputs import frame_name
from .progress import progress
from .viewgraph import FeatureSettings, FeatureStore, ViewGraph, cache_size, candidate_pairs, compact, match_pairs, save_features

#: Keyframes on each side of a frame (by frame index) that it is matched with.
NEIGHBOUR_KEYFRAMES = 2


def nearest_keyframes(frame: int, keyframe_frames) -> list[int]:
    """The ``NEIGHBOUR_KEYFRAMES`` keyframes on each side of ``frame`` (frame indices), nearest first."""
    before = [k for k in keyframe_frames if k < frame][-NEIGHBOUR_KEYFRAMES:]
    after = [k for k in keyframe_frames if k > frame][:NEIGHBOUR_KEYFRAMES]
    return sorted(before + after, key=lambda k: abs(k - frame))


def mapping_pairs(keyframe_frames, between_frames, window: int | None) -> list[tuple[int, int]]:
    """The pairs (i < j, indices of the mapping: the keyframes, then ``between_frames`` in
    order) to match: every frame with the next ``window`` frames in frame order (None: every
    pair), and each frame between keyframes with its ``nearest_keyframes``."""
    n = len(keyframe_frames)
    index_of = {f: v for v, f in enumerate(keyframe_frames)} | {f: n + k for k, f in enumerate(between_frames)}
    order = sorted(index_of)
    pairs = {tuple(sorted((index_of[order[a]], index_of[order[b]]))) for a, b in candidate_pairs(len(order), window)}
    pairs |= {(index_of[k], n + b) for b, f in enumerate(between_frames) for k in nearest_keyframes(f, keyframe_frames)}
    return sorted(pairs)


def add_between_frames(graph: ViewGraph, images, settings: FeatureSettings, *, window: int | None, mask=None,
                       threshold: float = 1.0, seed: int = 0, executor=None, verbose: bool = True) -> ViewGraph:
    """The view graph of the mapping: ``graph`` (the keyframes, its features in files) with each
    frame of ``images.between`` appended (image ``graph.n_images + k``, read from
    ``images.folder``, its features written beside the keyframes'), the ``mapping_pairs`` not in
    ``graph`` matched and a robust F per pair (on a cluster ``executor``, as ``match_pairs``),
    edges by the view graph's rule."""
    folder = Path(graph.feature_files[0]).parent
    files = [str(folder / f"{graph.n_images + k:05d}.npz") for k in range(len(images.between))]

    def detected(k):
        # OpenCV's imread and SIFT release the GIL: threads, each reading its own frame (a PNG the
        # run wrote: not decoded strictly).
        frame = read_image(images.folder / frame_name(images.between[k]), strict=False)
        save_features(files[k], compact(detect(frame, n_features=settings.n_features, max_size=settings.max_size, mask=mask,
                                               clahe=settings.clahe, contrast_threshold=settings.contrast_threshold)))

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        list(progress(pool.map(detected, range(len(files))), total=len(files), desc="features of the frames between keyframes",
                      verbose=verbose))
    every = list(graph.feature_files) + files
    features = FeatureStore(every, cache_size(None if window is None else window + 2 * NEIGHBOUR_KEYFRAMES))
    frame_of = list(images.frame_indices) + list(images.between)
    # Matched in frame order, so that the store's window of features serves the pairs in flight;
    # the edges are then kept in the pairs' order, as before the store.
    pairs = sorted((p for p in mapping_pairs(images.frame_indices, images.between, window) if p not in graph.tried),
                   key=lambda p: sorted((frame_of[p[0]], frame_of[p[1]])))
    edges, tried = match_pairs(features, pairs, threshold=threshold, seed=seed, verbose=verbose,
                               desc="matching + F, frames between keyframes", executor=executor, files=every)
    edges, tried = dict(sorted(edges.items())), dict(sorted(tried.items()))
    sizes = list(graph.image_sizes) + [graph.image_sizes[0]] * len(images.between)
    return ViewGraph(sizes, features, {**graph.edges, **edges}, {**graph.tried, **tried}, every)
