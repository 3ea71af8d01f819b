"""Triplets of the view graph and their three-view initialisations.

Every triangle of the view graph (three images, each pair an edge) is a candidate; the
strongest (by the smallest of its three pairs' inlier counts) are kept until every image is in
``per_image`` of them. Each kept triplet goes through the robust three-view initialiser
(``initialise_triplet``, the one call into it) as one executor task (``run_triplet``): the task
carries its three pairs' F's and matches (small) and the paths of its images' features, which the
worker reads itself."""

from __future__ import annotations

import contextlib
import tempfile
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..initialiser import OPTIONS, chosen_candidate, initialise
from ..views import PAIRS
from ..errors import ThreeViewError
from ..fundamental import fundamental_optimal
from .progress import progress
from .viewgraph import ViewGraph, load_features, save_features

#: Triplets kept per image (the strongest that contain it).
PER_IMAGE = 4


@dataclass
class TripletEstimate:
    views: tuple[int, int, int]
    strength: int  # smallest F inlier count of its three pairs
    focal_lengths: tuple[float, float, float] | None = None
    #: Relative standard deviations of the focal lengths (from the matches).
    focal_std: tuple[float, float, float] | None = None
    #: Relative spread of each focal length among the initialiser's candidates that explain the
    #: matches equally well (0 when one candidate stands out).
    ambiguity: tuple[float, float, float] | None = None
    cameras: tuple | None = None  # threeview Camera (cam_from_world, camera views[0] = world)
    reliable: bool = False
    reasons: list[str] = field(default_factory=list)
    error: str | None = None
    #: Smallest angle of the triangle of the camera centres (degrees).
    min_centre_angle_deg: float | None = None
    #: Median triangulation angle of the points each pair sees, pairs (0, 1), (0, 2), (1, 2) (degrees).
    pair_angle_deg: tuple[float, float, float] | None = None


class TripletInit(NamedTuple):
    focal_lengths: tuple[float, float, float]
    focal_std: tuple[float, float, float] | None
    ambiguity: tuple[float, float, float]
    cameras: tuple
    reliable: bool
    reasons: list[str]
    min_centre_angle_deg: float
    pair_angle_deg: tuple[float, float, float]


def median_triangulation_angles(cloud) -> tuple[float, float, float]:
    """Median angle (degrees) between the two rays of each point seen in both views of each pair
    (0, 1), (0, 2), (1, 2); 0 for a pair that sees no point."""
    seen = cloud.views
    out = []
    for a, b in PAIRS:
        x = cloud.xyz[seen[:, a] & seen[:, b]]
        if len(x) == 0:
            out.append(0.0)
            continue
        ra, rb = x - cloud.cameras[a].centre, x - cloud.cameras[b].centre
        cos = np.einsum("ij,ij->i", ra, rb) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
        out.append(float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0))))))
    return tuple(out)


def initialise_triplet(Fs, keypoints, inlier_matches, matches, descriptors, *, image_sizes, principal_points, inlier_px: float = 1.0,
                       focal_mode: str = "free", known_focal=None) -> TripletInit:
    """The robust three-view initialiser on one triplet, pairs ordered (0, 1), (0, 2), (1, 2)
    with ``x_j^T F_ij x_i = 0``: the single adaptor to ``threeview.initialiser``."""
    cams, cloud, candidates = initialise(Fs, keypoints, inlier_matches, image_sizes=image_sizes, principal_points=principal_points,
                                         matches=matches, descriptors=descriptors, inlier_px=inlier_px, focal_mode=focal_mode,
                                         known_focal=known_focal)
    # The initialiser's one verdict is the cameras' reliable flag and warnings.
    reliable, reasons = cams.reliable, list(cams.warnings)
    chosen = chosen_candidate(candidates)
    focal = np.array([c.focal_length for c in cloud.cameras])
    # The initialiser's own ambiguity test (its verdict's "equally good" rule), per camera.
    found = [c for c in candidates if np.isfinite(c.score) and c.focal_lengths is not None]
    ambiguity = np.zeros(3)
    if found:
        best = min(c.score for c in found)
        near = np.array([c.focal_lengths for c in found if c.score <= OPTIONS["equally_good"] * best + 1e-12] + [tuple(focal)])
        ambiguity = np.ptp(near, axis=0) / np.median(near, axis=0)
    focal_std = tuple(float(s) for s in chosen.focal_std) if chosen is not None and chosen.focal_std is not None else None
    return TripletInit(tuple(float(f) for f in focal), focal_std, tuple(float(a) for a in ambiguity), tuple(cloud.cameras),
                       bool(reliable), list(reasons), float(cams.min_centre_angle_deg), median_triangulation_angles(cloud))


