"""Why bundle adjustment did not converge on the sinus endoscopy triplets, and what it does now.

Per triplet (i, i+s, i+2s), spread over the spacings: the initialisation of ``threeview
reconstruct --mask --clahe`` (pipeline.reconstruct with the eroded mask, true principal point)
with the focal length unknown and with the known 677.17 px, then bundle adjustment:

  free, no hold          the focal lengths free and never held (``hold_undetermined_focal=False``:
                         the adjustment as it was before the hold)
  free, no hold, 1000 it the same with 1000 iterations per pass: is it the iteration bound?
  default                the default: free, held at the initial ones when the adjustment's
                         covariance is singular or gives them a relative standard deviation
                         of at least refine.HOLD_FOCAL_STD
  held (known focal)     the focal lengths held, as ``--known-focal`` does

Per row: termination, iterations, RMS before -> after, focal lengths, the largest focal error
against 677.17 px, the largest relative focal standard deviation of the covariance (inf:
singular). ``--strecha K``: the default against "free, no hold" on K Strecha triplets
(bench/eval_strecha_all.py's features), and on those of ``--strecha-extra scene:i-j-k,...``:
the hold must leave the determined ones alone.

Run: nice -n 10 .venv/bin/python bench/ba_endoscopy.py [--triplets N] [--strecha K [--strecha-extra LIST]]
     [--write-docs docs/reliability.md]
--write-docs replaces the section between BA_BEGIN and BA_END of that file.
"""

from __future__ import annotations

import datetime
import itertools
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from threeview import pipeline
from threeview.initialiser import initialise
from threeview.views import PAIRS
from threeview.errors import ThreeViewError
from threeview.refine import RefineOptions, bundle_adjust

F_TRUE = 677.171
MARK_BEGIN, MARK_END = "<!-- BA_BEGIN (written by bench/ba_endoscopy.py --write-docs) -->", "<!-- BA_END -->"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
UNKNOWN = {"free, no hold": (RefineOptions(), False), "free, no hold, 1000 it": (RefineOptions(max_iterations=1000), False),
           "default": (RefineOptions(), True)}
KNOWN = {"free, no hold": (RefineOptions(), False), "held (known focal)": (RefineOptions(refine_focal_length=False), True)}


def adjust(cloud, keypoints, sizes, options: RefineOptions, hold: bool):
    """Bundle adjustment, with the hold of undetermined focal lengths or without it."""
    start = time.perf_counter()
    return bundle_adjust(cloud, keypoints, sizes, replace(options, hold_undetermined_focal=hold)), time.perf_counter() - start


def endoscopy(n_triplets: int, lines: list[str], summary: dict) -> None:
    import cv2

    folder = DATA / "endoscopy-sinus"
    images = sorted((folder / "images").glob("*.jpg"))
    mask = cv2.imread(str(folder / "mask.bmp"), cv2.IMREAD_GRAYSCALE)
    mask = cv2.erode((mask > 0).astype(np.uint8), np.ones((11, 11), np.uint8))
    pp = tuple(map(float, (folder / "intrinsics.txt").read_text().split("\n")[1].split()[2:4]))
    triplets = [(i, i + s, i + 2 * s) for s in range(1, 7) for i in range(len(images) - 2 * s)]
    picked = [triplets[k] for k in np.linspace(0, len(triplets) - 1, n_triplets).round().astype(int)]
    lines += ["| triplet | focal | variant | termination | iterations | RMS px | focal lengths px | max focal error | focal std |",
              "|---|---|---|---|---|---|---|---|---|"]
    for tri in picked:
        for known, variants in ((None, UNKNOWN), (F_TRUE, KNOWN)):
            label = "known" if known else "unknown"
            try:
                rec = pipeline.reconstruct([images[k] for k in tri], masks=mask, clahe=True, principal_point=pp, known_focal=known)
            except ThreeViewError as exc:
                lines.append(f"| {tri} | {label} | initialisation | {type(exc).__name__} | | | | | |")
                continue
            f = [c.focal_length for c in rec.points.cameras]
            lines.append(f"| {tri} | {label} | initial | | | | {', '.join(f'{x:.0f}' for x in f)} | "
                         f"{100 * max(abs(x / F_TRUE - 1) for x in f):.0f} % | |")
            for name, (options, hold) in variants.items():
                try:
                    r, _ = adjust(rec.points, rec.keypoints, rec.image_sizes, options, hold)
                except ThreeViewError as exc:
                    lines.append(f"| {tri} | {label} | {name} | {type(exc).__name__}: {exc} | | | | | |")
                    continue
                err = max(abs(c.focal_length / F_TRUE - 1) for c in r.cameras)
                std = None if r.focal_std is None else max(r.focal_std)
                lines.append(f"| {tri} | {label} | {name} | {r.termination} | {r.iterations} | {r.initial_rms_px:.2f} -> {r.final_rms_px:.2f} | "
                             f"{', '.join(f'{c.focal_length:.0f}' for c in r.cameras)} | {100 * err:.0f} % | "
                             f"{'-' if std is None else f'{100 * std:.3g} %'} |")
                summary.setdefault((label, name), []).append((r.termination == "CONVERGENCE", r.iterations, err, std))
            print(lines[-1], flush=True)


