"""The robust three-view initialiser of real images' matches, one call into the Rust core
(``crates/threeview/src/init``): the candidates (the paper's decomposition and variants that
leave an inconsistent F out, chained pairwise poses, focal prior or sweep), the joint refinement
of the best of them on the matches of all three pairs and the three-view tracks restarted from a
focal grid, transfer matching, and one verdict. The constants and their reasons are in
``threeview::init::InitOptions`` and ``docs/reliability.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _core
from ._validate import as_matrix3, as_points, image_geometry
from .cameras import ThreeViewResult
from .errors import InvalidInputError
from .matching import as_descriptors
from .points import PointCloud, as_index_pairs, cameras_with_poses, sample_colors


#: The initialiser's constants (``threeview::init::InitOptions`` defaults), read-only.
OPTIONS: dict = _core.init_options()


class Candidate(NamedTuple):
    """One initialisation the initialiser tried (built by the core)."""

    label: str
    #: Mean truncated squared reprojection error per point (px^2), inf when it failed.
    score: float
    focal_lengths: tuple[float, float, float] | None
    failure: str | None = None
    #: For a refinement on the matches: its inliers per pair ((K, 2) keypoint index pairs).
    inlier_matches: tuple | None = None
    #: For a refinement: relative standard deviations of its focal lengths.
    focal_std: tuple[float, float, float] | None = None
    #: For a refinement: its robust cost over every match and three-view track, by which the
    #: refinements compete (the final "with transfer tracks" one has more matches and tracks:
    #: its cost is of another objective).
    cost: float | None = None
    #: The candidate the initialiser returned.
    chosen: bool = False


def chosen_candidate(candidates) -> Candidate | None:
    """The candidate ``initialise`` returned (None for the paper's method)."""
    return next((c for c in candidates if c.chosen), None)


def _three_positive(v, name: str):
    if v is None:
        return None
    a = np.atleast_1d(np.asarray(v, dtype=np.float64)).reshape(-1)
    if a.shape not in ((1,), (3,)) or not np.all(np.isfinite(a)) or not np.all(a > 0):
        raise InvalidInputError(f"invalid {name}: need one or three positive finite values (pixels), got {v!r}", name)
    a = np.broadcast_to(a, (3,))
    return float(a[0]), float(a[1]), float(a[2])


def initialise(Fs, keypoints, inlier_matches, *, image_sizes, principal_points=None, focal_mode: str = "free", mode: str = "robust",
               images=None, focal_prior=None, known_focal=None, matches=None, refine_matches: bool = True, inlier_px: float = 1.0,
               descriptors=None) -> tuple[ThreeViewResult, PointCloud, list[Candidate]]:
    """Cameras and points of three images from their F's and matches.

    Args:
        Fs: F of the pairs (0,1), (0,2), (1,2) (OpenCV convention ``x_j^T F_ij x_i = 0``).
        keypoints: three (N_v, 2) pixel arrays.
        inlier_matches: each pair's RANSAC inliers, (K, 2) keypoint index pairs.
        image_sizes: ``(w, h)`` or one per image; principal_points: ``(cx, cy)`` or one per
            image (default the image centres).
        focal_mode: ``"free"``, or ``"equal-project"`` / ``"equal"`` for one camera.
        mode: ``"robust"``, or ``"paper"`` (the paper's method exactly: Eq. 5 with equal
            weights, its single start and sign Rules 1-2).
        images: three images to colour the points.
        focal_prior: approximate focal lengths (pixels, one or three): extra candidates and a
            weak prior in the refinements (for views that do not determine them).
        known_focal: calibrated focal lengths, held everywhere.
        matches: every match of each pair (the refinements reselect their inliers from them);
            default the inliers.
        refine_matches: refine the best candidates jointly on the matches.
        inlier_px: Sampson threshold of the refinements' inlier reselection.
        descriptors: three (N_v, D) descriptor arrays: the winner's matches are then completed
            into three-view tracks by transfer matching and it is refined once more.

    Returns:
        (cameras, points, candidates): ``cameras.reliable`` and ``cameras.warnings`` are the
        initialiser's one verdict and its reasons in plain words.
    """
    if len(Fs) != 3 or len(keypoints) != 3 or len(inlier_matches) != 3:
        raise InvalidInputError("give three F's, the keypoints of three images and the inlier matches of three pairs", "Fs")
    F = [as_matrix3(f, n) for f, n in zip(Fs, ("F01", "F02", "F12"))]
    kps = [as_points(k, f"keypoints{v}") for v, k in enumerate(keypoints)]
    inl = [as_index_pairs(m, f"inlier_matches{n}") for m, n in zip(inlier_matches, ("01", "02", "12"))]
    all_matches = None if matches is None else tuple(as_index_pairs(m, f"matches{n}") for m, n in zip(matches, ("01", "02", "12")))
    desc = None if descriptors is None else as_descriptors(descriptors, kps)
    pp, f0 = image_geometry(3, tuple(image_sizes) if np.ndim(image_sizes) == 1 else image_sizes, principal_points, None)
    if not np.isfinite(inlier_px) or inlier_px <= 0:
        raise InvalidInputError(f"invalid inlier_px: {inlier_px}, must be positive", "inlier_px")
    cams, d, candidates = _core.initialise(
        tuple(F), tuple(kps), tuple(inl), pp, float(f0), matches=all_matches, descriptors=desc, focal_mode=focal_mode,
        known_focal=_three_positive(known_focal, "known_focal"), focal_prior=_three_positive(focal_prior, "focal_prior"),
        mode=mode, refine=bool(refine_matches), inlier_px=float(inlier_px))
    colors = sample_colors(images, d["keypoint_ids"], kps) if images is not None else None
    cloud = PointCloud(d["xyz"], d["corrected"], d["error_px"], d["error_uncorrected_px"], d["source"], d["converged"],
                       cameras_with_poses(cams, d["rotations"], d["translations"]), d["keypoint_ids"], colors, d["mirrored"],
                       d["inconsistent_tracks"])
    return cams, cloud, candidates