def triangles(graph: ViewGraph) -> list[tuple[tuple[int, int, int], int]]:
    """(views, strength) of every triangle of the view graph, strongest first."""
    out = []
    adj = {v: set(graph.neighbours(v)) for v in range(graph.n_images)}
    for i in range(graph.n_images):
        for j, k in combinations(sorted(w for w in adj[i] if w > i), 2):
            if k in adj[j]:
                strength = min(graph.edges.get((a, b), graph.edges.get((b, a))).num_inliers for a, b in ((i, j), (i, k), (j, k)))
                out.append(((i, j, k), strength))
    return sorted(out, key=lambda t: (-t[1], t[0]))


def select_triplets(graph: ViewGraph, per_image: int | None = PER_IMAGE) -> list[tuple[tuple[int, int, int], int]]:
    """The strongest triangles until each image is in ``per_image`` of them (None: all)."""
    every = triangles(graph)
    if per_image is None:
        return every
    count = np.zeros(graph.n_images, int)
    kept = []
    for views, strength in every:
        if min(count[list(views)]) < per_image:
            kept.append((views, strength))
            count[list(views)] += 1
    return kept


@dataclass(frozen=True)
class TripletTask:
    """What one triplet's initialisation needs; pairs ordered (0, 1), (0, 2), (1, 2) of ``views``."""

    views: tuple[int, int, int]
    strength: int
    feature_files: tuple[str, str, str]  # written by ``viewgraph.save_features``
    fundamentals: tuple[np.ndarray, np.ndarray, np.ndarray]
    inlier_matches: tuple[np.ndarray, np.ndarray, np.ndarray]
    matches: tuple[np.ndarray, np.ndarray, np.ndarray]
    image_sizes: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]
    principal_points: np.ndarray  # (3, 2)
    inlier_px: float
    focal_mode: str
    #: Per view, the lens distortion removed from its keypoints first (None: raw pixels).
    lenses: tuple = (None, None, None)
    #: The three focal lengths held (pixels), or None: self-calibrated.
    known_focal: tuple | None = None


def run_triplet(task: TripletTask) -> TripletEstimate:
    """One executor task: the triplet's initialisation (a ``ThreeViewError`` is recorded, not raised)."""
    est = TripletEstimate(task.views, task.strength)
    feats = [load_features(f) for f in task.feature_files]
    keypoints = [f.keypoints if lens is None else lens.undistort(f.keypoints) for f, lens in zip(feats, task.lenses)]
    fundamentals = list(task.fundamentals)
    try:
        for k, (a, b) in enumerate(PAIRS):
            if task.lenses[a] is not None or task.lenses[b] is not None:  # the F of the pinhole points
                m = task.inlier_matches[k]
                fundamentals[k] = fundamental_optimal(keypoints[a][m[:, 0]], keypoints[b][m[:, 1]]).F
        init = initialise_triplet(fundamentals, keypoints, list(task.inlier_matches), list(task.matches),
                                  [f.descriptors for f in feats], image_sizes=list(task.image_sizes),
                                  principal_points=task.principal_points, inlier_px=task.inlier_px, focal_mode=task.focal_mode,
                                  known_focal=task.known_focal)
    except ThreeViewError as exc:
        est.error = f"{type(exc).__name__}: {exc}"
        return est
    est.focal_lengths, est.focal_std, est.ambiguity = init.focal_lengths, init.focal_std, init.ambiguity
    est.cameras, est.reliable, est.reasons = init.cameras, init.reliable, init.reasons
    est.min_centre_angle_deg, est.pair_angle_deg = init.min_centre_angle_deg, init.pair_angle_deg
    return est


