"""The lens self-calibration's verdict on random worlds (issues 28, 29): how often a distortion
that threeview removes before the triplets is wrong, how often a pinhole lens gets one, whether
the stated standard deviation of lambda is honest, and how many distorting lenses are removed.

Each seed is a world of ``threeview.worlds`` seen through a random division lens (a third of
them through none; ``threeview.lens_worlds``), estimated as ``sfm`` does from its strongest
pairs and judged for the default camera model (SIMPLE_RADIAL).

    python bench/verdict_lens.py                          # quick: 20 worlds
    python bench/verdict_lens.py --worlds 600 --jobs 2 --write   # docs/lens_verdict.md
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from threeview.lens import DISAGREEING_PAIRS, MAX_LAMBDA_STD, NEGLIGIBLE_LAMBDA
from threeview.lens_worlds import LAMBDA_RANGE, PAIRS, PINHOLE_SHARE, WRONG_LAMBDA, lens_trial

ROOT = Path(__file__).resolve().parents[1]
#: A lens the truth calls distorting: its distortion is twice the floor below which one is
#: treated as a pinhole, so that a correct estimate clears the floor.
VISIBLE = 2 * NEGLIGIBLE_LAMBDA


def _pct(n: int, d: int) -> str:
    return f"{n}/{d} ({100 * n / d:.1f} %)" if d else "0/0"


def table(trials, title: str) -> list[str]:
    pinhole = [t for t in trials if t.lambda_true == 0.0]
    visible = [t for t in trials if abs(t.lambda_true) >= VISIBLE]
    applied = [t for t in trials if t.applied]
    est = [t for t in trials if np.isfinite(t.lambda_est)]
    z = np.array([t.z for t in est])
    return [
        f"### {title}", "",
        "| quantity | value |", "|---|---|",
        f"| worlds | {len(trials)} ({len(pinhole)} pinhole) |",
        f"| removed, more than {WRONG_LAMBDA} off the truth (**target 0**) | {_pct(sum(t.wrong for t in trials), len(applied))} of the removed |",
        f"| a pinhole lens given a distortion that is removed | {_pct(sum(t.applied for t in pinhole), len(pinhole))} |",
        f"| lenses with abs(lambda) >= {VISIBLE} removed (coverage) | {_pct(sum(t.applied for t in visible), len(visible))} |",
        f"| ... of them within {WRONG_LAMBDA} | {_pct(sum(t.applied and not t.wrong for t in visible), len(visible))} |",
        f"| estimates within 2 / 3 of their standard deviations (normal: 95.4 / 99.7 %) | "
        f"{100 * np.mean(z <= 2):.1f} / {100 * np.mean(z <= 3):.1f} % |" if len(z) else "| estimates | none |",
        f"| no estimate (an error) | {sum(t.error is not None for t in trials)} |",
        "",
    ]


def report(trials, seeds, elapsed: float, jobs: int) -> str:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    by_path = defaultdict(list)
    for t in trials:
        by_path[t.world.split(" / ")[1].split(",")[0]].append(t)
    wrong = sorted((t for t in trials if t.wrong), key=lambda t: -abs(t.lambda_est - t.lambda_true))
    lines = [
        "# The lens verdict on random worlds",
        "",
        f"Written by `bench/verdict_lens.py` on {datetime.now(timezone.utc):%Y-%m-%d}, run at commit {commit}: "
        f"seeds {seeds[0]}-{seeds[-1]}, {elapsed:.0f} s wall on {jobs} processes.",
        "",
        f"Each world of `threeview.worlds` (scenes, paths, focal lengths 0.4-3 x the width, 0.3-2 px of noise, 0-30 % "
        f"outlier matches, 640 x 480 to 3072 x 2048) is seen through a division lens, lambda uniform in {LAMBDA_RANGE} "
        f"(a share {PINHOLE_SHARE:.2f} of the worlds through none); each detected keypoint is its exact projection through "
        f"the lens plus the world's noise. The estimate uses the {PAIRS} pairs of most matches, outliers included, and "
        f"the verdict is `judge_lens` for SIMPLE_RADIAL: removed before the triplets when abs(lambda) > "
        f"{NEGLIGIBLE_LAMBDA} and 3 sd, the sd <= {MAX_LAMBDA_STD} and the pairs agree (dispersion <= {DISAGREEING_PAIRS}). "
        f"A removed distortion is wrong when it is more "
        f"than {WRONG_LAMBDA} off (what remains would itself count as visible).",
        "",
        *table(trials, "All worlds"),
    ]
    for path in sorted(by_path):
        lines += table(by_path[path], f"Path: {path}")
    lines += ["### The wrong removals", ""]
    lines += [f"- {t.world}: lambda {t.lambda_true:+.4f}, estimated {t.lambda_est:+.4f} +- {t.lambda_std:.4f} "
              f"(pairs' dispersion {t.pair_dispersion:.2f})" for t in wrong[:15]] or ["- none"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--write", action="store_true", help="write docs/lens_verdict.md")
    args = ap.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.worlds))
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            trials = list(pool.map(lens_trial, seeds, chunksize=4))
    else:
        trials = [lens_trial(s) for s in seeds]
    text = report(trials, seeds, time.perf_counter() - t0, args.jobs)
    print(text)
    if args.write:
        (ROOT / "docs" / "lens_verdict.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
