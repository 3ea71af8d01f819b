"""Issue 15's speed targets, stage by stage, with pycolmap's own pipeline in the same run.

On fountain-P11 0-1-2 at 1536 x 1024 (the issue's reference triplet): SIFT of the three images
(``features.detect_images``, as ``pipeline.reconstruct``), matching and robust F per pair, the robust
initialiser from the given matches, bundle adjustment, ``reconstruct`` + ``refine`` end to end
(images in memory) and the CLI's output writing (JSON, PLY, four COLMAP models, plots, HTML,
verified and committed by ``OutputFolder``). Each is the best of ``--repeat`` runs. Then the
initialiser and bundle adjustment on more triplets (Strecha and the demo scene), as medians.
pycolmap: extract / match_exhaustive / incremental_mapping of the same three images, default
options (SIFT at full resolution), once.

Writes the section "stages" of docs/benchmarks.md and bench/results.json (bench/record.py).
Run: .venv/bin/python bench/bench_stages.py [DATA_DIR] [--repeat 2] [--no-write] [--only writing]
(``--only writing``: the output writing alone, printed, nothing recorded.)
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import Figure, best, record, target_cell  # noqa: E402

from threeview import features, pipeline  # noqa: E402
from threeview.datasets import read_strecha_camera  # noqa: E402
from threeview.initialiser import initialise  # noqa: E402
from threeview.views import PAIRS  # noqa: E402
from threeview.refine import bundle_adjust  # noqa: E402

#: (scene, images) of the medians: two triplets per Strecha scene, spread over the sequence.
TRIPLETS = [("fountain-P11", (0, 1, 2)), ("fountain-P11", (6, 7, 8)), ("Herz-Jesus-P8", (0, 1, 2)),
            ("Herz-Jesus-P8", (4, 5, 6)), ("castle-P19", (0, 1, 2)), ("castle-P19", (10, 11, 12))]
#: Issue 15's targets (seconds).
TARGETS = {"sift": 0.8, "match": 0.15, "init": 0.25, "ba": 0.3, "end_to_end": 2.0, "writing": 1.0}
#: End to end at most this fraction of pycolmap's time.
RATIO_TARGET = 0.3


def pair_inputs(feats):
    """Every match, the RANSAC inliers and F of each pair."""
    Fs, inliers, every = [], [], []
    for i, j in PAIRS:
        m = features.match(feats[i], feats[j])
        F, mask, _ = features.pair_fundamental(feats[i], feats[j], m)
        Fs.append(F)
        inliers.append(m[mask])
        every.append(m)
    return Fs, inliers, every


def init_and_ba(images, feats, repeat):
    sizes = [(im.shape[1], im.shape[0]) for im in images]
    Fs, inliers, every = pair_inputs(feats)
    kps = [f.keypoints for f in feats]

    def init():
        return initialise(Fs, kps, inliers, image_sizes=sizes, images=[im[:, :, ::-1] for im in images],
                          matches=every, descriptors=[f.descriptors for f in feats])

    t_init, (_, cloud, _) = best(init, repeat)
    t_ba, _ = best(lambda: bundle_adjust(cloud, kps, sizes), repeat)
    return t_init, t_ba


def write_outputs(rec, images):
    from threeview.outputs import OutputFolder
    from threeview.pipeline import Stages
    from threeview.report import write_reconstruction

    with tempfile.TemporaryDirectory(prefix="bench-out-") as tmp:
        with OutputFolder(Path(tmp) / "out", command="bench") as folder:
            write_reconstruction(rec, images, folder, Stages(verbose=False))
            return len(folder.commit())


def main():
    argv = sys.argv[1:]
    write = "--no-write" not in argv
    repeat = int(argv[argv.index("--repeat") + 1]) if "--repeat" in argv else 2
    only = argv[argv.index("--only") + 1] if "--only" in argv else None
    if only not in (None, "writing"):
        sys.exit(f"--only {only}: only 'writing' is supported")
    args = [a for k, a in enumerate(argv) if not a.startswith("--") and (k == 0 or argv[k - 1] not in ("--repeat", "--only"))]
    root = Path(args[0] if args else os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    scene = root / "strecha" / "fountain-P11"
    names = [f"{k:04d}.jpg" for k in (0, 1, 2)]
    images = [cv2.imread(str(scene / "images" / n)) for n in names]
    print(f"fountain-P11 {names}, best of {repeat}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}", flush=True)
    if only == "writing":
        rec = pipeline.refine(pipeline.reconstruct(images))
        t_write, n_files = best(lambda: write_outputs(rec, images), repeat)
        print(f"  writing {n_files} outputs {t_write:.2f} s (target {TARGETS['writing']} s)")
        return

    t_sift, feats = best(lambda: features.detect_images(images), repeat)
    t_match = best(lambda: [features.match(feats[i], feats[j]) for i, j in PAIRS], repeat)[0] / 3
    t_init, t_ba = init_and_ba(images, feats, repeat)
    t_e2e, rec = best(lambda: pipeline.refine(pipeline.reconstruct(images)), repeat)
    t_write, n_files = best(lambda: write_outputs(rec, images), repeat)
    print(f"  SIFT {t_sift:.2f} s, matching {t_match:.2f} s/pair, init {t_init:.2f} s, BA {t_ba:.2f} s, "
          f"end to end {t_e2e:.2f} s, writing {n_files} outputs {t_write:.2f} s", flush=True)

    from bench_pipeline_vs_pycolmap import run_pycolmap

    truth = [read_strecha_camera(scene / "cameras" / f"{n}.camera") for n in names]
    colmap_times, _, _ = run_pycolmap(scene / "images", names, truth)
    t_colmap = sum(colmap_times.values())
    print(f"  pycolmap default pipeline {t_colmap:.2f} s", flush=True)

    inits, bas = [], []
    for name, idx in TRIPLETS:
        ims = [cv2.imread(str(root / "strecha" / name / "images" / f"{k:04d}.jpg")) for k in idx]
        ti, tb = init_and_ba(ims, features.detect_images(ims), repeat)
        inits.append(ti)
        bas.append(tb)
        print(f"  {name} {idx}: init {ti:.2f} s, BA {tb:.2f} s", flush=True)
    from threeview.render import corner_scene

    demo = list(corner_scene().images)
    ti, tb = init_and_ba(demo, features.detect_images(demo), repeat)
    inits.append(ti)
    bas.append(tb)
    print(f"  demo scene: init {ti:.2f} s, BA {tb:.2f} s", flush=True)

    figs = [
        Figure("stages.sift_s", "SIFT of the three images", t_sift, "s", TARGETS["sift"]),
        Figure("stages.match_s", "matching, per pair", t_match, "s", TARGETS["match"]),
        Figure("stages.init_s", "initialisation from given matches", t_init, "s", TARGETS["init"]),
        Figure("stages.ba_s", "bundle adjustment", t_ba, "s", TARGETS["ba"]),
        Figure("stages.end_to_end_s", "reconstruct + refine, end to end", t_e2e, "s", TARGETS["end_to_end"]),
        Figure("stages.ratio", "end to end / pycolmap's default pipeline", t_e2e / t_colmap, "x", RATIO_TARGET),
        Figure("stages.writing_s", f"the CLI's output writing ({n_files} files)", t_write, "s", TARGETS["writing"]),
        Figure("stages.init_median_s", f"initialisation, median of {len(inits)} triplets", float(np.median(inits)), "s", TARGETS["init"]),
        Figure("stages.ba_median_s", f"bundle adjustment, median of {len(bas)} triplets", float(np.median(bas)), "s", TARGETS["ba"]),
    ]
    rows = "\n".join(f"| {f.label} | {f.value:.3g} {f.unit} | {target_cell(f)} |" for f in figs)
    body = (f"fountain-P11 0-1-2 at 1536 x 1024, best of {repeat} runs; pycolmap's default extract / match / "
            f"incremental mapping of the same images in the same run: {t_colmap:.1f} s. Medians over "
            + ", ".join(f"{n} {'-'.join(map(str, i))}" for n, i in TRIPLETS) + " and the demo scene.\n\n"
            "| stage | time | target |\n|---|---|---|\n" + rows)
    record("stages", "bench/bench_stages.py", figs, body, write=write)


if __name__ == "__main__":
    main()
