"""3-D points of a three-view reconstruction (paper Secs. 8-9): tracks from pairwise matches,
optimal correction (three-view, or two-view for pair-only points), triangulation, and the
mirror test of Eq. (28) with the camera flip it needs. All per-point work is in Rust."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _core
from ._validate import as_float_array, as_points
from .cameras import Camera, ThreeViewResult
from .errors import InvalidInputError

#: ``PointCloud.source`` values: the pair index (0: (0,1), 1: (0,2), 2: (1,2)) or THREE_VIEW.
THREE_VIEW = 3
SOURCE_NAMES = {0: "pair 01", 1: "pair 02", 2: "pair 12", THREE_VIEW: "three-view"}


@dataclass(frozen=True)
class PointCloud:
    """Reconstructed points in the cameras' world frame (camera 0 for ``decompose`` output).

    ``corrected`` (N, 3, 2) holds the optimally corrected pixels, NaN in views that do not see
    the point; ``error_px`` is the RMS distance observed -> corrected (the reprojection error of
    ``xyz``), ``error_uncorrected_px`` that of a linear triangulation of the raw observations."""

    xyz: np.ndarray
    corrected: np.ndarray
    error_px: np.ndarray
    error_uncorrected_px: np.ndarray
    source: np.ndarray
    converged: np.ndarray
    cameras: tuple[Camera, Camera, Camera]
    keypoint_ids: np.ndarray | None = None
    colors: np.ndarray | None = None
    mirrored: bool = False
    inconsistent_tracks: int = 0

    @property
    def views(self) -> np.ndarray:
        """(N, 3) bool: which views see each point."""
        return ~np.isnan(self.corrected[:, :, 0])

    def __len__(self) -> int:
        return len(self.xyz)

    def __repr__(self) -> str:
        counts = ", ".join(f"{SOURCE_NAMES[k]}: {int(np.sum(self.source == k))}" for k in (THREE_VIEW, 0, 1, 2))
        ok = self.converged
        med = float(np.median(self.error_px[ok])) if ok.any() else float("nan")
        return f"PointCloud({len(self)} points ({counts}); median error {med:.3f} px; mirrored={self.mirrored})"


def camera_arrays(cameras) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Three cameras (a ``ThreeViewResult`` or three ``Camera`` objects) as the core takes them:
    (focal lengths (3,), principal points (3, 2), rotations (3, 3, 3), translations (3, 3))."""
    if isinstance(cameras, ThreeViewResult):
        cameras = cameras.cameras
    if len(cameras) != 3:
        raise InvalidInputError("invalid cameras: give a ThreeViewResult or three Camera objects", "cameras")
    return (
        np.array([c.focal_length for c in cameras], dtype=np.float64),
        np.ascontiguousarray([c.principal_point for c in cameras], dtype=np.float64),
        np.ascontiguousarray([c.R for c in cameras], dtype=np.float64),
        np.ascontiguousarray([c.t for c in cameras], dtype=np.float64),
    )


def cameras_with_poses(cameras, rotations, translations) -> tuple[Camera, Camera, Camera]:
    """The intrinsics of ``cameras`` with the poses the core returned (cam_from_world)."""
    cams = cameras.cameras if isinstance(cameras, ThreeViewResult) else cameras
    return tuple(Camera(c.focal_length, c.principal_point, rotations[i], translations[i]) for i, c in enumerate(cams))  # type: ignore[return-value]


def triangulate(cameras, observations, *, parallel: bool = True, uncorrected_error: bool = True) -> PointCloud:
    """Optimal correction and triangulation of points with known observations.

    Args:
        cameras: a ``ThreeViewResult`` or three ``Camera`` objects.
        observations: (N, 3, 2) pixels, the row of a view that does not see the point NaN.
            Each point needs two or three views.
        uncorrected_error: also report the reprojection error of the linear triangulation of
            the raw observations (``error_uncorrected_px``, NaN otherwise; ~20 % more time).
    """
    obs = as_float_array(observations, "observations")
    if obs.ndim != 3 or obs.shape[1:] != (3, 2):
        raise InvalidInputError(f"invalid observations: must have shape (N, 3, 2), got {obs.shape}", "observations")
    d = _core.correct_and_triangulate(camera_arrays(cameras), obs, parallel=bool(parallel), uncorrected_error=bool(uncorrected_error))
    cams = cameras.cameras if isinstance(cameras, ThreeViewResult) else tuple(cameras)
    return PointCloud(d["xyz"], d["corrected"], d["error_px"], d["error_uncorrected_px"], d["source"], d["converged"], cams)