def strecha(k: int, extra: list[str], lines: list[str]) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from eval_strecha_all import SCENES, Scene
    from verdict_table import strecha_pair

    scenes = [Scene(DATA, name) for name in SCENES]
    # Round robin over the scenes, every fourth start.
    per_scene = [[(sc, (i, i + 1, i + 2)) for i in range(0, len(sc.names) - 2, 4)] for sc in scenes]
    picked = [t for group in itertools.zip_longest(*per_scene) for t in group if t is not None][:k]
    by_name = {sc.name: sc for sc in scenes}
    picked += [(by_name[name], tuple(map(int, tri.split("-")))) for name, tri in (e.split(":") for e in extra)]
    lines += ["", "| Strecha triplet | focal std | held | largest change against free, no hold | seconds (default / no hold) |", "|---|---|---|---|---|"]
    for sc, tri in picked:
        cache: dict = {}
        prs = [strecha_pair(sc, cache, tri[a], tri[b]) for a, b in PAIRS]
        kps = [sc.features(v).keypoints for v in tri]
        pp = [((sc.size[0] - 1) / 2.0, (sc.size[1] - 1) / 2.0)] * 3
        _, cloud, _ = initialise([p["F"] for p in prs], kps, [p["idx"] for p in prs], image_sizes=[sc.size] * 3, principal_points=pp,
                                          matches=[p["all_idx"] for p in prs], descriptors=[sc.features(v).descriptors for v in tri])
        a, ta = adjust(cloud, kps, [sc.size] * 3, RefineOptions(), True)
        b, tb = adjust(cloud, kps, [sc.size] * 3, RefineOptions(), False)
        change = max(float(np.max(np.abs(np.r_[x.focal_length, x.R.ravel(), x.t] - np.r_[y.focal_length, y.R.ravel(), y.t])))
                     for x, y in zip(a.cameras, b.cameras))
        held = "initial cameras kept (diverged)" if a.kept_initial else "yes" if any("held at the initial ones" in w for w in a.warnings) else "no"
        std = "-" if a.focal_std is None else f"{100 * max(a.focal_std):.2g} %"
        lines.append(f"| {sc.name} {'-'.join(map(str, tri))} | {std} | {held} | {change:.1e} | {ta:.1f} / {tb:.1f} |")
        print(lines[-1], flush=True)


def main(argv) -> int:
    opt = lambda name, default: argv[argv.index(name) + 1] if name in argv else default  # noqa: E731
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = [f"Written by `bench/ba_endoscopy.py {' '.join(argv)}` on {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
             f"commit {commit}. Focal std: the largest relative standard deviation of the three focal lengths in the adjustment's "
             "covariance (of its free-focal pass; inf: singular; -: held).", ""]
    summary: dict = {}
    endoscopy(int(opt("--triplets", 8)), lines, summary)
    lines += ["", "| focal | variant | converged | median iterations | median max focal error | median focal std |", "|---|---|---|---|---|---|"]
    for (label, name), rows in summary.items():
        stds = [s for *_, s in rows if s is not None]
        med_std = f"{100 * np.median(stds):.3g} %" if stds else "-"
        lines.append(f"| {label} | {name} | {sum(c for c, *_ in rows)} of {len(rows)} | {np.median([r[1] for r in rows]):.0f} | "
                     f"{100 * np.median([r[2] for r in rows]):.0f} % | {med_std} |")
    if "--strecha" in argv:
        strecha(int(opt("--strecha", 3)), [e for e in opt("--strecha-extra", "").split(",") if e], lines)
    text = "\n".join(lines)
    print(text)
    if "--write-docs" in argv:
        path = Path(opt("--write-docs", ""))
        doc = path.read_text()
        start, end = doc.index(MARK_BEGIN) + len(MARK_BEGIN), doc.index(MARK_END)
        path.write_text(doc[:start] + "\n" + text + "\n" + doc[end:])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
