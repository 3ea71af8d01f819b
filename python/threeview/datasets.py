"""Readers of the test data sets (Strecha multi-view scenes) and their SIFT matches (the
feature stage, ``threeview.features``). The data are read from where they are
(``../shared/data`` in this repository's layout); nothing is copied."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .features import detect, match
from .synthetic import skew

#: OpenCV's default SIFT contrast threshold.
OPENCV_CONTRAST_THRESHOLD = 0.04


class StrechaCamera(NamedTuple):
    K: np.ndarray
    R: np.ndarray  # cam_from_world
    t: np.ndarray
    size: tuple[int, int]


def read_strecha_camera(path: Path, scale: float = 1.0) -> StrechaCamera:
    """One ``NNNN.jpg.camera`` file: K, distortion, R (camera-to-world), C, size. ``scale``
    resizes the intrinsics for an image resized by that factor (pixel centres at integers)."""
    rows = [list(map(float, line.split())) for line in Path(path).read_text().split("\n") if line.strip()]
    K = np.array(rows[0:3])
    R_wc = np.array(rows[4:7])
    C = np.array(rows[7])
    w, h = int(rows[8][0]), int(rows[8][1])
    S = np.array([[scale, 0, 0.5 * scale - 0.5], [0, scale, 0.5 * scale - 0.5], [0, 0, 1]])
    R = R_wc.T
    return StrechaCamera(S @ K, R, -R @ C, (round(w * scale), round(h * scale)))


def fundamental_from_cameras(a: StrechaCamera, b: StrechaCamera) -> np.ndarray:
    """Ground-truth F with ``x_b^T F x_a = 0``."""
    R = b.R @ a.R.T
    t = b.t - R @ a.t
    F = np.linalg.inv(b.K).T @ skew(t) @ R @ np.linalg.inv(a.K)
    return F / np.linalg.norm(F)


def sift_matches(img1: np.ndarray, img2: np.ndarray, n_features: int = 8000, ratio: float = 0.8):
    """The feature stage at full size with OpenCV's default contrast threshold (the settings the
    real-data checks were measured with): keypoints matched by mutual nearest neighbours with
    Lowe's ratio test. Returns (points1, points2) in pixels."""
    a, b = (detect(img, n_features=n_features, max_size=None, contrast_threshold=OPENCV_CONTRAST_THRESHOLD) for img in (img1, img2))
    m = match(a, b, ratio)
    return a.keypoints[m[:, 0]], b.keypoints[m[:, 1]]
