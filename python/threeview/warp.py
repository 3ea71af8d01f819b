"""Images taken through a known lens, so that tests and benchmarks of lens distortion keep their
truth: an undistorted image of a pinhole camera K is resampled into the image that a camera
with radial distortion, at the same pose, would have taken (`warp`), and points are moved the
same way (`distort_points`, `undistort_points`, exact inverses of each other).

Two one-parameter lenses; each record is the truth of the images warped with it:

- `SimpleRadial`, COLMAP's SIMPLE_RADIAL (colmap/src/colmap/sensor/models.h): the normalised
  undistorted point u = (x - c) / f becomes u_d = u (1 + k1 |u|^2), the pixel x_d = f u_d + c.
  Distorting is closed form; undistorting solves the cubic by Newton's method.
- `Division`, the one-parameter division model of Fitzgibbon (CVPR 2001):
  x_u - c = (x_d - c) / (1 + lam |x_d - c|^2 / s^2), with the scale s stated in the record
  (`half_diagonal`: half the image diagonal, so that lam says the same for any focal length
  and image size). It is COLMAP's SIMPLE_DIVISION with k = lam f^2 / s^2. Undistorting is
  closed form; distorting solves the quadratic.

Points are threeview's pixels (OpenCV's: the first pixel's centre at 0); `params` and
`pycolmap_camera` are COLMAP's (the first pixel's centre at 0.5), through
`export.to_colmap_pixels`. Where a lens's radius map stops increasing, the image folds onto
itself and a point has no unique undistorted position: a point or image pixel beyond that
radius is an `InvalidInputError` naming the coefficient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ._validate import as_matrix3, as_points
from .errors import InvalidInputError
from .export import to_colmap_pixels

#: Newton's steps on SIMPLE_RADIAL's cubic converge monotonically from t = 1 (the cubic is
#: convex or concave on the whole monotone range), quadratically except next to the fold.
_NEWTON_MAX_STEPS = 100


def half_diagonal(width: int, height: int) -> float:
    """Half the diagonal of a ``width`` x ``height`` image (pixels): the division model's scale s."""
    return math.hypot(width, height) / 2


@dataclass(frozen=True)
class _Lens:
    """What the two lenses share: a focal length, a principal point, COLMAP's model name."""

    focal_length: float
    principal_point: tuple[float, float]  # threeview pixels

    model: ClassVar[str]
    coefficient: ClassVar[str]  # the distortion parameter's name, for the errors

    def __post_init__(self):
        if not (math.isfinite(self.focal_length) and self.focal_length > 0):
            raise InvalidInputError(f"invalid focal_length: {self.focal_length}, expected a positive number of pixels", "focal_length")
        pp = tuple(float(v) for v in self.principal_point)
        if len(pp) != 2 or not all(map(math.isfinite, pp)):
            raise InvalidInputError(f"invalid principal_point: {self.principal_point}, expected finite (cx, cy)", "principal_point")
        object.__setattr__(self, "principal_point", pp)
        if not math.isfinite(self.distortion):
            raise InvalidInputError(f"invalid {self.coefficient}: {self.distortion}", self.coefficient)

    @property
    def distortion(self) -> float:
        return getattr(self, self.coefficient)

    @property
    def params(self) -> tuple[float, float, float, float]:
        """COLMAP's parameters of ``model`` in its order (f, cx, cy, k), COLMAP's pixels."""
        cx, cy = to_colmap_pixels(self.principal_point)
        return self.focal_length, float(cx), float(cy), self._colmap_k()

    def pycolmap_camera(self, width: int, height: int):
        """This lens as a ``pycolmap.Camera`` of a ``width`` x ``height`` image."""
        import pycolmap

        return pycolmap.Camera(model=self.model, width=width, height=height, params=list(self.params))

    def _check(self, radii: np.ndarray, limit: float, what: str) -> None:
        if radii.size and radii.max() >= limit:
            raise InvalidInputError(f"invalid {self.coefficient} = {self.distortion}: the distortion folds back {limit:.1f} px from "
                                    f"the principal point, within {what} (up to {radii.max():.1f} px)", self.coefficient)


@dataclass(frozen=True)
class SimpleRadial(_Lens):
    """COLMAP's SIMPLE_RADIAL lens: one focal length, a principal point, k1."""

    k1: float

    model: ClassVar[str] = "SIMPLE_RADIAL"
    coefficient: ClassVar[str] = "k1"

    def _colmap_k(self) -> float:
        return self.k1

    def _folds(self) -> tuple[float, float]:
        """The undistorted and distorted radii (pixels) where d r_d / d r_u = 1 + 3 k1 r_u^2
        reaches 0 (none for k1 >= 0)."""
        if self.k1 >= 0:
            return math.inf, math.inf
        r = self.focal_length / math.sqrt(-3 * self.k1)
        return r, 2 * r / 3

    def _distorted_ratio(self, r_u: np.ndarray) -> np.ndarray:
        return 1 + self.k1 * (r_u / self.focal_length) ** 2

    def _undistorted_ratio(self, r_d: np.ndarray) -> np.ndarray:
        # t = r_u / r_d solves t + a t^3 = 1 with a = k1 |u_d|^2: defined at the centre too.
        a = self.k1 * (r_d / self.focal_length) ** 2
        t = np.ones_like(a)
        for _ in range(_NEWTON_MAX_STEPS):
            step = (t + a * t**3 - 1) / (1 + 3 * a * t**2)
            t -= step
            if np.all(np.abs(step) <= 1e-15):
                break
        return t


