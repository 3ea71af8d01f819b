"""Points per second of optimal correction + triangulation from Python, beside the peer
cv2.correctMatches (two-view Hartley-Sturm correction only, no triangulation) in the same run,
and the cost the Python call adds over the Rust core (`cargo bench --bench points`).
Run: `make bench`."""

from __future__ import annotations

import time

import numpy as np

import threeview
from threeview.synthetic import random_scene


def best_of(fn, reps=3) -> float:
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    import cv2

    rng = np.random.default_rng(3)
    scene = random_scene(rng, n_points=100_000)
    obs = np.stack([scene.project(i) + rng.normal(size=(len(scene.points), 2)) for i in range(3)], axis=1)
    res = threeview.decompose(*[scene.fundamental(i, j) for i, j in ((0, 1), (0, 2), (1, 2))],
                              *[scene.matches(i, j) for i, j in ((0, 1), (0, 2), (1, 2))], image_size=scene.image_size)
    n = len(obs)
    two = obs.copy()
    two[:, 2] = np.nan
    cams = res.cameras
    R = cams[1].R @ cams[0].R.T
    t = cams[1].t - R @ cams[0].t
    F = np.linalg.inv(cams[1].K).T @ np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R @ np.linalg.inv(cams[0].K)
    print(f"python, {n} points, best of 3:")
    for label, o in (("three-view", obs), ("two-view", two)):
        for parallel in (False, True):
            for unc in (False, True):
                s = best_of(lambda: threeview.triangulate(res, o, parallel=parallel, uncorrected_error=unc))
                mode = "all cores" if parallel else "1 thread"
                extra = " + uncorrected error" if unc else ""
                print(f"  threeview.triangulate {label}{extra}, {mode}: {n / s / 1e6:6.2f} M points/s")
    a, b = obs[None, :, 0].copy(), obs[None, :, 1].copy()
    s = best_of(lambda: cv2.correctMatches(F, a, b))
    print(f"  cv2.correctMatches (two-view correction only, peer): {n / s / 1e6:6.2f} M points/s")


if __name__ == "__main__":
    main()