@contextlib.contextmanager
def _feature_files(graph: ViewGraph, folder=None):
    """The graph's feature files, or (a graph read from a database) its features written into a
    temporary folder inside ``folder`` (default: the system's) for the duration."""
    if graph.feature_files is not None:
        yield graph.feature_files
        return
    with tempfile.TemporaryDirectory(prefix="threeview-features-", dir=folder) as tmp:
        files = [str(Path(tmp) / f"{v:05d}.npz") for v in range(graph.n_images)]
        for f, feats in zip(files, graph.features):
            save_features(f, feats)
        yield files


def triplet_tasks(graph: ViewGraph, selected, principal_points, feature_files, *, focal_mode: str = "free",
                  inlier_px: float = 1.0, lenses=None, known_focal=None) -> list[TripletTask]:
    """``lenses``: per image, the ``DivisionEstimate`` removed from its keypoints (None: raw);
    ``known_focal``: per image, the focal length held (None: self-calibrated)."""
    pp = np.asarray(principal_points, float)
    lenses = [None] * graph.n_images if lenses is None else lenses
    tasks = []
    for views, strength in selected:
        edges = [graph.edge(views[a], views[b]) for a, b in PAIRS]
        tasks.append(TripletTask(tuple(views), int(strength), tuple(feature_files[v] for v in views), tuple(e[0] for e in edges),
                                 tuple(e[1] for e in edges), tuple(e[2] for e in edges), tuple(graph.image_sizes[v] for v in views),
                                 pp[list(views)], float(inlier_px), focal_mode, tuple(lenses[v] for v in views),
                                 None if known_focal is None else tuple(float(known_focal[v]) for v in views)))
    return tasks


def run_triplets(graph: ViewGraph, selected, principal_points, *, focal_mode: str = "free", inlier_px: float = 1.0,
                 executor=None, feature_folder=None, verbose: bool = True, lenses=None, known_focal=None) -> list[TripletEstimate]:
    """The three-view initialisation of each selected triplet on ``executor`` (default serial;
    a cluster's workers must see the graph's feature files: a graph read from a database has
    none, and its features are written into ``feature_folder`` for the run), in the order of
    ``selected``; ``lenses``: per image, the distortion removed from its keypoints first (None:
    raw pixels), the triplet's F's then refitted on its pairs' inliers; ``known_focal``: per
    image, the focal length held (None: self-calibrated). A failed initialisation, or a triplet whose workers kept dying, is recorded,
    not raised."""
    from ..executor import Executor

    with _feature_files(graph, feature_folder) as files:
        tasks = triplet_tasks(graph, selected, principal_points, files, focal_mode=focal_mode, inlier_px=inlier_px, lenses=lenses,
                              known_focal=known_focal)
        estimates: list = [None] * len(tasks)
        outcomes = (executor or Executor(workers=0)).map(run_triplet, tasks, name="triplet")
        for outcome in progress(outcomes, total=len(tasks), desc="three-view initialisations", verbose=verbose):
            task, value = tasks[outcome.index], outcome.value
            if outcome.error is not None:
                from distributed import KilledWorker

                if not isinstance(outcome.error, KilledWorker):  # a bug: ``run_triplet`` records the triplet's own errors
                    raise outcome.error
                value = TripletEstimate(task.views, task.strength, error=f"KilledWorker: {outcome.error}")
            estimates[outcome.index] = value
    return estimates
