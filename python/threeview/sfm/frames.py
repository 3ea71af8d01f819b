"""The frames of a video between its keyframes, for the mapper: the keyframes alone carry the
view graph's triplets (the three-view decomposition needs their baseline), while COLMAP's
incremental mapping registers every frame, each between-frame matched with its nearest
keyframes (sequential matching needs only overlap), and its bundle adjustment refines all of
them jointly."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

from ..pipeline import detect
from .progress import progress
from .viewgraph import Edge, FeatureSettings, ViewGraph, is_edge, verify_pair

#: Keyframes on each side of a frame (by frame index) that it is matched with.
NEIGHBOUR_KEYFRAMES = 2


def nearest_keyframes(frame: int, keyframe_frames) -> list[int]:
    """The ``NEIGHBOUR_KEYFRAMES`` keyframes on each side of ``frame`` (frame indices), nearest first."""
    before = [k for k in keyframe_frames if k < frame][-NEIGHBOUR_KEYFRAMES:]
    after = [k for k in keyframe_frames if k > frame][:NEIGHBOUR_KEYFRAMES]
    return sorted(before + after, key=lambda k: abs(k - frame))


def add_between_frames(graph: ViewGraph, images, settings: FeatureSettings, *, mask=None, threshold: float = 1.0, seed: int = 0,
                       verbose: bool = True) -> ViewGraph:
    """The view graph of the mapping: ``graph`` (the keyframes) with each frame of
    ``images.between`` appended (image ``graph.n_images + k``), its features matched with its
    nearest keyframes and a robust F per pair, edges by the view graph's rule."""
    n = graph.n_images
    keyframe_at = {f: v for v, f in enumerate(images.frame_indices)}

    def matched(item):
        # OpenCV's SIFT, the matcher and the RANSAC release the GIL: threads.
        f, img = item
        feats = detect(img, n_features=settings.n_features, max_size=settings.max_size, mask=mask, clahe=settings.clahe,
                       contrast_threshold=settings.contrast_threshold)
        return feats, [(keyframe_at[k], *verify_pair(graph.features[keyframe_at[k]], feats, threshold, seed))
                       for k in nearest_keyframes(f, images.frame_indices)]

    features, edges, tried = list(graph.features), dict(graph.edges), dict(graph.tried)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for k, (feats, pairs) in enumerate(progress(pool.map(matched, images.between), total=len(images.between),
                                                    desc="frames between keyframes", verbose=verbose)):
            features.append(feats)
            for v, m, F, inliers in pairs:
                tried[(v, n + k)] = (len(m), 0 if inliers is None else int(inliers.sum()))
                if is_edge(m, inliers):
                    edges[(v, n + k)] = Edge(v, n + k, F, m, inliers)
    sizes = list(graph.image_sizes) + [graph.image_sizes[0]] * len(images.between)
    return ViewGraph(sizes, features, edges, tried)
