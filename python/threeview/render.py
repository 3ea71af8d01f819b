"""Rendered images of a textured synthetic scene with known cameras, for ``threeview demo`` and
the image-pipeline tests: a floor and two walls (a room's corner) covered with procedural
textures, seen by three pinhole cameras.

Each textured plane maps to each image by the homography ``K [s R U, s R V, R O + t]`` (texture
pixel -> image pixel for the plane ``O + u U + v V``), warped with OpenCV; per pixel the nearest
plane wins (a depth buffer computed from the plane equations). Images are rendered at twice the
resolution and averaged down, which anti-aliases the edges SIFT would otherwise latch onto.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .synthetic import TrueCamera, look_at, relative_truth
from .views import image_centres

SUPERSAMPLING = 2


@dataclass(frozen=True)
class TexturedPlane:
    """The rectangle ``origin + u axis_u + v axis_v``, 0 <= u, v <= ``extent`` (world units),
    covered by ``texture`` (H x W x 3 BGR, texture pixel (a, b) at u = a extent[0] / W)."""

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    extent: tuple[float, float]
    texture: np.ndarray

    def homography(self, camera: TrueCamera, scale: float = 1.0) -> np.ndarray:
        """Texture pixels -> image pixels (of an image ``scale`` times the camera's size)."""
        th, tw = self.texture.shape[:2]
        su, sv = self.extent[0] / tw, self.extent[1] / th
        M = np.column_stack([su * camera.R @ self.axis_u, sv * camera.R @ self.axis_v, camera.R @ self.origin + camera.t])
        S = np.diag([scale, scale, 1.0])
        # Texture pixel centres at integers as in the image: shift by half a pixel both ways.
        half = np.array([[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]])
        unhalf = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])
        return unhalf @ S @ half @ camera.K @ M @ half

    def corners(self) -> np.ndarray:
        """The rectangle's four corners (4, 3), world."""
        u, v = self.extent[0] * self.axis_u, self.extent[1] * self.axis_v
        return self.origin + np.array([np.zeros(3), u, u + v, v])

    def may_be_seen(self, camera: TrueCamera, image_size: tuple[int, int]) -> bool:
        """False only when the rectangle is certainly outside the image: all of it behind the
        camera, or in front of it with its projected corners' box outside the image (a convex
        quadrilateral lies inside its corners' box)."""
        z = (self.corners() @ camera.R.T + camera.t) @ camera.K.T
        if np.all(z[:, 2] <= 0):
            return False
        if np.any(z[:, 2] <= 0):
            return True
        x = z[:, :2] / z[:, 2:]
        w, h = image_size
        return not (x[:, 0].max() < -1 or x[:, 0].min() > w or x[:, 1].max() < -1 or x[:, 1].min() > h)

    def depth(self, camera: TrueCamera, pixels: np.ndarray) -> np.ndarray:
        """Depth (camera z) of the plane along the rays of (N, 2) pixels; inf where the ray
        misses the plane or meets it behind the camera."""
        n = camera.R @ np.cross(self.axis_u, self.axis_v)
        d = n @ (camera.R @ self.origin + camera.t)
        rays = np.c_[pixels, np.ones(len(pixels))] @ np.linalg.inv(camera.K).T
        with np.errstate(divide="ignore", invalid="ignore"):
            z = d / (rays @ n)
        return np.where(np.isfinite(z) & (z > 0), z, np.inf)


