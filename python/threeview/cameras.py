"""Cameras of three views from three fundamental matrices (paper Secs. 2-7) and the two-view
baseline, over numpy arrays with OpenCV's conventions.

Conventions (docs/conventions.md): pixels with x right, y down, pixel centres at integers;
``F_ij`` as ``cv2.findFundamentalMat(pts_i, pts_j)`` returns it (``x_j^T F_ij x_i = 0``), any
sign and scale; poses ``cam_from_world`` (``X_cam = R X_world + t``) as pycolmap uses them,
camera 0 is the world frame and ``|C1 - C0| = 1``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _core
from .errors import InvalidInputError
from ._validate import as_choice, as_count, as_match_pair, as_matrix3, as_points, image_geometry

# The warnings and their thresholds live in the Rust core (crates/threeview/src/reliability.rs,
# documented in docs/reliability.md), so that Rust and Python callers get the same verdict.


# Result types are NamedTuples: immutable, named fields, and cheap to build (a frozen
# dataclass costs ~2 us per object, which dominated the call overhead).


class Camera(NamedTuple):
    """A pinhole camera (square pixels, no skew) and its pose ``X_cam = R X_world + t``."""

    focal_length: float
    principal_point: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def K(self) -> np.ndarray:
        f, (cx, cy) = self.focal_length, self.principal_point
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    @property
    def cam_from_world(self) -> np.ndarray:
        """3x4 matrix ``[R | t]``."""
        return np.hstack([self.R, self.t[:, None]])

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix ``K [R | t]`` (pixels)."""
        return self.K @ self.cam_from_world

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    def __repr__(self) -> str:
        c = self.centre
        return (
            f"Camera(f={self.focal_length:.2f}, pp=({self.principal_point[0]:.1f}, {self.principal_point[1]:.1f}), "
            f"centre=({c[0]:+.4f}, {c[1]:+.4f}, {c[2]:+.4f}))"
        )


class FocalDiagnostics(NamedTuple):
    """The minimum of Eq. (5): ``x = (f0/f)^2 - 1`` per camera, the cost there and the Hessian's
    eigenvalues (ascending). A large ``condition`` means the focal lengths are poorly
    determined (singular when the three cameras fixate simultaneously); ``weakest_camera``
    dominates the weakest direction."""

    x: tuple[float, float, float]
    cost: float
    hessian_eigenvalues: tuple[float, float, float]
    condition: float
    weakest_camera: int
    iterations: int
    converged: bool = True


class MotionDiagnostics(NamedTuple):
    """The alternation of Sec. 7. ``g_eigenvalues`` are the
    two smallest eigenvalues of G (Eq. 14): their ratio near 1 means the baselines are not
    separated (collinear centres). ``sign_margins`` is the agreement of the matches on the sign
    test of Eq. (12) per pair (1 = unanimous)."""

    iterations: int
    converged: bool
    g_eigenvalues: tuple[float, float]
    sign_margins: tuple[float, float, float]
    baseline_conflict: bool


class PairDiagnostics(NamedTuple):
    """One pair (i, j) of the result (docs/reliability.md). ``axis_coplanarity`` is
    ``|det[a_i, a_j, b]|`` of the unit optical axes and baseline: 0 when the axes meet or are
    parallel (``fixating``, below 0.01); ``isosceles_asymmetry`` near 0 with a fixating pair is
    the paper's isosceles configuration (Fig. 5). ``homography_rms_px`` (None if undetermined)
    against ``epipolar_rms_px``: a homography fitting the matches about as well as F means no
    parallax (pure rotation or a planar scene)."""

    axis_coplanarity: float
    fixating: bool
    isosceles_asymmetry: float
    rotation_deg: float
    homography_rms_px: float | None
    epipolar_rms_px: float


