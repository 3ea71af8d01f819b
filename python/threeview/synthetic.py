"""Synthetic three-view scenes with known truth (numpy only, independent of the Rust core, so
tests compare the core against a separate implementation of the conventions)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .views import image_centres


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def look_at(centre: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """``cam_from_world`` rotation of a camera at ``centre`` whose optical axis passes through
    ``target`` (x right, y down, z forward)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x0 = np.cross(helper, z)
    x0 /= np.linalg.norm(x0)
    y0 = np.cross(z, x0)
    x = np.cos(roll) * x0 + np.sin(roll) * y0
    y = np.cross(z, x)
    return np.stack([x, y, z])


@dataclass(frozen=True)
class TrueCamera:
    K: np.ndarray
    R: np.ndarray  # cam_from_world
    t: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    @property
    def focal_length(self) -> float:
        return float(self.K[0, 0])


@dataclass(frozen=True)
class Scene:
    cameras: tuple[TrueCamera, TrueCamera, TrueCamera]
    points: np.ndarray  # (N, 3) world
    image_size: tuple[int, int]

    def project(self, i: int, X: np.ndarray | None = None) -> np.ndarray:
        X = self.points if X is None else X
        c = self.cameras[i]
        p = (c.K @ (c.R @ X.T + c.t[:, None])).T
        return np.ascontiguousarray(p[:, :2] / p[:, 2:3])

    def fundamental(self, i: int, j: int) -> np.ndarray:
        """``F_ij`` with ``x_j^T F_ij x_i = 0`` (OpenCV's ``findFundamentalMat(pts_i, pts_j)``)."""
        a, b = self.cameras[i], self.cameras[j]
        R = b.R @ a.R.T
        t = b.t - R @ a.t
        F = np.linalg.inv(b.K).T @ skew(t) @ R @ np.linalg.inv(a.K)
        return F / np.linalg.norm(F)

    def matches(self, i: int, j: int, sigma: float = 0.0, rng: np.random.Generator | None = None):
        a, b = self.project(i), self.project(j)
        if sigma > 0:
            rng = rng if rng is not None else np.random.default_rng()
            a = a + rng.normal(scale=sigma, size=a.shape)
            b = b + rng.normal(scale=sigma, size=b.shape)
        return a, b

    def relative_truth(self):
        """Truth in threeview's output convention: camera 0 the world frame, ``|C1| = 1``.
        Returns (rotations cam_from_world, centres, focal lengths)."""
        return relative_truth(self.cameras)


def relative_truth(cameras):
    """Rotations (cam_from_world, camera 0 the world frame), centres scaled to ``|C1| = 1`` and
    focal lengths of true cameras: what threeview's output is compared with."""
    c0 = cameras[0]
    centres = np.array([c0.R @ (c.centre - c0.centre) for c in cameras])
    centres /= np.linalg.norm(centres[1])
    rots = np.array([c.R @ c0.R.T for c in cameras])
    return rots, centres, np.array([c.focal_length for c in cameras])


def random_scene(
    rng: np.random.Generator,
    *,
    image_size: tuple[int, int] = (1024, 768),
    focal_lengths=None,
    n_points: int = 80,
    spread: float = 0.6,
    aim_offset: float = 0.35,
    fixate: tuple[int, ...] = (),
) -> Scene:
    """Three cameras around a point cloud of radius ~1. ``focal_lengths`` default to random
    values in [0.5, 2] x max(w, h); cameras in ``fixate`` aim exactly at the cloud's centre (two
    or more of them form a fixating set), the others at random offsets of size ``aim_offset``."""
    w, h = image_size
    size = max(w, h)
    pp = image_centres([(w, h)])[0]
    if focal_lengths is None:
        focal_lengths = rng.uniform(0.5, 2.0, size=3) * size
    cams = []
    for i in range(3):
        f = float(focal_lengths[i])
        while True:
            v = rng.normal(size=3)
            v /= np.linalg.norm(v)
            if np.arccos(np.clip(-v[2], -1, 1)) <= spread:
                break
        centre = v * rng.uniform(3.0, 5.0) * max(f / size, 0.7)
        target = np.zeros(3) if i in fixate else rng.normal(size=3) * aim_offset / np.sqrt(3)
        R = look_at(centre, target, rng.uniform(-0.3, 0.3))
        K = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])
        cams.append(TrueCamera(K, R, -R @ centre))
    points = rng.uniform(-0.8, 0.8, size=(n_points, 3))
    return Scene(tuple(cams), points, (w, h))  # type: ignore[arg-type]


def rotation_angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    """Angle of A B^T in degrees, by atan2 (arccos of the trace loses half the digits near 0)."""
    M = A @ B.T
    s = 0.5 * np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    c = 0.5 * (np.trace(M) - 1.0)
    return float(np.degrees(np.arctan2(s, c)))