def as_index_pairs(m, name: str) -> np.ndarray:
    """Matches as a contiguous (M, 2) int64 array of keypoint indices; ``InvalidInputError``
    naming ``name`` otherwise."""
    arr = np.asarray(m)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if arr.dtype.kind not in "iu":
        raise InvalidInputError(f"invalid {name}: index pairs must be integers, got dtype {arr.dtype}", name)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidInputError(f"invalid {name}: must have shape (M, 2), got {arr.shape}", name)
    return np.ascontiguousarray(arr, dtype=np.int64)


def sample_colors(images, keypoint_ids: np.ndarray, keypoints) -> np.ndarray:
    """RGB colour per point: the mean of the pixels at its observations (images as HxWx3 RGB
    or HxW grey arrays)."""
    sums = np.zeros((len(keypoint_ids), 3))
    counts = np.zeros(len(keypoint_ids))
    for v in range(3):
        img = np.asarray(images[v])
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        seen = keypoint_ids[:, v] >= 0
        p = np.rint(np.asarray(keypoints[v])[keypoint_ids[seen, v]]).astype(int)
        x = np.clip(p[:, 0], 0, img.shape[1] - 1)
        y = np.clip(p[:, 1], 0, img.shape[0] - 1)
        sums[seen] += img[y, x, :3]
        counts[seen] += 1
    return (sums / np.maximum(counts, 1)[:, None]).round().astype(np.uint8)


def reconstruct_points(cameras, keypoints, matches, *, images=None, parallel: bool = True, resolve_mirror: bool = True) -> PointCloud:
    """All points of the three pairs in one frame (the paper's Fig. 12(a)).

    Args:
        cameras: a ``ThreeViewResult`` or three ``Camera`` objects.
        keypoints: three (N_i, 2) pixel arrays (e.g. ``[k.pt for k in cv2_keypoints]``).
        matches: three (M, 2) integer arrays of index pairs for the pairs (0,1), (0,2), (1,2)
            (``[[m.queryIdx, m.trainIdx] for m in cv2_matches]``). Keypoints matched 0-1 and
            1-2 (and 0-2) become one three-view point; inconsistent tracks are dropped and
            counted in ``inconsistent_tracks``.
        images: optional three images to colour the points.
    """
    kps = [as_points(k, f"keypoints{i}") for i, k in enumerate(keypoints)]
    ms = [as_index_pairs(m, n) for m, n in zip(matches, ("matches01", "matches02", "matches12"))]
    d = _core.reconstruct_points(camera_arrays(cameras), tuple(kps), tuple(ms), parallel=bool(parallel), resolve_mirror=bool(resolve_mirror))
    colors = sample_colors(images, d["keypoint_ids"], kps) if images is not None else None
    return PointCloud(
        d["xyz"], d["corrected"], d["error_px"], d["error_uncorrected_px"], d["source"], d["converged"],
        cameras_with_poses(cameras, d["rotations"], d["translations"]), d["keypoint_ids"], colors, d["mirrored"], d["inconsistent_tracks"],
    )


def rescale_from_tracks(cameras, tracks, *, free: int, anchor: int, inlier_px: float = 4.0):
    """Refit the distance of camera ``free`` from camera ``anchor`` along their baseline so that
    three-view ``tracks`` ((N, 3, 2) pixels), triangulated from the other two views, reproject
    in view ``free`` (the relative scale the fundamental matrices leave undetermined when a pair
    is left out, or ill-determined for nearly collinear centres).

    Returns (three Camera objects renormalised to camera 0 = world and |C1| = 1, dict with
    ``distance``, ``previous_distance``, ``inliers`` and ``rms_px``)."""
    t = as_float_array(tracks, "tracks")
    if t.ndim != 3 or t.shape[1:] != (3, 2):
        raise InvalidInputError(f"invalid tracks: must have shape (N, 3, 2), got {t.shape}", "tracks")
    d = _core.rescale_from_tracks(camera_arrays(cameras), t, int(free), int(anchor), inlier_px=float(inlier_px))
    fit = {k: d[k] for k in ("distance", "previous_distance", "inliers", "rms_px")}
    return cameras_with_poses(cameras, d["rotations"], d["translations"]), fit


