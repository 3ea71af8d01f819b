"""Bundle adjustment of a three-view initialisation with pycolmap's adjuster (Ceres).

threeview builds a ``pycolmap.Reconstruction`` (one camera of a COLMAP camera model per image,
or one shared camera; a model's first radial term starts from the lens's self-calibrated
distortion, ``threeview.lens``), with the poses, the points and their tracks over the raw
observed keypoints, and refines it with a robust loss (a model's distortion terms with the
focal lengths), then deletes the observations whose reprojection error exceeds ``outlier_px``
and, when they were more than ``RESOLVE_FRACTION`` of them, refines the rest again. The result
is brought back to threeview's gauge (camera 0 the world frame, ``|C1 - C0| = 1``).

Principal points are not refined by default: with three views they are weakly observable
and trade off against rotation and focal length. When asked to refine them, a principal
point that moves further than ``principal_point_max_shift`` (fraction of the image's larger
side) from where it started is taken as unobservable: the adjustment is repeated with the
principal points held and a warning says so. Focal lengths are judged by their relative
standard deviation in the adjustment's covariance: above ``FOCAL_STD`` a warning says they are
barely determined; from ``HOLD_FOCAL_STD`` on (or a singular covariance: forward motion with
little rotation, e.g. endoscopy) the views do not determine them, the adjustment is repeated
with them held at the initial ones and a warning gives the numbers (bench/ba_endoscopy.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .cameras import Camera
from .errors import InvalidInputError, ConvergenceError
from .export import COLMAP_PIXEL_OFFSET, pycolmap_log_level
from .initialiser import OPTIONS
from .lens import THREE_VIEW_CAMERA_MODEL, LensCalibration, check_camera_model, colmap_params
from .points import PointCloud

LOSSES = ("trivial", "soft_l1", "cauchy", "huber")
#: Ceres takes the iteration bound as an int.
MAX_ITERATIONS = 2**31 - 1
#: The refinement is judged by the mean of min(e, tau)^2 over the observations it kept, tau the
#: outlier threshold, against the same for the initial cameras and points. Bundle adjustment
#: minimises a robust loss, not this score, so a good refinement may raise it a little; above
#: this factor it diverged, and the initial cameras are kept.
DIVERGENCE_FACTOR = 1.5
#: A focal length whose relative standard deviation in the adjustment's covariance exceeds this
#: is barely determined by the views (the initialiser's verdict's bound): a warning says so ...
FOCAL_STD = OPTIONS["focal_std"]
#: ... and from this one on (or a singular covariance) not at all: the one-sigma interval
#: reaches f = 0, nothing is known of the focal length's size, and it is held at the initial one.
HOLD_FOCAL_STD = 1.0
#: A refinement whose outlier deletion leaves less than this fraction of the observations moved
#: the cameras away from what the matches say (a converged one keeps more than 0.9 of them).
MIN_KEPT_OBSERVATIONS = 0.5
#: After the first solve, outliers (beyond ``outlier_px``) are deleted and the adjustment solved
#: again only when they are more than this fraction of the observations. The robust loss
#: already gave each of them a small weight (Cauchy at 1 px: at most 1/17 of an inlier's beyond
#: 4 px), so deleting a few barely moves the solution: on the seven triplets of
#: bench/bench_stages.py, 0.01-0.09 % deleted moved the focal lengths by at most 5e-6, under 2 %
#: of their standard deviations, for a second solve costing a fifth of the adjustment.
RESOLVE_FRACTION = 0.01


@dataclass(frozen=True)
class RefineOptions:
    """What the bundle adjustment refines and how.

    ``loss`` and ``loss_scale_px`` set Ceres's robust loss on the reprojection residuals
    (pixels); ``outlier_px`` is the reprojection error above which observations are deleted
    after the first pass (``None``: one pass, nothing deleted). Checked once, when made
    (``validate`` in ``__post_init__``): an options object that exists is valid."""

    refine_focal_length: bool = True
    refine_principal_point: bool = False
    shared_camera: bool = False
    loss: str = "cauchy"
    loss_scale_px: float = 1.0
    outlier_px: float | None = 4.0
    max_iterations: int = 100
    principal_point_max_shift: float = 0.1
    #: Hold the focal lengths at the initial ones when the adjustment's covariance says nothing
    #: of their size (``HOLD_FOCAL_STD``), and adjust again; off: return where Ceres stopped.
    hold_undetermined_focal: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.loss not in LOSSES:
            raise InvalidInputError(f"invalid loss: {self.loss!r}, expected one of {', '.join(LOSSES)}", "loss")
        if not (np.isfinite(self.loss_scale_px) and self.loss_scale_px > 0):
            raise InvalidInputError(f"invalid loss_scale_px: must be positive, got {self.loss_scale_px}", "loss_scale_px")
        if self.outlier_px is not None and not (np.isfinite(self.outlier_px) and self.outlier_px > 0):
            raise InvalidInputError(f"invalid outlier_px: must be positive or None, got {self.outlier_px}", "outlier_px")
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, (int, np.integer)):
            raise InvalidInputError(f"invalid max_iterations: {self.max_iterations!r} is not an integer", "max_iterations")
        if not 1 <= self.max_iterations <= MAX_ITERATIONS:
            raise InvalidInputError(f"invalid max_iterations: must be in 1-{MAX_ITERATIONS}, got {self.max_iterations}", "max_iterations")
        for flag in ("refine_focal_length", "refine_principal_point", "shared_camera", "hold_undetermined_focal"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise InvalidInputError(f"invalid {flag}: {getattr(self, flag)!r} is not True or False", flag)
        if not (np.isfinite(self.principal_point_max_shift) and self.principal_point_max_shift >= 0):
            raise InvalidInputError(f"invalid principal_point_max_shift: must be non-negative, got {self.principal_point_max_shift}",
                                    "principal_point_max_shift")


@dataclass(frozen=True)
class Refinement:
    """The refined cameras and points and what the adjustment did.

    ``xyz`` has one row per point of the input cloud, NaN where the point was not adjusted
    (not converged, or deleted as an outlier: ``kept`` is False). Reprojection errors are per
    observation, in pixels: ``errors_before_px`` over all observations of the initial converged
    points, ``errors_after_px`` over those left after outlier deletion."""

    cameras: tuple[Camera, Camera, Camera]
    xyz: np.ndarray
    kept: np.ndarray
    errors_before_px: np.ndarray
    errors_after_px: np.ndarray
    initial_rms_px: float
    final_rms_px: float
    iterations: int
    termination: str
    outliers_removed: int
    seconds: float
    warnings: tuple[str, ...] = ()
    reconstruction: object = field(default=None, repr=False)  # the refined pycolmap.Reconstruction
    #: True when the adjustment diverged and the initial cameras and points were kept (see ``warnings``).
    kept_initial: bool = False
    #: Relative standard deviation of each focal length in the adjustment's covariance (inf:
    #: singular; None: focal lengths held, or the initial cameras kept). From ``HOLD_FOCAL_STD``
    #: on they were then held at the initial ones (see ``warnings``).
    focal_std: tuple[float, ...] | None = None

    @property
    def focal_lengths(self) -> np.ndarray:
        return np.array([c.focal_length for c in self.cameras])

    @property
    def camera_models(self) -> list[tuple[str, list[float]]]:
        """Each image's camera as the COLMAP model holds it: (model name, params in COLMAP's
        order and pixels), its distortion terms included."""
        return camera_models(self.reconstruction)

    def __repr__(self) -> str:
        lines = [
            f"Refinement(rms {self.initial_rms_px:.3f} -> {self.final_rms_px:.3f} px, {self.iterations} iterations, "
            f"{self.termination}, {int(self.kept.sum())} points, {self.outliers_removed} outlier observations removed, "
            f"{self.seconds:.2f} s)"
        ]
        lines += [f"  camera {k}: {c!r}; {model} {', '.join(f'{v:.4g}' for v in params)}"
                  for k, (c, (model, params)) in enumerate(zip(self.cameras, self.camera_models))]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _observations(cloud: PointCloud, keypoints) -> list[tuple[int, int, int]]:
    """(point, view, keypoint) for every observation of a converged point."""
    ids = cloud.keypoint_ids
    n, v = np.nonzero(cloud.converged[:, None] & (ids >= 0))
    return list(zip(n.tolist(), v.tolist(), ids[n, v].tolist()))


def camera_models(rec) -> list[tuple[str, list[float]]]:
    """(model name, params in COLMAP's order and pixels) of the camera of each image 1-3 of ``rec``."""
    cams = [rec.camera(rec.image(v + 1).camera_id) for v in range(3)]
    return [(c.model.name, [float(x) for x in c.params]) for c in cams]


def reprojection_errors(rec, xyz: np.ndarray, keypoints, observations) -> np.ndarray:
    """Pixel distance of each observation (point, view, keypoint) to the projection of its point
    ``xyz[point]`` into image ``view + 1`` of the pycolmap model ``rec``, through its camera's
    model (lens distortion included). A point behind a camera is projected through the centre
    as a pinhole does (pycolmap's projection would give NaN), so that every error is finite."""
    out = np.empty(len(observations))
    if not observations:
        return out
    o = np.asarray(observations)
    for v in range(3):
        sel = o[:, 1] == v
        image = rec.image(v + 1)
        X = image.cam_from_world() * xyz[o[sel, 0]]
        proj = rec.camera(image.camera_id).img_from_cam(np.c_[X[:, :2] / X[:, 2:3], np.ones(len(X))]) - COLMAP_PIXEL_OFFSET
        out[sel] = np.linalg.norm(proj - np.asarray(keypoints[v])[o[sel, 2]], axis=1)
    return out


def to_pycolmap(cloud: PointCloud, keypoints, image_sizes, *, shared_camera: bool = False, camera_model: str = THREE_VIEW_CAMERA_MODEL,
                lens: LensCalibration | None = None, colors=None, names=None):
    """A ``pycolmap.Reconstruction`` of the cloud's cameras and converged points: image ids 1-3,
    camera ids 1-3 (or 1 when shared) of ``camera_model`` (``lens.colmap_params``: its first
    radial term ``lens.k1(f)``, 0 without a lens), each image holding all of its keypoints as
    points2D, in COLMAP's pixel convention (``COLMAP_PIXEL_OFFSET`` added to principal points
    and keypoints), each point's error its mean reprojection error (pixels).
    Returns the reconstruction and a dict point3D_id -> index in the cloud."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    cams = cloud.cameras
    names = names or [f"image{v}" for v in range(3)]
    for v in range(1 if shared_camera else 3):
        w, h = image_sizes[v]
        f = float(np.mean([c.focal_length for c in cams])) if shared_camera else cams[v].focal_length
        cx, cy = np.mean([c.principal_point for c in cams], axis=0) if shared_camera else cams[v].principal_point
        params = colmap_params(camera_model, f, (cx + COLMAP_PIXEL_OFFSET, cy + COLMAP_PIXEL_OFFSET), 0.0 if lens is None else lens.k1(f))
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=camera_model, width=int(w), height=int(h), params=params, camera_id=v + 1))
    for v in range(3):
        image = pycolmap.Image(name=str(names[v]), keypoints=np.asarray(keypoints[v], np.float64) + COLMAP_PIXEL_OFFSET,
                               camera_id=1 if shared_camera else v + 1, image_id=v + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(cams[v].cam_from_world))
    colors = cloud.colors if colors is None else colors
    black = np.zeros(3, np.uint8)
    # Plain Python ints: numpy scalar indexing per observation costs more than the model's calls.
    ids = cloud.keypoint_ids.tolist()
    point_ids = {}
    for n in np.flatnonzero(cloud.converged).tolist():
        elems = [pycolmap.TrackElement(v + 1, k) for v, k in enumerate(ids[n]) if k >= 0]
        point_ids[rec.add_point3D(cloud.xyz[n], pycolmap.Track(elems), black if colors is None else colors[n])] = n
    update_point_errors(rec)
    return rec, point_ids


def update_point_errors(rec) -> None:
    """Each point's ``error``: the mean reprojection error of its track (pixels), as COLMAP
    stores it (otherwise -1, and pycolmap's summary reports a mean error of 0)."""
    rec.update_point_3d_errors()


def _delete_outliers(rec, threshold_px: float) -> None:
    """Delete every observation whose reprojection error exceeds the threshold, or whose point is
    behind its camera (a point left with fewer than two observations goes with it): COLMAP's own
    filter, one C++ pass instead of a Python loop over the observations."""
    import pycolmap

    pycolmap.ObservationManager(rec).filter_points3D_with_large_reprojection_error(threshold_px, set(rec.point3D_ids()))


def _normalise_gauge(rec) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity that makes camera 0 the world frame and |C1 - C0| = 1; returns it as
    (scale, R, t), x -> scale (R x + t)."""
    import pycolmap

    M0 = rec.image(1).cam_from_world().matrix()
    c0, c1 = rec.image(1).projection_center(), rec.image(2).projection_center()
    scale = 1.0 / np.linalg.norm(c1 - c0)
    rec.transform(pycolmap.Sim3d(scale, pycolmap.Rotation3d(M0[:, :3]), scale * M0[:, 3]))
    return scale, M0[:, :3], M0[:, 3]


def _adjusted_points(rec, point_ids: dict, keypoint_ids: np.ndarray):
    """The cloud's points as the model now has them (NaN where deleted), which are kept, and
    the remaining observations (point, view, keypoint). COLMAP's filter only deletes
    observations (and points left with fewer than two), so an observation remains iff its
    keypoint still observes a point."""
    n_points = len(keypoint_ids)
    xyz = np.full((n_points, 3), np.nan)
    kept = np.zeros(n_points, bool)
    for pid, n in point_ids.items():
        if rec.exists_point3D(pid):
            xyz[n] = rec.point3D(pid).xyz
            kept[n] = True
    remaining = np.zeros((n_points, 3), bool)
    for v in range(3):
        observed = np.asarray(rec.image(v + 1).get_observation_point2D_idxs(), np.int64)
        remaining[:, v] = kept & np.isin(keypoint_ids[:, v], observed) & (keypoint_ids[:, v] >= 0)
    n, v = np.nonzero(remaining)
    return xyz, kept, list(zip(n.tolist(), v.tolist(), keypoint_ids[n, v].tolist()))


def adjust_once(rec, options: RefineOptions, refine_pp: bool):
    import pycolmap

    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_focal_length = options.refine_focal_length
    ba.refine_principal_point = refine_pp
    # The distortion terms where the model has them (none in a pinhole model: nothing changes there).
    ba.refine_extra_params = True
    ba.print_summary = False
    ba.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, options.loss.upper())
    ba.ceres.loss_function_scale = float(options.loss_scale_px)
    solver = ba.ceres.solver_options
    solver.max_num_iterations = int(options.max_iterations)
    # COLMAP's defaults stop on the gradient alone (function tolerance 0), which three free
    # focal lengths rarely reach within 100 iterations. Ceres's own defaults (relative cost
    # change 1e-6, step 1e-8) stop where the next steps move a focal length by ~1e-4 of its
    # statistical spread: on fountain 0-1-2, 12 iterations against 26 at 1e-10, focal lengths
    # 0.01 px (3e-4 %) apart.
    solver.function_tolerance = 1e-6
    solver.parameter_tolerance = 1e-8
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    # Ceres logs every rejected Levenberg-Marquardt step (a singular trial system) as a warning;
    # the outcome is in the summary, so only errors are let through while solving.
    with pycolmap_log_level(2):
        adjuster = pycolmap.create_default_ceres_bundle_adjuster(ba, config, rec)
        summary = adjuster.solve()
    if not summary.is_solution_usable():
        raise ConvergenceError(f"bundle adjustment failed: {summary.brief_report()}")
    return summary, adjuster


def _focal_covariances(rec, adjuster, shared: bool) -> list[tuple[float, float]]:
    """Each camera's (focal length, its variance in Ceres's covariance at unit residual variance:
    the inverse of the robustified J^T J; inf when singular). A model with fx and fy: their
    mean, the one focal length threeview reports."""
    import pycolmap

    # A singular system is an answer here (inf), not something for Ceres to log.
    with pycolmap_log_level(2):
        cov = pycolmap.estimate_ba_covariance(pycolmap.BACovarianceOptions(), rec, adjuster)
    out = []
    for camera_id in ([1] if shared else [1, 2, 3]):
        camera = rec.camera(camera_id)
        block = None if cov is None else cov.get_other_params_cov(camera.params)
        focal = camera.focal_length_idxs()
        variance = float("inf") if block is None else float(np.mean(np.asarray(block)[np.ix_(focal, focal)]))
        out.append((float(camera.mean_focal_length()), max(variance, 0.0) if np.isfinite(variance) else float("inf")))
    return out


def _focal_std(covariances, summary, shared: bool, errors_px: np.ndarray) -> tuple[float, ...]:
    """Relative standard deviations of the focal lengths: the covariances (``_focal_covariances``)
    times the residual variance per coordinate of the observations adjusted (``errors_px``, one
    per observation). The robust loss down-weights residuals, which only makes the estimate
    larger, never hides an undetermined focal length."""
    squared, n_obs = float(np.sum(errors_px**2)), len(errors_px)
    variance = squared / max(2 * n_obs - summary.ceres_summary.num_effective_parameters, 1)
    out = tuple(float(np.sqrt(variance * v) / f) if np.isfinite(v) else float("inf") for f, v in covariances)
    return out * 3 if shared else out


def _camera_from(rec, v: int) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Image ``v``'s camera as threeview's ``Camera`` fields: the model's (mean) focal length,
    principal point and pose; its distortion is in ``camera_models``."""
    image = rec.image(v + 1)
    cam = rec.camera(image.camera_id)
    M = image.cam_from_world().matrix()
    pp = np.array([cam.principal_point_x, cam.principal_point_y]) - COLMAP_PIXEL_OFFSET
    return float(cam.mean_focal_length()), pp, M[:, :3].copy(), M[:, 3].copy()


def bundle_adjust(cloud: PointCloud, keypoints, image_sizes, options: RefineOptions = RefineOptions(), *,
                  camera_model: str = THREE_VIEW_CAMERA_MODEL, lens: LensCalibration | None = None, colors=None, names=None) -> Refinement:
    """Refine the cameras and points of ``cloud`` (from ``reconstruct_points``) on the raw
    keypoints, with pycolmap's bundle adjuster.

    Args:
        cloud: the initial points; its ``cameras`` and ``keypoint_ids`` are used.
        keypoints: the three (N_i, 2) keypoint arrays the cloud's ``keypoint_ids`` index.
        image_sizes: three (width, height).
        camera_model: COLMAP's camera model of the cameras (``lens.CAMERA_MODELS``); its
            distortion terms are refined with the focal lengths.
        lens: the lens of the three images (``lens.judge_lens``): where its estimate was applied
            (removed from the keypoints the cloud was made of), the model's first radial term
            starts from it; else from 0.
        colors, names: optional point colours and image names for the pycolmap model.
    Raises ``InvalidInputError`` for a cloud without keypoint ids or too few points, or an
    unknown camera model, and ``ConvergenceError`` when Ceres reports an unusable solution."""
    check_camera_model(camera_model)
    if cloud.keypoint_ids is None:
        raise InvalidInputError("invalid cloud: needs keypoint_ids (use reconstruct_points)", "cloud")
    if len(keypoints) != 3 or len(image_sizes) != 3:
        raise InvalidInputError("invalid keypoints or image_sizes: need three of each", "keypoints")
    if options.shared_camera and len({tuple(s) for s in image_sizes}) != 1:
        raise InvalidInputError(f"invalid shared_camera: the images differ in size {list(image_sizes)}", "shared_camera")
    observations = _observations(cloud, keypoints)
    n_points = int(cloud.converged.sum())
    if n_points < 10:
        raise InvalidInputError(f"invalid cloud: {n_points} converged points, bundle adjustment needs at least 10", "cloud")
    start = time.perf_counter()

    def model(shared: bool):
        return to_pycolmap(cloud, keypoints, image_sizes, shared_camera=shared, camera_model=camera_model, lens=lens, colors=colors,
                           names=names)

    # Each initial camera's own focal length, shared in the adjustment or not.
    errors_before = reprojection_errors(model(False)[0], cloud.xyz, keypoints, observations)
    warnings: list[str] = []

    def run(refine_pp: bool, refine_focal: bool):
        opts = replace(options, refine_focal_length=refine_focal)
        rec, point_ids = model(options.shared_camera)
        summary, adjuster = adjust_once(rec, opts, refine_pp)
        iterations = summary.ceres_summary.num_successful_steps + summary.ceres_summary.num_unsuccessful_steps
        # Taken before the deletion, which frees points the adjuster's problem still refers to.
        covariances = _focal_covariances(rec, adjuster, options.shared_camera) if refine_focal else None
        removed = 0
        if options.outlier_px is not None:
            before = rec.compute_num_observations()
            _delete_outliers(rec, options.outlier_px)
            removed = before - rec.compute_num_observations()
            if removed > RESOLVE_FRACTION * before:
                summary, adjuster = adjust_once(rec, opts, refine_pp)
                iterations += summary.ceres_summary.num_successful_steps + summary.ceres_summary.num_unsuccessful_steps
                covariances = _focal_covariances(rec, adjuster, options.shared_camera) if refine_focal else None
        xyz, kept, remaining = _adjusted_points(rec, point_ids, cloud.keypoint_ids)
        errors = reprojection_errors(rec, xyz, keypoints, remaining)
        std = _focal_std(covariances, summary, options.shared_camera, errors) if refine_focal else None
        scale, R, t = _normalise_gauge(rec)
        # Reprojection errors do not change under the similarity; the points move with it.
        return rec, summary, iterations, removed, std, (scale * (xyz @ R.T + t), kept, remaining, errors)

    refine_pp = options.refine_principal_point
    rec, summary, iterations, removed, focal_std, points = run(refine_pp, options.refine_focal_length)
    if refine_pp:
        limit = options.principal_point_max_shift
        shifts = [np.linalg.norm(_camera_from(rec, v)[1] - cloud.cameras[v].principal_point) / max(image_sizes[v]) for v in range(3)]
        if max(shifts) > limit:
            warnings.append(f"principal points moved by up to {max(shifts):.0%} of the image size (limit {limit:.0%}): "
                            "not observable from these views, refined again with the principal points held")
            refine_pp = False
            rec, summary, iterations, removed, focal_std, points = run(refine_pp, options.refine_focal_length)
    worst = None if focal_std is None else max(focal_std)
    if worst is not None and not worst < HOLD_FOCAL_STD and options.hold_undetermined_focal:
        # The covariance says nothing of the focal lengths' size (forward motion with little
        # rotation, e.g. endoscopy): Ceres crawls along that direction to its iteration bound,
        # and where it stops means nothing, so they are held at the initial ones (which the
        # user's prior or calibration sets when given).
        amount = f"only to +-{100 * worst:.3g} %" if np.isfinite(worst) else "not at all (singular covariance)"
        stopped = str(summary.termination_type).rsplit(".", 1)[-1]
        moved = ", ".join(f"{_camera_from(rec, v)[0]:.4g}" for v in range(3))
        warnings.append(f"the focal lengths are not determined by these views: bundle adjustment's covariance gives them {amount} "
                        f"({'converged' if stopped == 'CONVERGENCE' else 'stopped without converging'} after {iterations} iterations "
                        f"at {moved} px); held at the initial ones and adjusted again (give a focal prior or the known focal length)")
        first = iterations
        rec, summary, iterations, removed, _, points = run(refine_pp, False)
        iterations += first
    elif worst is not None and worst > FOCAL_STD:
        warnings.append(f"bundle adjustment's covariance gives the focal lengths only to +-{100 * worst:.3g} %: "
                        "these views barely determine them (give a focal prior or the known focal length)")

    cameras = tuple(Camera(*_camera_from(rec, v)) for v in range(3))
    xyz, kept, remaining, errors_after = points
    termination = str(summary.termination_type).rsplit(".", 1)[-1]
    initial_rms = float(np.sqrt(np.mean(errors_before**2)))
    final_rms = float(np.sqrt(np.mean(errors_after**2))) if len(errors_after) else float("inf")
    if termination != "CONVERGENCE":
        warnings.append(f"bundle adjustment stopped without converging ({termination}) after {iterations} iterations")
    index = {o: k for k, o in enumerate(observations)}
    same = errors_before[[index[o] for o in remaining]] if remaining else errors_before[:0]
    worse = _divergence(cameras, image_sizes, same, errors_after, len(observations), options.outlier_px or 4.0, initial_rms, final_rms)
    if worse is None:
        return Refinement(cameras, xyz, kept, errors_before, errors_after, initial_rms, final_rms,
                          iterations, termination, removed, time.perf_counter() - start, tuple(warnings), rec, focal_std=focal_std)
    # Keep the better of the two: the initial cameras and points, as a model of their own.
    initial, _ = model(options.shared_camera)
    ok = cloud.converged
    return Refinement(tuple(cloud.cameras), np.where(ok[:, None], cloud.xyz, np.nan), ok.copy(), errors_before, errors_before,
                      initial_rms, initial_rms, iterations, termination, 0, time.perf_counter() - start,
                      tuple(warnings) + (worse,), initial, kept_initial=True)


def _divergence(cameras, image_sizes, before_kept, after_kept, n_observations, tau, initial_rms, final_rms) -> str | None:
    """Why the refined cameras are worse than the initial ones (None: they are not): a focal
    length outside ``inputs.FOCAL_RANGE``; fewer than ``MIN_KEPT_OBSERVATIONS`` of the
    observations left after outlier deletion; or, on the observations kept, a mean of
    min(e, tau)^2 that grew by more than ``DIVERGENCE_FACTOR`` (``before_kept`` and
    ``after_kept``: the initial and refined errors of the same observations)."""
    from .inputs import FOCAL_RANGE

    lo, hi = FOCAL_RANGE
    both = f"reprojection RMS {initial_rms:.3g} px initial, {final_rms:.3g} px refined"
    for k, (c, size) in enumerate(zip(cameras, image_sizes)):
        if not lo * max(size) <= c.focal_length <= hi * max(size):
            return (f"bundle adjustment diverged (camera {k}'s focal length went to {c.focal_length:.3g} px; {both}): "
                    "the initial cameras are kept")
    kept = len(after_kept) / max(n_observations, 1)
    if kept < MIN_KEPT_OBSERVATIONS:
        return (f"bundle adjustment diverged ({both}, on the {kept:.0%} of the observations it kept): "
                "the initial cameras are kept")
    before, after = (float(np.mean(np.minimum(e, tau) ** 2)) for e in (before_kept, after_kept))
    if after > DIVERGENCE_FACTOR * before + 1e-12:
        return (f"bundle adjustment diverged ({both}; mean square error truncated at {tau:g} px {before:.3g} -> {after:.3g} px^2): "
                "the initial cameras are kept")
    return None