@dataclass(frozen=True)
class Division(_Lens):
    """Fitzgibbon's one-parameter division lens: a focal length, a principal point, lam and its
    scale s (pixels; `half_diagonal` of the image in this project's data)."""

    lam: float
    scale: float

    model: ClassVar[str] = "SIMPLE_DIVISION"
    coefficient: ClassVar[str] = "lam"

    def __post_init__(self):
        super().__post_init__()
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise InvalidInputError(f"invalid scale: {self.scale}, expected a positive number of pixels", "scale")

    def _colmap_k(self) -> float:
        return self.lam * (self.focal_length / self.scale) ** 2

    def _folds(self) -> tuple[float, float]:
        """r_u = r_d / (1 + lam r_d^2 / s^2) increases while |lam| r_d^2 < s^2: for lam > 0 it
        turns back at r_u = s / (2 sqrt(lam)), for lam < 0 it runs off to infinity."""
        if self.lam == 0:
            return math.inf, math.inf
        r_d = self.scale / math.sqrt(abs(self.lam))
        return (r_d / 2 if self.lam > 0 else math.inf), r_d

    def _distorted_ratio(self, r_u: np.ndarray) -> np.ndarray:
        # The root of lam r_u rho^2 - rho + r_u = 0 (rho = r_d / s) that tends to r_u as lam -> 0,
        # written without dividing by lam.
        return 2 / (1 + np.sqrt(1 - 4 * self.lam * (r_u / self.scale) ** 2))

    def _undistorted_ratio(self, r_d: np.ndarray) -> np.ndarray:
        return 1 / (1 + self.lam * (r_d / self.scale) ** 2)


def distort_points(points, camera: _Lens) -> np.ndarray:
    """(N, 2) pixels of an undistorted image (the pinhole camera with ``camera``'s focal length
    and principal point) -> where ``camera`` images them."""
    return _moved(points, camera, "points", distort=True)


def undistort_points(points, camera: _Lens) -> np.ndarray:
    """(N, 2) pixels of ``camera``'s image -> where the pinhole camera with its focal length and
    principal point images them; the inverse of `distort_points`."""
    return _moved(points, camera, "points", distort=False)


def _moved(points, camera: _Lens, what: str, *, distort: bool) -> np.ndarray:
    p = as_points(points, "points")
    c = np.asarray(camera.principal_point)
    d = p - c
    r = np.hypot(d[:, 0], d[:, 1])
    fold_u, fold_d = camera._folds()
    camera._check(r, fold_u if distort else fold_d, what)
    ratio = camera._distorted_ratio(r) if distort else camera._undistorted_ratio(r)
    return c + d * ratio[:, None]


def warp(image, K, camera: _Lens) -> tuple[np.ndarray, np.ndarray]:
    """The image ``camera`` takes from the pose of the pinhole camera ``K`` (3 x 3, threeview
    pixels; fx and fy may differ) that took ``image`` (H x W or H x W x 3), of the same size and
    dtype, and its mask (H x W uint8): 0 where the pixel's source falls outside ``image`` (the
    pixel is then 0), 1 elsewhere.

    Each output pixel is undistorted through ``camera`` to its ray and projected by ``K``
    (`undistort_points`, so the truth is the points' own functions), then sampled by
    ``cv2.remap`` with Lanczos interpolation (8 x 8): bilinear interpolation blurs by an amount
    that depends on the source's sub-pixel phase, which a warp varies across the image, so the
    sharpness would vary in a pattern tied to the distortion; Lanczos keeps it nearly uniform
    (its overshoot is saturated to the uint8 range), and of OpenCV's bilinear, bicubic and
    Lanczos it put warped dots closest to `distort_points`' positions. OpenCV quantises the
    source positions to 1/32 px (its interpolation tables), 1/64 px of error at most."""
    import cv2

    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InvalidInputError(f"invalid image: expected (H, W) or (H, W, 3), got shape {img.shape}", "image")
    K = as_matrix3(K, "K")
    h, w = img.shape[:2]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pixels = np.column_stack([xs.ravel(), ys.ravel()])
    rays = (_moved(pixels, camera, f"the {w} x {h} image", distort=False) - camera.principal_point) / camera.focal_length
    src = np.column_stack([rays, np.ones(len(rays))]) @ K.T
    src = src[:, :2] / src[:, 2:]
    inside = (src >= 0).all(1) & (src[:, 0] <= w - 1) & (src[:, 1] <= h - 1)
    maps = src.reshape(h, w, 2).astype(np.float32)
    out = cv2.remap(img, maps[..., 0], maps[..., 1], cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REPLICATE)
    mask = inside.reshape(h, w).astype(np.uint8)
    out[mask == 0] = 0
    return out, mask