class ThreeViewResult(NamedTuple):
    """Cameras (``cam_from_world``, camera 0 = world, ``|C1| = 1``), diagnostics and
    plain-word warnings. ``reliable`` is False exactly when ``warnings`` is not empty: the
    configuration does not determine the cameras (see docs/reliability.md)."""

    cameras: tuple[Camera, Camera, Camera]
    f0: float
    focal: FocalDiagnostics
    motion: MotionDiagnostics
    min_centre_angle_deg: float
    warnings: tuple[str, ...] = ()
    reliable: bool = True
    pairs: tuple[PairDiagnostics, ...] = ()

    @property
    def focal_lengths(self) -> np.ndarray:
        return np.array([c.focal_length for c in self.cameras])

    def paper_motion(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(R1, R2, t1, t2)`` in the paper's frame: the axes (columns) and centres of cameras
        1 and 2 in camera 0's frame, scaled so that ``|t1|^2 + |t2|^2 = 1`` (Sec. 4)."""
        c1, c2 = self.cameras[1].centre, self.cameras[2].centre
        s = 1.0 / np.sqrt(c1 @ c1 + c2 @ c2)
        return self.cameras[1].R.T, self.cameras[2].R.T, c1 * s, c2 * s

    @property
    def baseline_ratio(self) -> float:
        """``|C2 - C0| / |C1 - C0|``."""
        return float(np.linalg.norm(self.cameras[2].centre))

    def __repr__(self) -> str:
        lines = [f"ThreeViewResult(f0={self.f0:g}, min centre angle {self.min_centre_angle_deg:.1f} deg, reliable={self.reliable},"]
        for i, c in enumerate(self.cameras):
            lines.append(f"  camera {i}: {c!r}")
        lines.append(
            f"  focal: Hessian condition {self.focal.condition:.3g}, {self.focal.iterations} Newton iterations;"
            f" motion: {self.motion.iterations} sweeps, converged={self.motion.converged}"
        )
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines) + ")"


class TwoViewResult(NamedTuple):
    """Two-view self-calibration of pair (i, j): both focal lengths, and the pose of camera j
    relative to camera i (``X_j = R X_i + t``, ``|t| = 1``)."""

    cameras: tuple[int, int]
    focal_lengths: np.ndarray
    R: np.ndarray
    t: np.ndarray
    sign_margin: float
    in_front: float

    def __repr__(self) -> str:
        i, j = self.cameras
        f = self.focal_lengths
        return f"TwoViewResult(pair ({i}, {j}): f{i}={f[0]:.2f}, f{j}={f[1]:.2f}, t={np.round(self.t, 4).tolist()})"


def _three_focal_lengths(f) -> tuple[float, float, float]:
    arr = np.atleast_1d(np.asarray(f, dtype=np.float64)) if np.ndim(f) <= 1 else np.asarray(f)
    if arr.shape not in ((1,), (3,)) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise InvalidInputError(f"invalid focal_lengths: need one or three positive finite values, got {f!r}", "focal_lengths")
    a = np.broadcast_to(arr, (3,))
    return float(a[0]), float(a[1]), float(a[2])


def _three_weights(w, name: str) -> tuple[float, float, float]:
    """Three pair weights as floats (their values are checked by the core, which names them)."""
    if type(w) is tuple and len(w) == 3 and type(w[0]) is float and type(w[1]) is float and type(w[2]) is float:
        return w  # fast path: the defaults and the initialiser's weights
    if np.shape(w) != (3,):
        raise InvalidInputError(f"invalid {name}: need three weights (pairs 01, 02, 12), got {w!r}", name)
    try:
        return float(w[0]), float(w[1]), float(w[2])
    except (TypeError, ValueError):
        raise InvalidInputError(f"invalid {name}: {w!r} are not numbers", name) from None


