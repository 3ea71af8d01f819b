"""Why bundle adjustment stops without converging on the sinus endoscopy triplets: per triplet
(the triplets of bench/eval_endoscopy.py: (i, i+s, i+2s)), the initialisation of
``threeview reconstruct --mask --clahe`` (pipeline.reconstruct with the eroded mask), then
bundle adjustment with the default options and with variants: a larger iteration bound, COLMAP's
own tolerances, and the focal lengths held at the initialisation's. Prints one row per triplet
and variant: termination, iterations, RMS before -> after, the focal lengths, whether the
initial cameras were kept (divergence), and the focal error against the true 677.17 px.

Run: nice -n 10 .venv/bin/python bench/ba_endoscopy.py [DATA_DIR] [--triplets N] [--prior F]
"""

from __future__ import annotations

import datetime
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from threeview import pipeline
from threeview.errors import ThreeViewError
from threeview.refine import RefineOptions, bundle_adjust

F_TRUE = 677.171
VARIANTS = {
    "default (100 it.)": RefineOptions(),
    "1000 iterations": RefineOptions(max_iterations=1000),
    "focal held": RefineOptions(refine_focal_length=False),
}


def main(argv) -> int:
    import cv2

    args = [a for k, a in enumerate(argv) if not a.startswith("--") and (k == 0 or argv[k - 1] not in ("--triplets", "--prior"))]
    root = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "shared" / "data"
    n_triplets = int(argv[argv.index("--triplets") + 1]) if "--triplets" in argv else 12
    prior = float(argv[argv.index("--prior") + 1]) if "--prior" in argv else None
    folder = root / "endoscopy-sinus"
    images = sorted((folder / "images").glob("*.jpg"))
    mask = cv2.imread(str(folder / "mask.bmp"), cv2.IMREAD_GRAYSCALE)
    mask = cv2.erode((mask > 0).astype(np.uint8), np.ones((11, 11), np.uint8))
    triplets = [(i, i + s, i + 2 * s) for s in range(1, 7) for i in range(len(images) - 2 * s)]
    picked = [triplets[k] for k in np.linspace(0, len(triplets) - 1, n_triplets).round().astype(int)]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(f"bench/ba_endoscopy.py, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, commit {commit}, "
          f"focal prior {prior}")
    print("| triplet | variant | termination | iterations | RMS px before -> after | focal lengths | max focal error | kept initial | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for tri in picked:
        try:
            rec = pipeline.reconstruct([images[k] for k in tri], masks=mask, clahe=True, focal_prior=prior)
        except ThreeViewError as exc:
            print(f"| {tri} | initialisation | {type(exc).__name__}: {exc} | | | | | | |")
            continue
        init_err = max(abs(c.focal_length / F_TRUE - 1) for c in rec.points.cameras)
        print(f"| {tri} | initial | | | | {', '.join(f'{c.focal_length:.0f}' for c in rec.points.cameras)} | {100 * init_err:.0f} % | | |")
        for name, options in VARIANTS.items():
            start = time.perf_counter()
            try:
                r = bundle_adjust(rec.points, rec.keypoints, rec.image_sizes, options)
            except ThreeViewError as exc:
                print(f"| {tri} | {name} | {type(exc).__name__}: {exc} | | | | | | |")
                continue
            err = max(abs(c.focal_length / F_TRUE - 1) for c in r.cameras)
            print(f"| {tri} | {name} | {r.termination} | {r.iterations} | {r.initial_rms_px:.2f} -> {r.final_rms_px:.2f} | "
                  f"{', '.join(f'{c.focal_length:.0f}' for c in r.cameras)} | {100 * err:.0f} % | {r.kept_initial} | "
                  f"{time.perf_counter() - start:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
