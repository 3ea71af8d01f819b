"""Median time of one three-view decomposition called from Python, beside the peer
poselib.focals_from_fundamental (two-view focal lengths from one F) timed in the same run.

Data: random scenes with three different focal lengths, 100 matches per pair with 0.5 px
noise, F from the normalised 8-point method (threeview.fundamental_8point); and exact F.
Run: `make bench` (or .venv/bin/python bench/bench_decompose.py).
"""

from __future__ import annotations

import time

import numpy as np

import threeview
from threeview.synthetic import random_scene

PAIRS = ((0, 1), (0, 2), (1, 2))


def problems(sigma: float, n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        scene = random_scene(rng, n_points=100)
        m = [scene.matches(i, j, sigma, rng) for i, j in PAIRS]
        Fs = [threeview.fundamental_8point(a, b) if sigma > 0 else scene.fundamental(i, j) for (i, j), (a, b) in zip(PAIRS, m)]
        try:
            threeview.decompose(*Fs, *m, image_size=scene.image_size)
        except threeview.ThreeViewError:
            continue
        out.append((scene, Fs, m))
    return out


def _real_two_view(p) -> bool:
    try:
        threeview.two_view_focal_lengths(p[1][0], image_size=p[0].image_size)
        return True
    except threeview.ThreeViewError:
        return False


def median_us(fn, items, reps: int = 20) -> float:
    times = []
    for it in items:
        t = time.perf_counter()
        for _ in range(reps):
            fn(it)
        times.append((time.perf_counter() - t) / reps * 1e6)
    return float(np.median(times))


def main() -> None:
    import poselib

    for label, sigma in (("exact F", 0.0), ("noisy F (0.5 px, 8-point)", 0.5)):
        ps = problems(sigma, 300)
        ours = median_us(lambda p: threeview.decompose(*p[1], *p[2], image_size=p[0].image_size), ps)
        pp = np.array([511.5, 383.5])
        ok = [p for p in ps if _real_two_view(p)]
        bougnoux = median_us(lambda p: threeview.two_view_focal_lengths(p[1][0], image_size=p[0].image_size), ok)
        peer = median_us(lambda p: poselib.focals_from_fundamental(p[1][0], pp, pp), ok)
        print(f"python, {label}, 100 matches/pair, {len(ps)} problems:")
        print(f"  threeview.decompose (3 focal lengths + motion): median {ours:7.2f} us")
        print(f"  threeview.two_view_focal_lengths (one F)      : median {bougnoux:7.2f} us")
        print(f"  poselib.focals_from_fundamental (one F, peer) : median {peer:7.2f} us")
        print(f"  ratio decompose / poselib one-F focal         : {ours / peer:7.1f}x")


if __name__ == "__main__":
    main()
