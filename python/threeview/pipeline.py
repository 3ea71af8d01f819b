"""From three images to a reconstruction, composed of the shared stages: the images read and
checked (``threeview.inputs``), the feature stage (``threeview.features``: SIFT, mutual
ratio-test matching with keypoint indices kept), the lens's radial distortion self-calibrated
from the three pairs' matches (``threeview.lens``, removed from the keypoints where the camera
model has a radial term), a robust optimal F per pair, the robust three-view initialiser with
the points of all three pairs in one frame (``threeview.initialiser``), and bundle adjustment
of the camera model (pycolmap, ``threeview.refine``).
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from .cameras import ThreeViewResult, two_view
from .errors import ThreeViewError, TooFewMatchesError
from .features import Features, detect_images, match, pair_fundamental
from .initialiser import chosen_candidate, initialise
from .inputs import as_images, as_masks, check_focal_lengths, check_inlier_support
from .lens import THREE_VIEW_CAMERA_MODEL, LensCalibration, confirms, estimate_lens, judge_lens
from .options import ReconstructOptions, reconstruct_call
from .points import PointCloud, sample_colors
from .refine import Refinement, RefineOptions, bundle_adjust
from .views import PAIRS, principal_points


@dataclass
class PairReport:
    pair: tuple[int, int]
    matches: int
    inliers: int
    mean_sampson_px: float
    F: np.ndarray  # of the keypoints the initialiser saw (``Reconstruction.initial_keypoints``)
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
    #: COLMAP's camera model of the three cameras (``lens.CAMERA_MODELS``), bundle-adjusted.
    camera_model: str = THREE_VIEW_CAMERA_MODEL
    #: The three images' lens (``lens.judge_lens``): its estimate, whether it was removed from
    #: the keypoints before the initialiser, and what it means for the focal lengths.
    lens: LensCalibration | None = None

    @property
    def keypoints(self) -> list[np.ndarray]:
        """The raw keypoints (pixels of the images), which bundle adjustment fits with the lens."""
        return [f.keypoints for f in self.features]

    @property
    def initial_keypoints(self) -> list[np.ndarray]:
        """The keypoints the F's, the initialiser and ``points`` are of: undistorted by the lens's
        estimate where it was removed, else the raw ones."""
        if self.lens is None or not self.lens.applied:
            return self.keypoints
        return [self.lens.estimate.undistort(k) for k in self.keypoints]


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


def lens_of_three(matched, sizes, principal_points, options: ReconstructOptions) -> LensCalibration:
    """The lens of three images from their pairs' matches ``[(points_i, points_j), ...]`` (raw
    pixels, outliers allowed), judged for ``options.camera_model``: one estimate needs one lens,
    which three images share when they are one camera (``same_camera``) or of one size. A
    visible distortion must show in each pair alone too (``lens.confirms``): three pairs are
    few for one."""
    if not options.same_camera and len(set(sizes)) != 1:
        return judge_lens(range(3), None, f"the images differ in size {list(sizes)}: they need not share one lens", options.camera_model)

    def estimate(pairs):
        return estimate_lens(pairs, sizes[0], principal_points[0])

    try:
        est = estimate(matched)
    except ThreeViewError as exc:
        return judge_lens(range(3), None, str(exc), options.camera_model)
    alone = []
    for pair in matched if est.visible else ():
        try:
            alone.append(estimate([pair]).lambda_)
        except ThreeViewError:
            alone.append(float("nan"))
    return judge_lens(range(3), est, None, options.camera_model, confirms(est, alone))


def reconstruct(images, options: ReconstructOptions | None = None, *, masks=None, names=None, verbose: bool = False,
                **option_values) -> Reconstruction:
    """Three images (numpy arrays, BGR or grey, uint8 or uint16; or image file paths) -> the
    three-view initialisation (no bundle adjustment: see :func:`refine`). ``options``: a
    :class:`~threeview.options.ReconstructOptions`, whose fields may also be given as keywords
    (``reconstruct(images, max_size=None)``; they replace those of ``options``): the initialiser's
    ``mode``, "robust" or "paper" (see :func:`initialise`); ``focal_prior`` adds candidates
    with known focal lengths (pixels); ``known_focal`` (a calibration, pixels) is used by every
    candidate; ``camera_model``: COLMAP's model of the cameras, the lens's distortion (estimated
    from the pairs' matches before the F's, ``lens_of_three``) removed from the keypoints where
    it has a radial term, the focal lengths called biased where it is a pinhole's. ``masks``:
    one mask for all images or three, arrays or paths of the images' size (non-zero = use).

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
    matches = []
    for i, j in PAIRS:
        with stage(f"matching {i}-{j}"):
            m = match(feats[i], feats[j])
        if len(m) < 8:
            raise TooFewMatchesError(f"pair ({i}, {j}) has {len(m)} matches, at least 8 are needed", pair=(i, j), got=len(m), needed=8)
        matches.append(m)
    with stage("lens distortion"):
        lens = lens_of_three([(feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]) for (i, j), m in zip(PAIRS, matches)],
                             sizes, pp, opts)
    # What the F's and the initialiser see: pinhole points where the lens's distortion is removed.
    seen = [Features(lens.estimate.undistort(f.keypoints), f.descriptors) for f in feats] if lens.applied else feats
    reports = []
    for (i, j), m in zip(PAIRS, matches):
        a, b = seen[i].keypoints[m[:, 0]], seen[j].keypoints[m[:, 1]]
        with stage(f"fundamental matrix {i}-{j}"):
            F, mask, info = pair_fundamental(seen[i], seen[j], m, opts.threshold, opts.seed)
        check_inlier_support((i, j), len(m), int(info.num_inliers))
        try:
            tv = two_view(F, a[mask], b[mask], principal_points=pp[[i, j]], f0=f0, cameras=(i, j))
            tv_text = f"f{i}={tv.focal_lengths[0]:.1f}, f{j}={tv.focal_lengths[1]:.1f}"
        except ThreeViewError as exc:
            tv_text = f"fails: {exc}"
        reports.append(PairReport((i, j), len(m), int(info.num_inliers), info.mean_sampson_px, F, m[mask], tv_text, all_matches=m))
    colour_images = [np.asarray(im)[:, :, ::-1] if np.asarray(im).ndim == 3 else np.asarray(im) for im in images]
    with stage(f"three-view initialisation ({opts.mode}) and points"):
        cams, cloud, candidates = initialise([r.F for r in reports], [f.keypoints for f in seen], [r.inlier_matches for r in reports],
                                             image_sizes=sizes, principal_points=pp, mode=opts.mode, focal_prior=opts.focal_prior,
                                             known_focal=opts.known_focal, matches=[r.all_matches for r in reports], inlier_px=opts.threshold,
                                             descriptors=[f.descriptors for f in feats],
                                             focal_mode="equal-project" if opts.same_camera else "free")
    # Coloured where the points were seen: at the raw keypoints, not the undistorted ones.
    cloud = replace(cloud, colors=sample_colors(colour_images, cloud.keypoint_ids, [f.keypoints for f in feats]))
    check_focal_lengths(cams.cameras, sizes)
    # The initialiser's one verdict: the cameras' reliable flag and warnings.
    reliable, reasons = bool(cams.reliable), list(cams.warnings)
    if lens.doubt is not None:  # the lens's verdict on the focal lengths, as sfm's (docs/lens.md)
        reliable, reasons = False, reasons + [f"the focal lengths are {lens.doubt}"]
    notes = [lens.statement]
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
                          unreliable_reasons=reasons, camera_model=opts.camera_model, lens=lens)


def refine(rec: Reconstruction, options: RefineOptions = RefineOptions(), *, verbose: bool = False) -> Reconstruction:
    """Bundle-adjust the initialisation (pycolmap) with its camera model on the raw keypoints,
    the first radial term started from its lens; the result is in ``rec.refinement``."""
    stage = Stages(verbose)
    with stage("bundle adjustment"):
        rec.refinement = bundle_adjust(rec.points, rec.keypoints, rec.image_sizes, options, camera_model=rec.camera_model, lens=rec.lens,
                                       names=rec.names)
    rec.stage_seconds.update(stage.seconds)
    return rec