@dataclass(frozen=True)
class EpipolarFit:
    """Result of ``refine_on_matches``: the cameras (camera 0 = world, |C1| = 1), which of the
    given matches of each pair are inliers, and the RMS Sampson error of those inliers under
    the starting and the refined cameras. ``focal_std``: the relative standard deviation of
    each focal length that the matches imply (Gauss-Newton covariance; 0 when held). ``cost``:
    the robust (Cauchy) cost over every given match and track at the refined cameras, which
    compares refinements of the same matches and tracks from different starts."""

    cameras: tuple[Camera, Camera, Camera]
    inliers: tuple[np.ndarray, np.ndarray, np.ndarray]
    rms_start_px: float
    rms_px: float
    iterations: int
    converged: bool
    focal_std: tuple[float, float, float]
    cost: float


def refine_on_matches(cameras, matches, *, initial_inliers=None, tracks=None, focal: str = "free", loss_scale_px: float = 1.0,
                      inlier_px: float = 1.0, reselections: int = 2, max_iterations: int = 50, focal_prior=None,
                      focal_prior_log_sigma: float = 0.5) -> EpipolarFit:
    """Refine the focal lengths, rotations and centres of three cameras jointly on the matches
    of the pairs (0,1), (0,2), (1,2): a Cauchy-robust sum of Sampson errors of the F's the
    cameras generate, no 3-D points (``crates/threeview/src/refine/``). Principal points are
    held.

    Args:
        cameras: a ``ThreeViewResult`` or three ``Camera`` objects (the start).
        matches: three ``(points_i, points_j)`` pixel arrays, or (N, 4) arrays.
        initial_inliers: three boolean arrays choosing the matches of the first fit (e.g. the
            robust F's inliers); default: those within ``inlier_px`` of the start.
        tracks: (N, 3, 2) pixels of points seen in all three images; their reprojection errors
            (each triangulated linearly from its three observations) join the cost. They fix
            what pairwise matches leave weak when the centres are nearly collinear.
        focal: ``"free"`` (three focal lengths), ``"shared"`` (one) or ``"held"``.
        inlier_px: the inliers are reselected ``reselections`` times from all the matches with
            this Sampson threshold, each followed by a fit.
        focal_prior: approximate focal lengths (pixels, one or three): a Gaussian prior on the
            log focal lengths with standard deviation ``focal_prior_log_sigma`` joins the cost,
            which holds focal lengths that the matches do not determine near it and barely moves
            those they do (the residuals count as pixels of 1 px noise).
    """
    from ._validate import as_match_pair

    if focal not in ("free", "shared", "held"):
        raise InvalidInputError(f"invalid focal: {focal!r}, expected 'free', 'shared' or 'held'", "focal")
    if len(matches) != 3:
        raise InvalidInputError("invalid matches: give the matches of the pairs (0,1), (0,2), (1,2)", "matches")
    pts = [as_match_pair(m, f"matches{i}{j}") for m, (i, j) in zip(matches, ((0, 1), (0, 2), (1, 2)))]
    flags = None
    if initial_inliers is not None:
        if len(initial_inliers) != 3:
            raise InvalidInputError("invalid initial_inliers: give one boolean array per pair", "initial_inliers")
        flags = tuple(np.ascontiguousarray(f, dtype=bool).reshape(-1) for f in initial_inliers)
    tr = None
    if tracks is not None:
        tr = as_float_array(tracks, "tracks")
        if tr.ndim != 3 or tr.shape[1:] != (3, 2):
            raise InvalidInputError(f"invalid tracks: must have shape (N, 3, 2), got {tr.shape}", "tracks")
    prior = None
    if focal_prior is not None:
        prior = np.broadcast_to(as_float_array(focal_prior, "focal_prior").reshape(-1), (3,)).copy() if np.size(focal_prior) in (1, 3) else None
        if prior is None:
            raise InvalidInputError(f"invalid focal_prior: give one or three focal lengths, got {np.size(focal_prior)}", "focal_prior")
    d = _core.refine_on_matches(camera_arrays(cameras), tuple(tuple(p) for p in pts), initial_inliers=flags, tracks=tr, focal_fit=focal,
                                loss_scale_px=float(loss_scale_px), inlier_px=float(inlier_px), reselections=int(reselections),
                                max_iterations=int(max_iterations), focal_prior=prior, focal_prior_log_sigma=float(focal_prior_log_sigma))
    cams = cameras.cameras if isinstance(cameras, ThreeViewResult) else cameras
    out = tuple(Camera(float(d["focal"][k]), np.asarray(c.principal_point, dtype=np.float64), d["rotations"][k], d["translations"][k])
                for k, c in enumerate(cams))
    return EpipolarFit(out, tuple(d["inliers"]), float(d["rms_start_px"]), float(d["rms_px"]), int(d["iterations"]), bool(d["converged"]),
                       tuple(float(v) for v in d["focal_std"]), float(d["cost"]))
