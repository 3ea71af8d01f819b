"""Descriptor matching time: threeview's BLAS matcher (exact mutual nearest neighbours + ratio
test) against OpenCV's brute-force matcher doing the same job, and OpenCV's FLANN kd-tree
matcher (approximate) as a faster peer, in one run on SIFT from two Strecha fountain-P11 images
at 1536 px, at the default density and at the dense setting.
Run: .venv/bin/python bench/bench_matching.py [DATA_DIR]"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

from threeview.matching import mutual_ratio_matches
from threeview.pipeline import detect

DATA = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "data")
RATIO = 0.8


def opencv_mutual(matcher, a, b):
    fwd = matcher.knnMatch(a, b, k=2)
    back = {m.queryIdx: m.trainIdx for m in matcher.match(b, a)}
    return {(m.queryIdx, m.trainIdx) for p in fwd if len(p) == 2 for m, n in [p]
            if m.distance < RATIO * n.distance and back.get(m.trainIdx) == m.queryIdx}


def best_of(fn, reps=3):
    best, out = np.inf, None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    scene = DATA / "strecha" / "fountain-P11" / "images"
    images = [cv2.imread(str(scene / f"000{i}.jpg")) for i in (0, 1)]
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    print("setting            | features  | threeview BLAS      | OpenCV brute force       | OpenCV FLANN (approx.)")
    for label, n, ct in (("default", 8000, 0.04), ("dense", 12000, 0.02)):
        a, b = (detect(img, n_features=n, contrast_threshold=ct).descriptors for img in images)
        t_ours, ours = best_of(lambda: set(map(tuple, mutual_ratio_matches(a, b, RATIO).tolist())))
        t_bf, bf = best_of(lambda: opencv_mutual(cv2.BFMatcher(cv2.NORM_L2), a, b), reps=1)
        t_fl, fl = best_of(lambda: opencv_mutual(flann, a, b))
        assert ours == bf, "the BLAS matcher must return the brute-force matches"
        print(f"{label:18} | {len(a):5}x{len(b):5} | {t_ours:5.2f} s {len(ours):5} m   | {t_bf:5.2f} s ({t_bf / t_ours:4.1f}x) same  "
              f"| {t_fl:5.2f} s ({t_fl / t_ours:4.1f}x) {len(fl & ours) / len(ours):5.1%} of exact")


if __name__ == "__main__":
    main()
