"""Real data: threeview.find_fundamental beside cv2.findFundamentalMat (USAC_MAGSAC) and
poselib.estimate_fundamental on SIFT matches of neighbouring Strecha images, in one run.

Reported per pair: inliers, mean Sampson distance of the inliers (px), the epipolar error
against the ground truth (mean symmetric epipolar distance, under the estimated F, of point
pairs that satisfy the ground-truth F exactly, spread over the images), and the time. Images are read at half
resolution (1536 x 1024); all pixel figures are at that resolution.
Run: .venv/bin/python bench/compare_fundamental_real.py [DATA_DIR]
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

import threeview
from threeview.datasets import fundamental_from_cameras, read_strecha_camera, sift_matches

SCALE = 0.5


def sampson(F, a, b):
    x = np.c_[a, np.ones(len(a))]
    y = np.c_[b, np.ones(len(b))]
    Fx = x @ F.T
    Fty = y @ F
    e = np.sum(y * Fx, axis=1)
    return np.abs(e) / np.sqrt(Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Fty[:, 0] ** 2 + Fty[:, 1] ** 2)


def epipolar_error_vs_truth(F, F_gt, size) -> float:
    """Mean symmetric epipolar distance, under F, of point pairs that satisfy F_gt exactly: a
    grid of points in image 1 and points spread along their ground-truth epipolar lines in
    image 2 (inside the image). Independent of the matches' own noise."""
    w, h = size
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 16), np.linspace(0, h - 1, 12))
    x = np.c_[gx.ravel(), gy.ravel(), np.ones(gx.size)]
    pairs = []
    for p, l in zip(x, x @ F_gt.T):
        if abs(l[1]) > abs(l[0]):  # y = -(a x + c) / b along the line
            xs = np.linspace(0, w - 1, 9)
            ys = -(l[0] * xs + l[2]) / l[1]
        else:
            ys = np.linspace(0, h - 1, 9)
            xs = -(l[1] * ys + l[2]) / l[0]
        ok = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
        pairs += [(p, np.array([u, v, 1.0])) for u, v in zip(xs[ok], ys[ok])]
    a = np.array([p for p, _ in pairs])
    b = np.array([q for _, q in pairs])
    l2 = a @ F.T
    l1 = b @ F
    e = np.abs(np.sum(b * l2, axis=1))
    return float(np.mean(0.5 * (e / np.hypot(l2[:, 0], l2[:, 1]) + e / np.hypot(l1[:, 0], l1[:, 1]))))


def load(scene: Path, name: str):
    import cv2

    img = cv2.imread(str(scene / "images" / name), cv2.IMREAD_GRAYSCALE)
    img = cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
    return img, read_strecha_camera(scene / "cameras" / f"{name}.camera", SCALE)


def methods(threshold: float):
    import cv2
    import poselib

    def ours(a, b):
        F, mask, _ = threeview.find_fundamental(a, b, threshold, 0.999, 10000)
        return F, mask

    def ours_rf(a, b):
        F, mask, _ = threeview.find_fundamental(a, b, threshold, 0.999, 10000, real_focal_check=True, image_size=(1536, 1024))
        return F, mask

    def opencv(a, b):
        F, mask = cv2.findFundamentalMat(a, b, cv2.USAC_MAGSAC, threshold, 0.999, 10000)
        return F, mask.ravel().astype(bool)

    def plib(a, b):
        F, info = poselib.estimate_fundamental(a, b, {"max_epipolar_error": threshold, "success_prob": 0.999, "max_iterations": 10000})
        return F, np.array(info["inliers"], dtype=bool)

    return {"threeview": ours, "threeview+realfocal": ours_rf, "cv2 USAC_MAGSAC": opencv, "poselib": plib}


def main(root: Path) -> None:
    threshold = 1.0
    rows = []
    for scene_name, pairs in (("fountain-P11", [(0, 1), (4, 5), (8, 9)]), ("Herz-Jesus-P8", [(0, 1), (3, 4), (6, 7)])):
        scene = root / "strecha" / scene_name
        if not scene.exists():
            print(f"skipping {scene_name}: {scene} not found")
            continue
        for i, j in pairs:
            (im1, c1), (im2, c2) = load(scene, f"{i:04d}.jpg"), load(scene, f"{j:04d}.jpg")
            a, b = sift_matches(im1, im2)
            F_gt = fundamental_from_cameras(c1, c2)
            for name, fn in methods(threshold).items():
                t = time.perf_counter()
                F, mask = fn(a, b)
                dt = (time.perf_counter() - t) * 1e3
                rows.append((scene_name, f"{i}-{j}", name, len(a), int(mask.sum()), float(np.mean(sampson(F, a[mask], b[mask]))),
                             epipolar_error_vs_truth(F / np.linalg.norm(F), F_gt, c1.size), dt))
    print(f"{'scene':<14} {'pair':<5} {'method':<20} {'matches':>7} {'inliers':>7} {'sampson':>8} {'GT err':>8} {'ms':>8}")
    for r in rows:
        print(f"{r[0]:<14} {r[1]:<5} {r[2]:<20} {r[3]:>7} {r[4]:>7} {r[5]:>8.3f} {r[6]:>8.3f} {r[7]:>8.1f}")
    names = list(dict.fromkeys(r[2] for r in rows))
    print("\nmedians over the pairs:")
    for n in names:
        sel = [r for r in rows if r[2] == n]
        print(f"  {n:<20} inliers {np.median([r[4] for r in sel]):7.0f}  GT err {np.median([r[6] for r in sel]):.3f} px  time {np.median([r[7] for r in sel]):7.1f} ms")


if __name__ == "__main__":
    default = os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(default))