def decompose(
    F01,
    F02,
    F12,
    matches01,
    matches02,
    matches12,
    *,
    image_size=None,
    principal_points=None,
    f0: float | None = None,
    focal_mode: str = "free",
    sign_rule: str = "cheirality",
    accelerate: bool = True,
    multi_start: bool = True,
    max_iterations: int = 200,
    pair_weights=(1.0, 1.0, 1.0),
    motion_pair_weights=(1.0, 1.0, 1.0),
    focal_lengths=None,
) -> ThreeViewResult:
    """Focal lengths and poses of three cameras from the three pairwise fundamental matrices.

    Args:
        F01, F02, F12: fundamental matrices of the pairs (0, 1), (0, 2), (1, 2) in OpenCV's
            convention (``cv2.findFundamentalMat(pts_i, pts_j)``: ``x_j^T F_ij x_i = 0``), any
            sign and scale.
        matches01, matches02, matches12: each pair's own inlier matches as
            ``(points_i, points_j)`` of shape (N, 2) (or (N, 1, 2)), or one (N, 4) array, in
            pixels. Used only for the sign tests (Eq. 12): no three-view matches are needed;
            at least 5 per pair.
        image_size: ``(width, height)``, or one per image; gives the default principal points
            (image centres) and f0.
        principal_points: ``(cx, cy)`` or one per image, overriding the image centres.
        f0: the scaling constant of Eq. (1); default: mean of ``max(width, height)``.
        focal_mode: ``"free"`` (three focal lengths, Eq. 5), ``"equal"`` (one focal length
            minimising Eq. 7) or ``"equal-project"`` (Eq. 8).
        sign_rule: ``"cheirality"`` (each pair's sign from its points being in front; works
            for collinear centres) or ``"paper"`` (Eq. 12 with Rules 1 and 2 of Sec. 6).
        accelerate: Anderson-accelerate the alternation of Sec. 7 (same fixed point).
        multi_start: also start the focal minimiser at the pairwise closed-form values
            (``False`` = the paper's single start at f = f0).
        pair_weights: weights of the pairs (01, 02, 12) in Eqs. (5) and (7) (the paper: all
            1); 0 leaves a pair's F out of the focal lengths (at least two must be positive).
        motion_pair_weights: weights of the pairs in Eqs. (14) and (16), all positive (without
            a pair the ratio |t2|/|t1| is undetermined).
        focal_lengths: known focal lengths in pixels (one, or one per camera): Sec. 3 is
            skipped and only the motion is computed; ``focal.cost`` says how well the F's agree.

    Returns:
        ThreeViewResult: ``cameras`` (``cam_from_world``, camera 0 = world, ``|C1| = 1``),
        diagnostics (``focal``, ``motion``, ``pairs``, ``min_centre_angle_deg``), ``reliable``
        and the plain-word ``warnings`` that say why not.

    Raises:
        InvalidInputError, TooFewMatchesError, ImaginaryFocalLengthError,
        DegenerateConfigurationError, ConvergenceError.
    """
    Fs = [as_matrix3(F, n) for F, n in ((F01, "F01"), (F02, "F02"), (F12, "F12"))]
    m01, m02, m12 = (as_match_pair(m, n) for m, n in ((matches01, "matches01"), (matches02, "matches02"), (matches12, "matches12")))
    pp, f0v = image_geometry(3, image_size, principal_points, f0)
    # The binding builds the ThreeViewResult itself (no intermediate dict).
    # Positional: PyO3 parses keyword arguments several times slower (~2 us of a ~40 us call).
    return _core.decompose(
        *Fs, *m01, *m02, *m12, pp, f0v,
        as_choice(focal_mode, "focal_mode"), as_choice(sign_rule, "sign_rule"),
        bool(accelerate), bool(multi_start), as_count(max_iterations, "max_iterations"),
        _three_weights(pair_weights, "pair_weights"), _three_weights(motion_pair_weights, "motion_pair_weights"),
        None if focal_lengths is None else _three_focal_lengths(focal_lengths),
    )


def two_view_focal_lengths(F, *, image_size=None, principal_points=None, f0: float | None = None) -> tuple[float, float]:
    """Both focal lengths of a pair from its F alone (Bougnoux's closed form, the minimum of
    Kanatani's K_ij of Eq. 4 is 0). ``F`` in OpenCV's convention ``x_j^T F x_i = 0``.

    Raises ImaginaryFocalLengthError (``camera`` 0 or 1 of the pair) or
    DegenerateConfigurationError (fixating pair: the optical axes meet)."""
    pp, f0v = image_geometry(2, image_size, principal_points, f0)
    return _core.two_view_focal_lengths(as_matrix3(F, "F"), pp, f0v)


def two_view(
    F, points_i, points_j, *, image_size=None, principal_points=None, f0: float | None = None, cameras: tuple[int, int] = (0, 1),
    focal_lengths=None,
) -> TwoViewResult:
    """Two-view self-calibration and relative pose of one pair (the paper's "2view" baseline).

    ``cameras`` names the two images in errors and in the result. With ``focal_lengths``
    (pixels, one or two values) no self-calibration: the pose from ``E = K_j^T F K_i``."""
    pp, f0v = image_geometry(2, image_size, principal_points, f0)
    a, b = as_points(points_i, "points_i"), as_points(points_j, "points_j")
    if len(a) != len(b):
        raise InvalidInputError(f"invalid points_j: {len(a)} points in points_i but {len(b)} in points_j", "points_j")
    try:
        pair = (as_count(cameras[0], "cameras"), as_count(cameras[1], "cameras"))
    except (TypeError, IndexError, KeyError):
        raise InvalidInputError(f"invalid cameras: {cameras!r} is not a pair of image indices", "cameras") from None
    known = None
    if focal_lengths is not None:
        fl = np.atleast_1d(np.asarray(focal_lengths, dtype=np.float64))
        if fl.shape not in ((1,), (2,)) or not np.all(np.isfinite(fl)) or not np.all(fl > 0):
            raise InvalidInputError(f"invalid focal_lengths: need one or two positive finite values, got {focal_lengths!r}", "focal_lengths")
        fl = np.broadcast_to(fl, (2,))
        known = (float(fl[0]), float(fl[1]))
    return _core.two_view(as_matrix3(F, "F"), a, b, pp, f0v, pair, focal_lengths=known)

