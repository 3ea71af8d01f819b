"""Readers of the test data sets (Strecha multi-view scenes) and a plain SIFT matcher for
them. The data are read from where they are (``../shared/data`` in this repository's layout);
nothing is copied."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .matching import mutual_ratio_matches
from .synthetic import skew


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
    """SIFT keypoints (OpenCV) matched by mutual nearest neighbours with Lowe's ratio test.
    Returns (points1, points2) in pixels."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=n_features)
    k1, d1 = sift.detectAndCompute(img1, None)
    k2, d2 = sift.detectAndCompute(img2, None)
    if d1 is None or d2 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pairs = mutual_ratio_matches(d1, d2, ratio)
    p1 = np.array([k1[i].pt for i, _ in pairs], dtype=np.float64).reshape(-1, 2)
    p2 = np.array([k2[j].pt for _, j in pairs], dtype=np.float64).reshape(-1, 2)
    return p1, p2
