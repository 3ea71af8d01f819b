"""Descriptor matching time: threeview's matcher (``threeview::matching`` in the core: exact mutual
nearest neighbours + ratio test) against OpenCV's brute-force matcher doing the same job, and OpenCV's FLANN kd-tree
matcher (approximate) as a faster peer, in one run on SIFT from two Strecha fountain-P11 images
at 1536 px, at the default density and at the dense setting.
Writes the section "matching" of docs/benchmarks.md (bench/record.py; --no-write: print only).
Run: .venv/bin/python bench/bench_matching.py [DATA_DIR] [--no-write]"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2

from threeview.matching import mutual_ratio_matches
from threeview.features import detect

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import Figure, best, record  # noqa: E402

ARGS = [a for a in sys.argv[1:] if not a.startswith("--")]
DATA = Path(ARGS[0] if ARGS else Path(__file__).resolve().parents[2] / "shared" / "data")
RATIO = 0.8


def opencv_mutual(matcher, a, b):
    fwd = matcher.knnMatch(a, b, k=2)
    back = {m.queryIdx: m.trainIdx for m in matcher.match(b, a)}
    return {(m.queryIdx, m.trainIdx) for p in fwd if len(p) == 2 for m, n in [p]
            if m.distance < RATIO * n.distance and back.get(m.trainIdx) == m.queryIdx}


def main() -> None:
    scene = DATA / "strecha" / "fountain-P11" / "images"
    images = [cv2.imread(str(scene / f"000{i}.jpg")) for i in (0, 1)]
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    rows, figs = [], []
    for label, n, ct in (("8,000 at contrast 0.04", 8000, 0.04), ("12,000 at contrast 0.02 (default)", 12000, 0.02)):
        a, b = (detect(img, n_features=n, contrast_threshold=ct).descriptors for img in images)
        t_ours, ours = best(lambda: set(map(tuple, mutual_ratio_matches(a, b, RATIO).tolist())), 3)
        t_bf, bf = best(lambda: opencv_mutual(cv2.BFMatcher(cv2.NORM_L2), a, b), 1)
        t_fl, fl = best(lambda: opencv_mutual(flann, a, b), 3)
        assert ours == bf, "threeview's matcher must return the brute-force matches"
        rows.append(f"| {label} | {len(a)} x {len(b)} | {t_ours:.3f} s, {len(ours)} matches | {t_bf:.2f} s ({t_bf / t_ours:.1f}x), same matches "
                    f"| {t_fl:.2f} s ({t_fl / t_ours:.1f}x), {len(fl & ours) / len(ours):.1%} of the exact ones |")
        key = "default" if n == 12000 else "sparse"
        figs += [Figure(f"matching.{key}_s", f"threeview, {label}", t_ours, "s", 0.15 if n == 12000 else None),
                 Figure(f"matching.{key}_bf_ratio", f"OpenCV brute force / threeview, {label}", t_bf / t_ours, "x", better="higher")]
    body = ("SIFT of fountain-P11 images 0 and 1 at 1536 px, mutual nearest neighbours with Lowe's ratio 0.8, best of 3 runs "
            "(OpenCV brute force one run). The script asserts that the two exact matchers return the same set; OpenCV's "
            "FLANN kd-tree matcher (4 trees, 64 checks) is the approximate peer. Target: issue 15's 0.15 s per pair.\n\n"
            "| setting | descriptors | threeview | OpenCV brute force | OpenCV FLANN |\n|---|---|---|---|---|\n" + "\n".join(rows))
    record("matching", "bench/bench_matching.py", figs, body, write="--no-write" not in sys.argv)

if __name__ == "__main__":
    main()