def procedural_texture(rng: np.random.Generator, size: tuple[int, int] = (1024, 1024), blobs: int = 900) -> np.ndarray:
    """A texture rich in distinctive corners and blobs: smooth colour noise under random filled
    ellipses, rectangles and lines of random colours and sizes (BGR uint8)."""
    import cv2

    w, h = size
    base = rng.uniform(60, 200, size=(h // 32, w // 32, 3)).astype(np.float32)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(blobs):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.integers(4, 40))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.ellipse(img, (x, y), (r, int(rng.integers(3, r + 4))), float(rng.uniform(0, 180)), 0, 360, colour, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + r, y + int(rng.integers(3, 40))), colour, -1, cv2.LINE_AA)
        else:
            cv2.line(img, (x, y), (x + int(rng.integers(-60, 60)), y + int(rng.integers(-60, 60))), colour, int(rng.integers(1, 5)), cv2.LINE_AA)
    return img


def render(planes, camera: TrueCamera, image_size: tuple[int, int], background: int = 40) -> np.ndarray:
    """The image of ``planes`` seen by ``camera`` (BGR uint8, ``image_size`` = (w, h))."""
    import cv2

    w, h = image_size
    s = SUPERSAMPLING
    W, H = w * s, h * s
    out = np.full((H, W, 3), background, np.float32)
    best = np.full((H, W), np.inf)
    ys, xs = np.mgrid[0:H, 0:W]
    # Supersampled pixel -> camera pixel: x = (X + 0.5) / s - 0.5.
    pixels = np.c_[xs.ravel(), ys.ravel()].astype(np.float64)
    pixels = (pixels + 0.5) / s - 0.5
    for plane in planes:
        if not plane.may_be_seen(camera, image_size):  # a large scene's planes are mostly out of view
            continue
        Hm = plane.homography(camera, s)
        tex = plane.texture.astype(np.float32)
        warped = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(-1, -1, -1))
        inside = np.flatnonzero(warped[:, :, 0].ravel() >= 0)
        z = plane.depth(camera, pixels[inside])  # only where the plane's texture lands
        nearer = z < best.ravel()[inside]
        win = inside[nearer]
        out.reshape(-1, 3)[win] = warped.reshape(-1, 3)[win]
        best.ravel()[win] = z[nearer]
    return cv2.resize(out, (w, h), interpolation=cv2.INTER_AREA).round().clip(0, 255).astype(np.uint8)


@dataclass(frozen=True)
class RenderedScene:
    images: tuple[np.ndarray, np.ndarray, np.ndarray]
    cameras: tuple[TrueCamera, TrueCamera, TrueCamera]
    image_size: tuple[int, int]
    planes: tuple[TexturedPlane, ...]

    def relative_truth(self):
        """Rotations (cam_from_world with camera 0 the world), centres with |C1| = 1, focal lengths."""
        return relative_truth(self.cameras)


def render_noisy(planes, cameras, image_size, noise: float, rng) -> list[np.ndarray]:
    """Each camera's view of the planes with Gaussian grey-level noise, as uint8 images."""
    images = []
    for cam in cameras:
        img = render(planes, cam, image_size).astype(np.float32)
        img += rng.normal(scale=noise, size=img.shape)
        images.append(img.round().clip(0, 255).astype(np.uint8))
    return images


def corner_scene(
    seed: int = 0,
    image_size: tuple[int, int] = (1024, 768),
    focal_lengths=(900.0, 1050.0, 1200.0),
    noise: float = 1.5,
) -> RenderedScene:
    """Three views of a room's corner (floor, back and left wall, ~4 x 3 x 4 units). Cameras 0
    and 2 fixate the same point, so that pair has no two-view focal lengths (the paper's case);
    camera 1 looks slightly aside. ``noise`` is the grey-level noise added to each image."""
    rng = np.random.default_rng(seed)
    w, h = image_size
    planes = (
        TexturedPlane(np.array([-2.0, -2.0, 4.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), (4.5, 3.5), procedural_texture(rng)),
        TexturedPlane(np.array([-2.0, -2.0, 0.0]), np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), (4.0, 3.5), procedural_texture(rng)),
        TexturedPlane(np.array([-2.0, 1.5, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), (4.5, 4.0), procedural_texture(rng)),
    )
    fixation = np.array([-0.6, 0.2, 3.0])
    centres = [np.array([-0.9, -0.4, -2.6]), np.array([0.1, -0.7, -2.9]), np.array([0.6, -0.2, -2.5])]
    targets = [fixation, fixation + np.array([0.35, -0.2, 0.0]), fixation]
    pp = image_centres([(w, h)])[0]
    cameras = []
    for f, c, target, roll in zip(focal_lengths, centres, targets, (0.02, -0.05, 0.04)):
        R = look_at(c, target, roll)
        K = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])
        cameras.append(TrueCamera(K, R, -R @ c))
    images = render_noisy(planes, cameras, image_size, noise, rng)
    return RenderedScene(tuple(images), tuple(cameras), (w, h), planes)  # type: ignore[arg-type]
