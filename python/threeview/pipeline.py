"""From three images to a reconstruction: SIFT features (OpenCV), mutual ratio-test matching
with keypoint indices kept, robust optimal F per pair, the three-view decomposition, the
points of all three pairs in one frame, and bundle adjustment (pycolmap).
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from .cameras import ThreeViewResult, decompose, two_view
from .errors import InvalidInputError, ThreeViewError, TooFewMatchesError
from .fundamental import find_fundamental
from .inputs import as_image, as_images, as_masks, check_focal_lengths, check_inlier_support, check_options
from .matching import mutual_ratio_matches, transfer_matches
from .points import PointCloud, reconstruct_points, refine_on_matches, rescale_from_tracks
from .refine import Refinement, RefineOptions, bundle_adjust

PAIRS = ((0, 1), (0, 2), (1, 2))


@dataclass
class Features:
    keypoints: np.ndarray  # (N, 2) pixels of the full-resolution image
    descriptors: np.ndarray


@dataclass
class PairReport:
    pair: tuple[int, int]
    matches: int
    inliers: int
    mean_sampson_px: float
    F: np.ndarray
    inlier_matches: np.ndarray  # (K, 2) keypoint indices
    two_view: str  # "f_i=..., f_j=..." or the reason two-view self-calibration fails
    all_matches: np.ndarray | None = None  # (M, 2) keypoint indices of every match
    #: Inliers of the three cameras after the joint refinement (None: not refined).
    refined_inlier_matches: np.ndarray | None = None


@dataclass
class Reconstruction:
    image_sizes: list[tuple[int, int]]
    pairs: list[PairReport]
    cameras: ThreeViewResult
    points: PointCloud
    features: list[Features]
    names: list[str] = field(default_factory=lambda: ["image0", "image1", "image2"])
    refinement: Refinement | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    candidates: list = field(default_factory=list)
    #: False when the three-view diagnostics warn or the initialisation came from the focal sweep.
    initial_reliable: bool = True
    #: Why the initialisation is unreliable (empty when ``initial_reliable``).
    unreliable_reasons: list[str] = field(default_factory=list)

    @property
    def keypoints(self) -> list[np.ndarray]:
        return [f.keypoints for f in self.features]


class Stages:
    """Wall time per pipeline stage, with a one-line progress message per stage on stderr."""

    def __init__(self, verbose: bool = True):
        self.seconds: dict[str, float] = {}
        self.verbose = verbose

    @contextmanager
    def __call__(self, name: str):
        if self.verbose:
            print(f"  {name} ...", end="", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            yield
        except BaseException as exc:
            # The stage did not finish: say so, not its time (which would read as done).
            if self.verbose:
                print(" interrupted" if isinstance(exc, KeyboardInterrupt) else " failed", file=sys.stderr, flush=True)
            raise
        dt = time.perf_counter() - start
        self.seconds[name] = self.seconds.get(name, 0.0) + dt
        if self.verbose:
            print(f" {dt:.2f} s", file=sys.stderr, flush=True)


#: SIFT defaults: at most 12,000 features at contrast threshold 0.02 (OpenCV's default is 0.04),
#: about COLMAP's density. Against 8,000 at 0.04 they take castle-P19 from 2.14 % median focal
#: error and 13 failed triplets before BA to 0.73 % and 9 (docs/benchmarks.md); the exact BLAS
#: matcher (``threeview.matching``) keeps their matching to about a second per pair.
N_FEATURES = 12000
CONTRAST_THRESHOLD = 0.02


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
    pts = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
    # Pixel centres at integers: x_full = (x_small + 0.5) / scale - 0.5.
    pts = (pts + 0.5) / scale - 0.5
    return Features(pts, desc if desc is not None else np.zeros((0, 128), np.float32))


def match(a: Features, b: Features, ratio: float = 0.8) -> np.ndarray:
    """Mutual nearest neighbours passing Lowe's ratio test: (K, 2) index pairs (exact, see
    ``threeview.matching``)."""
    return mutual_ratio_matches(a.descriptors, b.descriptors, ratio)


#: Candidate weights of the pair terms (01, 02, 12) tried by the robust initialiser: the paper's
#: equal weights, and each pair left out of the focal lengths and nearly out of the motion (one
#: inconsistent F, typically of a near-fixating pair whose epipoles are ill-determined, pulls
#: all three focal lengths of Eq. 5 and both rotations). The motion keeps a small weight,
#: since without the third pair |t2|/|t1| is undetermined.
DROPPED_MOTION_WEIGHT = 1e-3
CANDIDATE_WEIGHTS = ((1.0, 1.0, 1.0), (0.0, 1.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, 0.0))
#: (free, anchor) camera whose distance the three-view tracks refit for each candidate: the
#: camera the left-out pair would have placed, along the baseline of the pair that is kept.
RESCALED_CAMERA = ((2, 1), (1, 2), (2, 1), (2, 0))
#: Truncation of the candidates' score (pixels): a point counts min(e, tau)^2.
SCORE_TRUNCATION_PX = 4.0
#: Equal focal lengths f0 * 2^(k/4), k = -4..4 (0.5 to 2 f0), tried as known focal lengths when
#: no candidate from the fundamental matrices explains the matches (see ``initialise``).
FOCAL_SWEEP = tuple(2.0 ** (k / 4) for k in range(-4, 5))
#: A best score above this (px^2, i.e. RMS ~1.4 px within the truncation) triggers the sweep.
SWEEP_SCORE = 2.0


#: How many of the best focal-length sets the chained-pose candidates are tried with.
CHAINED_FOCAL_SETS = 3
#: (free, anchor) of each chain: the camera placed by the second pair, along its baseline.
CHAIN_RESCALED = {"01+12": (2, 1), "01+02": (2, 0), "02+12": (1, 2)}


def _chains(Fs, pairs_pts, pp, f0, focal_lengths):
    """The three ways of placing the cameras from two pairs' own relative poses (known focal
    lengths, depth test per pair), each second baseline of unit length: (name, thunk -> cameras)."""
    from .cameras import Camera

    def pose(k):
        i, j = PAIRS[k]
        tv = two_view(Fs[k], *pairs_pts[k], principal_points=pp[[i, j]], f0=f0, cameras=(i, j),
                      focal_lengths=(focal_lengths[i], focal_lengths[j]))
        return tv.R, tv.t

    def cameras(poses):
        return tuple(Camera(float(focal_lengths[v]), pp[v], R, t) for v, (R, t) in enumerate(poses))

    def a():  # camera 1 from pair 01, camera 2 from pair 12
        (R01, t01), (R12, t12) = pose(0), pose(2)
        return cameras([(np.eye(3), np.zeros(3)), (R01, t01), (R12 @ R01, R12 @ t01 + t12)])

    def b():  # both from camera 0
        (R01, t01), (R02, t02) = pose(0), pose(1)
        return cameras([(np.eye(3), np.zeros(3)), (R01, t01), (R02, t02)])

    def c():  # camera 2 from pair 02, camera 1 from pair 12
        (R02, t02), (R12, t12) = pose(1), pose(2)
        return cameras([(np.eye(3), np.zeros(3)), (R12.T @ R02, R12.T @ (t02 - t12)), (R02, t02)])

    return (("01+12", a), ("01+02", b), ("02+12", c))


#: Candidates scoring within this factor of the best explain the matches "as well" (the score is
#: a mean squared error over thousands of points: 1.5 is far beyond its sampling noise).
EQUALLY_GOOD = 1.5
#: Relative spread of the focal lengths among equally good candidates above which the focal
#: lengths count as undetermined by the data.
FOCAL_AMBIGUITY = 0.05
#: How many of the best candidates (distinct focal lengths) are refined on the matches.
REFINED_CANDIDATES = 3
#: Equal focal lengths (x f0) from which the joint refinement is restarted, with the motion of
#: the best refined candidate: one shared focal length first, then three. On castle-P19 the
#: candidates' focal lengths can all lie in a wrong basin of the refinement's cost (castle
#: 6-8-10: 61 % off) that one of these starts leaves (docs/benchmarks.md).
FOCAL_STARTS = (0.7, 0.85, 1.0, 1.2, 1.4)
#: With ``focal_prior``, the joint refinements also carry a Gaussian prior on the log focal
#: lengths of this standard deviation (a factor 1.65): it holds focal lengths that the views do
#: not determine (endoscopy) near the prior and barely moves determined ones.
FOCAL_PRIOR_LOG_SIGMA = 0.5


def _rows_in(rows: np.ndarray, subset: np.ndarray) -> np.ndarray:
    """Which rows of an (M, 2) index array also occur in ``subset``."""
    key = lambda a: a[:, 0].astype(np.int64) * (1 << 32) + a[:, 1].astype(np.int64)  # noqa: E731
    return np.isin(key(rows), key(subset))


#: Best score (px^2) above which the initialisation does not explain the matches (RMS ~1 px).
RELIABLE_SCORE = 1.0
#: Three-view tracks below this many leave the joint refinement with little three-view evidence.
MIN_TRACKS = 50
#: A three-view track "disagrees" when its reprojection error exceeds TRACK_OUTLIER_PX; above
#: TRACK_DISAGREEMENT of them, the three views are not consistent with one set of cameras (on
#: the Strecha triplets that are right, at most 1.2 % on fountain-P11 and Herz-Jesus-P8, 5.1 %
#: on castle-P19; docs/reliability.md).
TRACK_OUTLIER_PX = 2.0
TRACK_DISAGREEMENT = 0.06
#: Relative standard deviation of a focal length (from the matches) above which it is not determined.
FOCAL_STD = 0.05
#: A pair whose RANSAC inliers the jointly refined cameras keep less than this fraction of
#: disagrees with the other two (on the Strecha triplets that are right: at least 0.87).
PAIR_KEPT = 0.85


def initialisation_reliability(cams: ThreeViewResult, candidates, cloud: PointCloud | None = None,
                               inlier_matches=None) -> tuple[bool, list[str]]:
    """Whether the robust initialiser's result can be trusted, and why not: the three-view
    diagnostics (``cams.warnings``), the best of a focal sweep, a best score above
    ``RELIABLE_SCORE``, candidates with focal lengths more than ``FOCAL_AMBIGUITY`` apart
    explaining the matches equally well, focal lengths the matches do not determine
    (``FOCAL_STD``), and, given the returned ``cloud``, fewer than ``MIN_TRACKS`` three-view
    tracks or more than ``TRACK_DISAGREEMENT`` of them reprojecting beyond ``TRACK_OUTLIER_PX``,
    and, given each pair's RANSAC ``inlier_matches``, a pair of which the jointly refined
    cameras keep less than ``PAIR_KEPT``."""
    reasons = list(cams.warnings)
    if cloud is not None:
        three = (cloud.keypoint_ids >= 0).all(axis=1)
        if three.sum() < MIN_TRACKS:
            reasons.append(f"only {int(three.sum())} points are seen in all three images: the three views barely constrain each other")
        elif (bad := float(np.mean(~cloud.converged[three] | (cloud.error_px[three] > TRACK_OUTLIER_PX)))) > TRACK_DISAGREEMENT:
            reasons.append(f"{bad:.0%} of the points seen in all three images reproject more than {TRACK_OUTLIER_PX:g} px away: "
                           "the three views do not agree on one set of cameras")
    found = [c for c in candidates if np.isfinite(c.score)]
    chosen = chosen_candidate(candidates)
    if found and chosen is not None:
        best = min(found, key=lambda c: c.score)
        if chosen.label.startswith("focal sweep"):
            reasons.append("the focal lengths come from a sweep, not from the fundamental matrices")
        if chosen.inlier_matches is not None and inlier_matches is not None:
            for (i, j), before, after in zip(PAIRS, inlier_matches, chosen.inlier_matches):
                kept = float(np.mean(_rows_in(before, after))) if len(before) else 1.0
                if kept < PAIR_KEPT:
                    reasons.append(f"the refined cameras keep only {kept:.0%} of pair {i}-{j}'s own inliers: "
                                   "its fundamental matrix disagrees with the other two")
        if chosen.focal_std is not None and not max(chosen.focal_std) <= FOCAL_STD:
            reasons.append(f"the matches determine the focal lengths only to +-{max(chosen.focal_std):.0%}")
        if chosen.score > RELIABLE_SCORE:
            reasons.append(f"the initialisation leaves a truncated RMS reprojection error of {np.sqrt(chosen.score):.2f} px")
        near = np.array([c.focal_lengths for c in found if c.score <= EQUALLY_GOOD * best.score + 1e-12 or c is chosen])
        spread = float(np.max(np.ptp(near, axis=0) / np.median(near, axis=0)))
        if spread > FOCAL_AMBIGUITY:
            reasons.append(f"candidates whose focal lengths differ by {spread:.0%} explain the matches equally well "
                           "(the focal lengths are not determined by these views)")
    return not reasons, reasons


def candidate_score(cloud: PointCloud) -> float:
    """Mean over points of min(e, tau)^2, where e is the reprojection error after optimal
    correction; a point that did not converge, or lies behind a camera that sees it (the
    twisted-pair ambiguity reprojects equally well), counts tau^2."""
    if len(cloud) == 0:
        return float("inf")
    ok = cloud.converged.copy()
    views = cloud.views
    for v, cam in enumerate(cloud.cameras):
        depth = cloud.xyz @ cam.R[2] + cam.t[2]
        ok &= ~views[:, v] | (depth > 0)
    err = np.where(ok, np.minimum(cloud.error_px, SCORE_TRUNCATION_PX), SCORE_TRUNCATION_PX)
    return float(np.mean(err**2))


@dataclass(frozen=True)
class Candidate:
    label: str
    score: float  # mean truncated squared error per point (px^2), inf when the candidate failed
    focal_lengths: tuple[float, ...] | None
    failure: str | None = None
    #: For a candidate refined on the matches: its inliers per pair (keypoint index pairs).
    inlier_matches: tuple | None = None
    #: For a candidate refined on the matches: relative standard deviations of its focal lengths.
    focal_std: tuple | None = None
    #: For a candidate refined on the matches: the refinement's robust cost over every match and
    #: three-view track (``EpipolarFit.cost``), by which the refined candidates compete (the
    #: final "with transfer tracks" refinement has more matches and tracks: its cost is of
    #: another objective).
    cost: float | None = None
    #: The candidate the initialiser returned.
    chosen: bool = False


def chosen_candidate(candidates) -> Candidate | None:
    """The candidate ``initialise`` returned (None for the paper's method)."""
    return next((c for c in candidates if c.chosen), None)


def initialise(Fs, keypoints, inlier_matches, *, image_sizes, principal_points, focal_mode="free", mode="robust", images=None,
               focal_prior=None, known_focal=None, matches=None, refine_matches: bool = True, inlier_px: float = 1.0,
               descriptors=None):
    """Cameras and points from the three F's and the pairs' inlier matches.

    ``mode="paper"``: the paper's method (Eq. 5 with equal weights, sign Rules 1-2).
    ``mode="robust"``: every candidate of ``CANDIDATE_WEIGHTS`` (cheirality signs), as it is
    and with one camera's distance refitted on the three-view tracks (``RESCALED_CAMERA``),
    each scored by the mean truncated squared reprojection error of all points after optimal
    correction and triangulation (an unconverged point counts tau^2); the lowest wins.
    ``focal_prior`` (pixels, one or three values) adds the candidates with those focal lengths
    (only the motion from the F's), which also work when the focal lengths are imaginary, and a
    weak prior (``FOCAL_PRIOR_LOG_SIGMA``) in the joint refinements.
    ``known_focal`` (a calibration) makes every candidate use those focal lengths.
    When no candidate scores below ``SWEEP_SCORE``, equal focal lengths over ``FOCAL_SWEEP``
    are tried as well (an initialisation for bundle adjustment, not a self-calibration). With
    the focal lengths of the best ``CHAINED_FOCAL_SETS`` candidates, the cameras are also
    placed by chaining two pairs' own relative poses (``_chains``), the third camera's distance
    from the tracks: the three-view motion is then not pulled by the third F.
    With ``refine_matches``, the ``REFINED_CANDIDATES`` best candidates are then refined jointly
    on the matches of the three pairs (``refine_on_matches``: focal lengths and poses fitted to
    the Sampson errors of the F's they generate, starting from each pair's F inliers, then the
    inliers reselected at ``inlier_px`` from ``matches``, every match of each pair, default the
    inliers), and restarted from the focal lengths ``FOCAL_STARTS`` x f0 with the motion of the
    best of them. The refinements share one objective (the same matches and tracks), so the
    one of lowest cost (``Candidate.cost``) wins; its points come from its reselected inliers.
    Given the keypoints' ``descriptors``, the winner's pair matches are then completed into
    three-view tracks by transfer matching (``matching.transfer_matches``) and it is refined
    once more with them (``Candidate`` label "..., with transfer tracks").
    Returns (ThreeViewResult, PointCloud, [Candidate])."""
    kp = keypoints
    pairs_pts = [(kp[i][m[:, 0]], kp[j][m[:, 1]]) for m, (i, j) in zip(inlier_matches, PAIRS)]
    common = dict(image_size=image_sizes, principal_points=principal_points, focal_mode=focal_mode)
    if mode == "paper":
        cams = decompose(*Fs, *pairs_pts, sign_rule="paper", focal_lengths=known_focal, **common)
        return cams, reconstruct_points(cams, kp, inlier_matches, images=images), []
    if mode != "robust":
        raise InvalidInputError(f"invalid mode: {mode!r}, expected 'robust' or 'paper'", "mode")
    best, candidates, first_error = None, [], None
    tried = []  # (score, label, cams, cloud) of every candidate that gave a result

    def consider(label, cams, cloud):
        nonlocal best
        score = candidate_score(cloud)
        candidates.append(Candidate(label, score, tuple(float(c.focal_length) for c in cloud.cameras)))
        tried.append((score, label, cams, cloud))
        if best is None or score < best[0]:
            best = (score, cams, cloud, None)

    def run(label, weights, free, anchor, prior):
        nonlocal first_error
        try:
            motion_weights = tuple(w if w > 0 else DROPPED_MOTION_WEIGHT for w in weights)
            cams = decompose(*Fs, *pairs_pts, pair_weights=weights, motion_pair_weights=motion_weights, focal_lengths=prior, **common)
            cloud = reconstruct_points(cams, kp, inlier_matches, images=images)
        except ThreeViewError as exc:
            first_error = first_error or exc
            candidates.append(Candidate(label, float("inf"), None, str(exc)))
            return
        consider(label, cams, cloud)
        # The same cameras with the free camera's distance refitted on the three-view tracks.
        seen = np.flatnonzero((cloud.keypoint_ids >= 0).all(axis=1) & cloud.converged)
        tracks = np.stack([kp[v][cloud.keypoint_ids[seen, v]] for v in range(3)], axis=1)
        try:
            rescaled, _ = rescale_from_tracks(cloud.cameras, tracks, free=free, anchor=anchor, inlier_px=SCORE_TRUNCATION_PX)
            cams2 = cams._replace(cameras=rescaled)
            consider(f"{label}, scale from tracks", cams2, reconstruct_points(cams2, kp, inlier_matches, images=images))
        except ThreeViewError as exc:
            candidates.append(Candidate(f"{label}, scale from tracks", float("inf"), None, str(exc)))

    for weights, (free, anchor) in zip(CANDIDATE_WEIGHTS, RESCALED_CAMERA):
        label = "all pairs" if min(weights) > 0 else f"without pair {''.join(map(str, PAIRS[weights.index(0.0)]))}"
        # With known focal lengths the weights act on the motion only.
        run(label + (", known focal lengths" if known_focal is not None else ""), weights, free, anchor, known_focal)
    if focal_prior is not None and known_focal is None:
        run("focal prior", CANDIDATE_WEIGHTS[0], *RESCALED_CAMERA[0], focal_prior)
    f0 = float(np.mean([max(s) for s in image_sizes])) if np.ndim(image_sizes) == 2 else float(max(image_sizes))
    sweep = known_focal is None and (best is None or best[0] > SWEEP_SCORE)
    if sweep:
        # The F's do not give focal lengths that explain the matches (mutually inconsistent F's,
        # imaginary focal lengths): try equal focal lengths over a grid; only the motion comes
        # from the F's. Bundle adjustment then frees the three focal lengths.
        for k in FOCAL_SWEEP:
            run(f"focal sweep f={k * f0:.0f}", CANDIDATE_WEIGHTS[0], *RESCALED_CAMERA[0], k * f0)
    if best is not None:
        # The three-view motion (Eqs. 13-20) can itself be pulled by an inconsistent F: chain
        # two pairs' own poses instead, the third camera's distance from the tracks.
        found = sorted((c for c in candidates if np.isfinite(c.score)), key=lambda c: c.score)
        focal_sets = list(dict.fromkeys(c.focal_lengths for c in found))[:CHAINED_FOCAL_SETS]
        pp = np.broadcast_to(np.asarray(principal_points, dtype=np.float64), (3, 2))
        for fl in focal_sets:
            for chain, cameras_of in _chains(Fs, pairs_pts, pp, f0, fl):
                label = f"chained {chain}, f=({', '.join(f'{f:.0f}' for f in fl)})"
                try:
                    cams0 = cameras_of()
                    cloud = reconstruct_points(cams0, kp, inlier_matches, images=images)
                    free, anchor = CHAIN_RESCALED[chain]
                    seen = np.flatnonzero((cloud.keypoint_ids >= 0).all(axis=1) & cloud.converged)
                    tracks = np.stack([kp[v][cloud.keypoint_ids[seen, v]] for v in range(3)], axis=1)
                    rescaled, _ = rescale_from_tracks(cloud.cameras, tracks, free=free, anchor=anchor, inlier_px=SCORE_TRUNCATION_PX)
                    template = best[1]
                    cams2 = template._replace(cameras=rescaled)
                    consider(label, cams2, reconstruct_points(cams2, kp, inlier_matches, images=images))
                except ThreeViewError as exc:
                    candidates.append(Candidate(label, float("inf"), None, str(exc)))
    chosen_at, refined_inliers = None, None
    if best is None:
        raise first_error
    score, cams, cloud, _ = best
    if refine_matches:
        # The refinement is the fit the candidates only start: the best refined one wins (an
        # unrefined candidate uses each pair's own F and so fits that pair's inliers more
        # closely, but its F's disagree).
        focal_fit = "held" if known_focal is not None else ("free" if focal_mode == "free" else "shared")
        prior = None if focal_prior is None or known_focal is not None else focal_prior
        refined = _refine_best(tried, candidates, kp, inlier_matches, inlier_matches if matches is None else matches, focal_fit,
                               inlier_px, images, f0, prior)
        if refined is not None:
            chosen_at, cams, refined_inliers = refined
            if descriptors is not None:
                polished = _refine_with_transfer(candidates, chosen_at, cams, kp, descriptors, inlier_matches,
                                                 inlier_matches if matches is None else matches, refined_inliers, inlier_px,
                                                 images, focal_fit, prior)
                if polished is not None:
                    chosen_at, cams, refined_inliers = polished
            cloud = reconstruct_points(cams, kp, refined_inliers, images=images)
    if chosen_at is None:
        chosen_at = next(k for k, c in enumerate(candidates) if c.score == score and np.isfinite(c.score))
    candidates[chosen_at] = replace(candidates[chosen_at], chosen=True)
    return cams, cloud, candidates


def _refine_best(tried, candidates, kp, inlier_matches, matches, focal, inlier_px, images, f0, prior):
    """Refine the best ``REFINED_CANDIDATES`` candidates (distinct focal lengths) on the
    matches, then restart from the focal lengths ``FOCAL_STARTS`` x ``f0`` with the motion of
    the lowest-cost refinement (not with held focal lengths). Each refinement is recorded in
    ``candidates`` with its score (on the F inliers, like every candidate) and its cost.
    Returns (index in ``candidates``, cameras, reselected inlier matches) of the lowest cost, or
    None when every refinement failed."""
    pts = [(kp[i][m[:, 0]], kp[j][m[:, 1]]) for m, (i, j) in zip(matches, PAIRS)]
    initial = [_rows_in(m, im) for m, im in zip(matches, inlier_matches)]
    seen, picked = set(), []
    for score, label, cams, cloud in sorted((t for t in tried if np.isfinite(t[0])), key=lambda t: t[0]):
        key = tuple(round(c.focal_length, 3) for c in cams.cameras)
        if key not in seen:
            seen.add(key)
            picked.append((label, cams, cloud))
        if len(picked) == REFINED_CANDIDATES:
            break
    # The three-view tracks of the F inliers: the same for every candidate, so that the costs
    # of all refinements are of one objective.
    ids = picked[0][2].keypoint_ids
    ids = ids[(ids >= 0).all(axis=1)]
    tracks = np.stack([kp[v][ids[:, v]] for v in range(3)], axis=1)
    best = None  # (cost, index in candidates, cameras, reselected inlier matches, fit)

    def fit_from(start, focal_fit, start_inliers):
        try:
            return refine_on_matches(start, pts, initial_inliers=start_inliers, tracks=tracks, focal=focal_fit, inlier_px=inlier_px,
                                     focal_prior=prior, focal_prior_log_sigma=FOCAL_PRIOR_LOG_SIGMA)
        except ThreeViewError as exc:
            return exc

    def shared_then_free(start):
        shared = fit_from(start, "shared", initial)
        if isinstance(shared, ThreeViewError) or focal == "shared":
            return shared
        return fit_from(shared.cameras, "free", list(shared.inliers))

    def record(name, template, fit):
        nonlocal best
        if isinstance(fit, ThreeViewError):
            candidates.append(Candidate(name, float("inf"), None, str(fit)))
            return
        refined = template._replace(cameras=fit.cameras)
        try:
            score = candidate_score(reconstruct_points(refined, kp, inlier_matches, images=images))
        except ThreeViewError as exc:
            candidates.append(Candidate(name, float("inf"), None, str(exc)))
            return
        reselected = tuple(m[f] for m, f in zip(matches, fit.inliers))
        candidates.append(Candidate(name, score, tuple(float(c.focal_length) for c in fit.cameras), inlier_matches=reselected,
                                    focal_std=fit.focal_std, cost=fit.cost))
        if np.isfinite(fit.cost) and (best is None or fit.cost < best[0]):
            best = (fit.cost, len(candidates) - 1, refined, reselected, fit)

    # The refinements are independent and release the GIL: one thread per core; they are
    # recorded in a fixed order, so the result does not depend on the scheduling.
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        fits = pool.map(lambda p: fit_from(p[1].cameras, focal, initial), picked)
        for (label, cams, _), fit in zip(picked, fits):
            record(f"{label}, refined on matches", cams, fit)
        if best is not None and focal != "held":
            template, motion = best[2], best[4]
            starts = [tuple(c._replace(focal_length=k * f0) for c in motion.cameras) for k in FOCAL_STARTS]
            for k, fit in zip(FOCAL_STARTS, pool.map(shared_then_free, starts)):
                record(f"focal start {k * f0:.0f}, refined on matches", template, fit)
    return None if best is None else best[1:4]


def _refine_with_transfer(candidates, chosen_at, cams, kp, descriptors, inlier_matches, matches, refined_inliers, inlier_px, images,
                          focal_fit, prior):
    """The chosen refinement, refined once more on its inliers completed by transfer matching
    (more three-view tracks, which fix what pairwise matches leave weak). Recorded in
    ``candidates``; returns (index, cameras, inlier matches), or None when nothing was added or
    the refinement failed."""
    # Added matches that the matcher also found (the refinement rejected them) are not repeated.
    added = [a[~_rows_in(a, m)] for a, m in zip(transfer_matches(cams.cameras, kp, descriptors, refined_inliers, inlier_px=inlier_px), matches)]
    if not sum(map(len, added)):
        return None
    name = f"{candidates[chosen_at].label}, with transfer tracks"
    every = [np.vstack([m, a]) for m, a in zip(matches, added)]
    completed = [np.vstack([m, a]) for m, a in zip(refined_inliers, added)]
    pts = [(kp[i][m[:, 0]], kp[j][m[:, 1]]) for m, (i, j) in zip(every, PAIRS)]
    try:
        ids = reconstruct_points(cams, kp, completed).keypoint_ids
        ids = ids[(ids >= 0).all(axis=1)]
        tracks = np.stack([kp[v][ids[:, v]] for v in range(3)], axis=1)
        fit = refine_on_matches(cams.cameras, pts, initial_inliers=[_rows_in(m, c) for m, c in zip(every, completed)], tracks=tracks,
                                focal=focal_fit, inlier_px=inlier_px, focal_prior=prior, focal_prior_log_sigma=FOCAL_PRIOR_LOG_SIGMA)
        refined = cams._replace(cameras=fit.cameras)
        score = candidate_score(reconstruct_points(refined, kp, inlier_matches, images=images))
    except ThreeViewError as exc:
        candidates.append(Candidate(name, float("inf"), None, str(exc)))
        return None
    reselected = tuple(m[f] for m, f in zip(every, fit.inliers))
    candidates.append(Candidate(name, score, tuple(float(c.focal_length) for c in fit.cameras), inlier_matches=reselected,
                                focal_std=fit.focal_std, cost=fit.cost))
    return len(candidates) - 1, refined, reselected


def _percent(fraction: float) -> str:
    """A relative standard deviation as a percentage for a note: '0.31', '12', '>1000', 'undetermined'."""
    if not np.isfinite(fraction):
        return "undetermined"
    return f"{100 * fraction:.2g}" if fraction < 10 else ">1000"


def reconstruct(
    images,
    *,
    principal_point=None,
    same_camera: bool = False,
    threshold: float = 1.0,
    n_features: int = N_FEATURES,
    contrast_threshold: float | None = None,
    max_size: int | None = 1536,
    masks=None,
    clahe: bool = False,
    seed: int = 0,
    names=None,
    mode: str = "robust",
    focal_prior=None,
    known_focal=None,
    verbose: bool = False,
) -> Reconstruction:
    """Three images (numpy arrays, BGR or grey, uint8 or uint16; or image file paths) -> the
    three-view initialisation (no bundle adjustment: see :func:`refine`). ``masks``: one mask for
    all images or three, arrays or paths of the images' size (non-zero = use). ``mode``: the
    initialiser, "robust" or "paper" (see :func:`initialise`); ``focal_prior`` adds candidates
    with known focal lengths (pixels); ``known_focal`` (a calibration, pixels) is used by every
    candidate.

    Every argument is checked before any work (``InvalidInputError`` naming it; see
    ``threeview.inputs``). Raises ``TooFewMatchesError`` naming the pair when a pair's matches
    do not support a fundamental matrix (the images do not overlap), ``DegenerateConfigurationError``
    when the initialisation's focal lengths lie outside ``inputs.FOCAL_RANGE`` x the image size,
    and the core's typed errors when the cameras cannot be determined."""
    check_options(principal_point=principal_point, same_camera=same_camera, threshold=threshold, n_features=n_features,
                  contrast_threshold=contrast_threshold, max_size=max_size, seed=seed, names=names, mode=mode,
                  focal_prior=focal_prior, known_focal=known_focal, clahe=clahe, verbose=verbose)
    images, file_names = as_images(images)
    names = names or file_names
    sizes = [(int(im.shape[1]), int(im.shape[0])) for im in images]
    check_options(principal_point=principal_point, same_camera=same_camera, focal_prior=focal_prior, known_focal=known_focal,
                  sizes=sizes)
    masks = as_masks(masks, sizes)
    stage = Stages(verbose)
    with stage("features (SIFT)"):
        feats = [detect(im, n_features=n_features, max_size=max_size, mask=None if masks is None else masks[k], clahe=clahe,
                        contrast_threshold=contrast_threshold)
                 for k, im in enumerate(images)]
    pp = np.array([[(w - 1) / 2.0, (h - 1) / 2.0] for w, h in sizes]) if principal_point is None else np.tile(np.asarray(principal_point, float), (3, 1))
    f0 = float(np.mean([max(s) for s in sizes]))
    reports = []
    for i, j in PAIRS:
        with stage(f"matching {i}-{j}"):
            m = match(feats[i], feats[j])
        if len(m) < 8:
            raise TooFewMatchesError(f"pair ({i}, {j}) has {len(m)} matches, at least 8 are needed", pair=(i, j), got=len(m), needed=8)
        a, b = feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]
        with stage(f"fundamental matrix {i}-{j}"):
            F, mask, info = find_fundamental(a, b, threshold, 0.999, 10_000, seed=seed)
        check_inlier_support((i, j), len(m), int(info.num_inliers))
        try:
            tv = two_view(F, a[mask], b[mask], principal_points=pp[[i, j]], f0=f0, cameras=(i, j))
            tv_text = f"f{i}={tv.focal_lengths[0]:.1f}, f{j}={tv.focal_lengths[1]:.1f}"
        except ThreeViewError as exc:
            tv_text = f"fails: {exc}"
        reports.append(PairReport((i, j), len(m), int(info.num_inliers), info.mean_sampson_px, F, m[mask], tv_text, all_matches=m))
    colour_images = [np.asarray(im)[:, :, ::-1] if np.asarray(im).ndim == 3 else np.asarray(im) for im in images]
    with stage(f"three-view initialisation ({mode}) and points"):
        cams, cloud, candidates = initialise([r.F for r in reports], [f.keypoints for f in feats], [r.inlier_matches for r in reports],
                                             image_sizes=sizes, principal_points=pp, mode=mode, focal_prior=focal_prior,
                                             known_focal=known_focal, matches=[r.all_matches for r in reports], inlier_px=threshold,
                                             descriptors=[f.descriptors for f in feats],
                                             focal_mode="equal-project" if same_camera else "free", images=colour_images)
    check_focal_lengths(cams.cameras, sizes)
    notes = []
    reliable, reasons = (initialisation_reliability(cams, candidates, cloud, [r.inlier_matches for r in reports]) if candidates
                         else (bool(cams.reliable), []))
    notes += [r for r in reasons if r not in cams.warnings]
    if candidates:
        chosen = chosen_candidate(candidates)
        notes.append("initialisation candidates (mean truncated squared reprojection error, px^2): " + "; ".join(
            f"{c.label}: {c.score:.3g}" + (f" f=({', '.join(f'{f:.0f}' for f in c.focal_lengths)})" if c.focal_lengths else f" failed ({c.failure})")
            for c in candidates) + f"; chosen: {chosen.label}")
        if chosen.inlier_matches is not None:
            for r, im in zip(reports, chosen.inlier_matches):
                r.refined_inlier_matches = im
            notes.append("cameras refined jointly on the matches of the three pairs and the three-view tracks; inliers before -> after: "
                         + ", ".join(f"{r.pair[0]}{r.pair[1]} {r.inliers} -> {len(r.refined_inlier_matches)}" for r in reports)
                         + "; focal lengths determined by the matches to +-"
                         + "/".join(_percent(v) for v in chosen.focal_std) + " % (one standard deviation)")
        if chosen.label.startswith("focal sweep"):
            notes.append("no focal lengths from the fundamental matrices explained the matches: the initialisation is the best "
                         "of a sweep over equal focal lengths; only bundle adjustment determines the focal lengths")
        if chosen.label.startswith("focal prior"):
            notes.append("the focal prior was used: it explains the matches better than the focal lengths from the F's")
    return Reconstruction(sizes, reports, cams, cloud, feats, list(names) if names else ["image0", "image1", "image2"],
                          stage_seconds=stage.seconds, notes=notes, candidates=candidates, initial_reliable=reliable,
                          unreliable_reasons=list(reasons) or ([] if reliable else list(cams.warnings)))


def refine(rec: Reconstruction, options: RefineOptions = RefineOptions(), *, verbose: bool = False) -> Reconstruction:
    """Bundle-adjust the initialisation (pycolmap); the result is in ``rec.refinement``."""
    stage = Stages(verbose)
    with stage("bundle adjustment"):
        rec.refinement = bundle_adjust(rec.points, rec.keypoints, rec.image_sizes, options, names=rec.names)
    rec.stage_seconds.update(stage.seconds)
    return rec


# Moved to ``threeview.report``; kept importable from here for existing callers.
from .report import to_json, write_outputs  # noqa: E402,F401
