"""``threeview sfm``'s self-calibration on a random world's matches (``threeview.worlds``),
without images and pycolmap: the view graph by the same F and edge rule, the strongest triplets
per image, each through the robust initialiser (no descriptors, so no transfer matching), and
the per-camera verdict. What bench/verdict_random.py measures and the CI seed test checks."""

from __future__ import annotations

import numpy as np

from ..errors import ThreeViewError
from ..fundamental import find_fundamental
from ..views import PAIRS
from .calibration import CameraCalibration, self_calibrate
from .triplets import PER_IMAGE, TripletEstimate, initialise_triplet, select_triplets
from .viewgraph import MIN_INLIERS, Edge, ViewGraph, is_edge


def view_graph(world, threshold: float = 1.0) -> ViewGraph:
    """The view graph ``build_view_graph`` would build from the world's matches."""
    edges, tried = {}, {}
    for (i, j), m in world.matches.items():
        inliers = None
        if len(m) >= max(8, MIN_INLIERS):
            try:
                F, mask, _ = find_fundamental(world.keypoints[i][m[:, 0]], world.keypoints[j][m[:, 1]], threshold, 0.999, 10_000, seed=0)
                inliers = np.asarray(mask, bool)
            except ThreeViewError:
                inliers = None
        tried[(i, j)] = (len(m), 0 if inliers is None else int(inliers.sum()))
        if is_edge(m, inliers):
            edges[(i, j)] = Edge(i, j, F, m, inliers)
    return ViewGraph([tuple(world.image_size)] * world.n_cameras, [], edges, tried)


def self_calibrate_world(world, per_image: int | None = PER_IMAGE):
    """(view graph, selected triplets, their estimates, one ``CameraCalibration`` per camera)."""
    graph = view_graph(world)
    selected = select_triplets(graph, per_image)
    pp = np.tile(world.principal_point, (3, 1))
    estimates = []
    for views, strength in selected:
        est = TripletEstimate(tuple(views), int(strength))
        edges = [graph.edge(views[a], views[b]) for a, b in PAIRS]
        try:
            init = initialise_triplet([e[0] for e in edges], [world.keypoints[v] for v in views], [e[1] for e in edges],
                                      [e[2] for e in edges], None, image_sizes=[world.image_size] * 3, principal_points=pp)
            est.focal_lengths, est.focal_std, est.ambiguity = init.focal_lengths, init.focal_std, init.ambiguity
            est.cameras, est.reliable, est.reasons = init.cameras, init.reliable, init.reasons
            est.min_centre_angle_deg, est.pair_angle_deg = init.min_centre_angle_deg, init.pair_angle_deg
        except ThreeViewError as exc:
            est.error = f"{type(exc).__name__}: {exc}"
        estimates.append(est)
    calibrations: list[CameraCalibration] = self_calibrate(estimates, graph.image_sizes)
    return graph, selected, estimates, calibrations
