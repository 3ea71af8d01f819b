"""How strict the initialiser's reliability verdict is on the sinus endoscopy triplets with the
known focal length (``known_focal=677.17``, true principal point): per triplet the verdict, its
reasons, and the rotation error against reference_poses.txt; at the end, how often each kind of
reason fires. A measurement for the verdict's recalibration (issue 17), not a change of it.

Run: nice -n 10 .venv/bin/python bench/verdict_endoscopy.py [DATA_DIR] [--every K]
"""

from __future__ import annotations

import re
import sys
from collections import Counter
from pathlib import Path


import threeview
from threeview.initialiser import initialise
from threeview.views import PAIRS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_endoscopy import F_TRUE, Data  # noqa: E402
from eval_strecha_all import rel_errors  # noqa: E402


def kind(reason: str) -> str:
    """A reason without its numbers, so that equal kinds are counted together."""
    return re.sub(r"[-+]?\d[\d.,]*(e[-+]?\d+)?\s*%?", "#", reason)[:90]


def main(argv) -> int:
    args = [a for k, a in enumerate(argv) if not a.startswith("--") and (k == 0 or argv[k - 1] != "--every")]
    every = int(argv[argv.index("--every") + 1]) if "--every" in argv else 1
    root = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "shared" / "data"
    d = Data(root, max_size=1536)
    n = len(d.names)
    triplets = [(i, i + s, i + 2 * s) for s in range(1, 7) for i in range(n - 2 * s)][::every]
    counts, flagged, done = Counter(), 0, 0
    print("| triplet | verdict | max R err (deg) | reasons |")
    print("|---|---|---|---|")
    for tri in triplets:
        prs = [d.pair(tri[i], tri[j]) for i, j in PAIRS]
        if any("error" in p for p in prs):
            print(f"| {tri} | no F | | {'; '.join(p['error'] for p in prs if 'error' in p)} |")
            continue
        kps = [d.features(k).keypoints for k in tri]
        try:
            cams, cloud, cands = initialise([p["F"] for p in prs], kps, [p["idx"] for p in prs], image_sizes=[d.size] * 3,
                                            principal_points=[d.pp_true] * 3, matches=[p["all_idx"] for p in prs],
                                            descriptors=[d.features(k).descriptors for k in tri], known_focal=F_TRUE)
        except threeview.ThreeViewError as exc:
            print(f"| {tri} | {type(exc).__name__} | | {exc} |")
            continue
        reliable, reasons = cams.reliable, list(cams.warnings)
        Re, _ = rel_errors([c.R for c in cloud.cameras], [c.t for c in cloud.cameras], [d.truth(k) for k in tri])
        done += 1
        flagged += not reliable
        counts.update({kind(r) for r in reasons})
        print(f"| {tri} | {'reliable' if reliable else 'UNRELIABLE'} | {max(Re):.2f} | {'; '.join(reasons)} |", flush=True)
    print(f"\n{flagged} of {done} triplets flagged unreliable with the known focal length. Reasons (triplets):")
    for reason, count in counts.most_common():
        print(f"  {count:>3}  {reason}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
