"""From three images to a reconstruction, composed of the shared stages: the images read and
checked (``threeview.inputs``), the feature stage (``threeview.features``: SIFT, mutual
ratio-test matching with keypoint indices kept, robust optimal F per pair), the robust
three-view initialiser with the points of all three pairs in one frame (``threeview.initialiser``),
and bundle adjustment (pycolmap, ``threeview.refine``).
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from .cameras import ThreeViewResult, two_view
from .errors import ThreeViewError, TooFewMatchesError
from .features import Features, detect_images, match, pair_fundamental
from .initialiser import chosen_candidate, initialise
from .inputs import as_images, as_masks, check_focal_lengths, check_inlier_support
from .options import ReconstructOptions, reconstruct_call
from .points import PointCloud
from .refine import Refinement, RefineOptions, bundle_adjust
from .views import PAIRS, principal_points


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


def _percent(fraction: float) -> str:
    """A relative standard deviation as a percentage for a note: '0.31', '12', '>1000', 'undetermined'."""
    if not np.isfinite(fraction):
        return "undetermined"
    return f"{100 * fraction:.2g}" if fraction < 10 else ">1000"


def reconstruct(images, options: ReconstructOptions | None = None, *, masks=None, names=None, verbose: bool = False,
                **option_values) -> Reconstruction:
    """Three images (numpy arrays, BGR or grey, uint8 or uint16; or image file paths) -> the
    three-view initialisation (no bundle adjustment: see :func:`refine`). ``options``: a
    :class:`~threeview.options.ReconstructOptions`, whose fields may also be given as keywords
    (``reconstruct(images, max_size=None)``; they replace those of ``options``): the initialiser's
    ``mode``, "robust" or "paper" (see :func:`initialise`); ``focal_prior`` adds candidates
    with known focal lengths (pixels); ``known_focal`` (a calibration, pixels) is used by every
    candidate. ``masks``: one mask for all images or three, arrays or paths of the images' size
    (non-zero = use).

    Every argument is checked before any work (``InvalidInputError`` naming it; see
    ``threeview.options``). Raises ``TooFewMatchesError`` naming the pair when a pair's matches
    do not support a fundamental matrix (the images do not overlap), ``DegenerateConfigurationError``
    when the initialisation's focal lengths lie outside ``inputs.FOCAL_RANGE`` x the image size,
    and the core's typed errors when the cameras cannot be determined."""
    opts = reconstruct_call(options, option_values, names=names, verbose=verbose)
    images, file_names = as_images(images)
    names = names or file_names
    sizes = [(int(im.shape[1]), int(im.shape[0])) for im in images]
    opts.check_images(sizes)
    masks = as_masks(masks, sizes)
    stage = Stages(verbose)
    with stage("features (SIFT)"):
        feats = detect_images(images, masks=masks, n_features=opts.n_features, max_size=opts.max_size, clahe=opts.clahe,
                              contrast_threshold=opts.contrast_threshold)
    pp = principal_points(sizes, opts.principal_point)
    f0 = float(np.mean([max(s) for s in sizes]))
    reports = []
    for i, j in PAIRS:
        with stage(f"matching {i}-{j}"):
            m = match(feats[i], feats[j])
        if len(m) < 8:
            raise TooFewMatchesError(f"pair ({i}, {j}) has {len(m)} matches, at least 8 are needed", pair=(i, j), got=len(m), needed=8)
        a, b = feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]
        with stage(f"fundamental matrix {i}-{j}"):
            F, mask, info = pair_fundamental(feats[i], feats[j], m, opts.threshold, opts.seed)
        check_inlier_support((i, j), len(m), int(info.num_inliers))
        try:
            tv = two_view(F, a[mask], b[mask], principal_points=pp[[i, j]], f0=f0, cameras=(i, j))
            tv_text = f"f{i}={tv.focal_lengths[0]:.1f}, f{j}={tv.focal_lengths[1]:.1f}"
        except ThreeViewError as exc:
            tv_text = f"fails: {exc}"
        reports.append(PairReport((i, j), len(m), int(info.num_inliers), info.mean_sampson_px, F, m[mask], tv_text, all_matches=m))
    colour_images = [np.asarray(im)[:, :, ::-1] if np.asarray(im).ndim == 3 else np.asarray(im) for im in images]
    with stage(f"three-view initialisation ({opts.mode}) and points"):
        cams, cloud, candidates = initialise([r.F for r in reports], [f.keypoints for f in feats], [r.inlier_matches for r in reports],
                                             image_sizes=sizes, principal_points=pp, mode=opts.mode, focal_prior=opts.focal_prior,
                                             known_focal=opts.known_focal, matches=[r.all_matches for r in reports], inlier_px=opts.threshold,
                                             descriptors=[f.descriptors for f in feats],
                                             focal_mode="equal-project" if opts.same_camera else "free", images=colour_images)
    check_focal_lengths(cams.cameras, sizes)
    # The initialiser's one verdict: the cameras' reliable flag and warnings.
    reliable, reasons = bool(cams.reliable), list(cams.warnings)
    notes = []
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
                          unreliable_reasons=reasons)


def refine(rec: Reconstruction, options: RefineOptions = RefineOptions(), *, verbose: bool = False) -> Reconstruction:
    """Bundle-adjust the initialisation (pycolmap); the result is in ``rec.refinement``."""
    stage = Stages(verbose)
    with stage("bundle adjustment"):
        rec.refinement = bundle_adjust(rec.points, rec.keypoints, rec.image_sizes, options, names=rec.names)
    rec.stage_seconds.update(stage.seconds)
    return rec
