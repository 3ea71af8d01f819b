"""Bundle adjustment on the Strecha triplets of fountain-P11 and Herz-Jesus-P8 with the principal
points held at the image centres (the default), refined, or held at the true values: how much
of the remaining error is the principal point (docs/benchmarks.md, issue 7).

Run: .venv/bin/python bench/eval_principal_point.py [DATA_DIR]   (features cached as eval_strecha_all)
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_strecha_all as E  # noqa: E402
from threeview.initialiser import initialise  # noqa: E402
from threeview.refine import RefineOptions, bundle_adjust  # noqa: E402

VARIANTS = (("held at the image centre", RefineOptions(), False), ("refined", RefineOptions(refine_principal_point=True), False),
            ("held at the true value", RefineOptions(), True))


def main(root: Path) -> None:
    print("| scene | principal points | median focal error | median R err | median t err | max R err |")
    print("|---|---|---|---|---|---|")
    for scene in ("fountain-P11", "Herz-Jesus-P8"):
        sc = E.Scene(root, scene)
        n = len(sc.names)
        triplets = [(i, i + 1, i + 2) for i in range(n - 2)] + [(i, i + 2, i + 4) for i in range(n - 4)]
        for name, opts, true_pp in VARIANTS:
            fe, Re, te = [], [], []
            for tri in triplets:
                pr = [sc.pair(tri[i], tri[j]) for i, j in E.PAIRS]
                kps = [sc.features(k).keypoints for k in tri]
                truth = [sc.cams[k] for k in tri]
                pp = [tuple(c.K[:2, 2]) for c in truth] if true_pp else [((sc.size[0] - 1) / 2, (sc.size[1] - 1) / 2)] * 3
                _, cloud, _ = initialise([p["F"] for p in pr], kps, [p["idx"] for p in pr], image_sizes=[sc.size] * 3, principal_points=pp)
                ref = bundle_adjust(cloud, kps, [sc.size] * 3, opts)
                r, t = E.rel_errors([c.R for c in ref.cameras], [c.t for c in ref.cameras], truth)
                fe += [abs(c.focal_length - g.K[0, 0]) / g.K[0, 0] * 100 for c, g in zip(ref.cameras, truth)]
                Re += r
                te += t
            print(f"| {scene} | {name} | {np.median(fe):.2f} % | {np.median(Re):.3f} deg | {np.median(te):.3f} deg | {max(Re):.2f} deg |")


if __name__ == "__main__":
    default = os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(default))
