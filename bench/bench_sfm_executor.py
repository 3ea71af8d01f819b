"""`threeview sfm`'s three executor stages on this machine: the per-image features, the pairs'
matching (with their F's) and the per-triplet initialisations of a rendered zoom set
(threeview.sfm.synthetic.zoom_set), serially in this process and on LocalClusters of 1 and 2
worker processes. The view graph is built once; each executor then extracts the features again,
matches every pair from the feature files and initialises the same triplets, and must give the
same edges and estimates as the serial run.

Writes its section of docs/batch.md (date, commit, load average: the machine is shared); run it
with `nice -n 10 .venv/bin/python bench/bench_sfm_executor.py [--views 10] [--size 640 480]`.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import tempfile
import time
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import commit, replace_section  # noqa: E402

from threeview.executor import Executor  # noqa: E402
from threeview.sfm.options import SFM_FEATURES  # noqa: E402
from threeview.sfm.synthetic import zoom_set  # noqa: E402
from threeview.sfm.triplets import PER_IMAGE, run_triplets, select_triplets, triplet_tasks  # noqa: E402
from threeview.sfm.viewgraph import (PAIRS_PER_TASK, FeatureSettings, build_view_graph, candidate_pairs,  # noqa: E402
                                     extract_features, match_pairs)

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "batch.md"
BEGIN, END = "<!-- bench_sfm_executor.py begin -->", "<!-- bench_sfm_executor.py end -->"


def identical(a, b) -> bool:
    try:
        np.testing.assert_equal([asdict(t) for t in a], [asdict(t) for t in b])
        return True
    except AssertionError:
        return False


def timed_stages(workers: int, feature_tasks, graph, selected, pp) -> dict:
    start = time.perf_counter()
    with Executor(workers=workers, dashboard_address=None) as executor:
        ready = time.perf_counter()
        for outcome in executor.map(extract_features, feature_tasks, name="features"):
            if outcome.error is not None:
                raise outcome.error
        featured = time.perf_counter()
        edges, _ = match_pairs(graph.features, candidate_pairs(graph.n_images, None), executor=executor, files=graph.feature_files,
                               verbose=False)
        matched = time.perf_counter()
        estimates = run_triplets(graph, selected, pp, executor=executor, verbose=False)
        done = time.perf_counter()
    same_edges = edges.keys() == graph.edges.keys() and all(
        np.array_equal(e.F, graph.edges[k].F) and np.array_equal(e.inliers, graph.edges[k].inliers) for k, e in edges.items())
    return {"workers": workers, "startup": ready - start, "features": featured - ready, "matching": matched - featured,
            "triplets": done - matched, "estimates": estimates, "same_edges": same_edges}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=10, help="rendered views (default 10)")
    ap.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"), help="image size (default 640 480)")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each executor, interleaved; the best time counts (default 2)")
    ap.add_argument("--no-doc", action="store_true", help="print only, do not write docs/batch.md")
    args = ap.parse_args()
    started_at, load = commit(), os.getloadavg()
    images, _ = zoom_set(args.views, tuple(args.size), seed=0)
    settings = FeatureSettings(n_features=SFM_FEATURES, max_size=None)
    with tempfile.TemporaryDirectory(prefix="bench-sfm-executor-") as tmp:
        tmp = Path(tmp)
        files = []
        for k, img in enumerate(images):
            files.append(tmp / f"view{k:02d}.png")
            cv2.imwrite(str(files[-1]), img)
        sizes = [(im.shape[1], im.shape[0]) for im in images]
        graph = build_view_graph(files, sizes, tmp / "features", settings=settings, verbose=False)
        selected = select_triplets(graph, PER_IMAGE)
        pp = np.array([[(w - 1) / 2.0, (h - 1) / 2.0] for w, h in sizes])
        feature_tasks = [(str(f), str(tmp / f"again{k:02d}.npz"), None, settings) for k, f in enumerate(files)]
        # What a triplet task ships (pickled, as to a worker) against its three images' features.
        task_kb = np.median([len(pickle.dumps(t)) for t in triplet_tasks(graph, selected, pp, graph.feature_files)]) / 1e3
        features_mb = np.median([sum(graph.features[v].keypoints.nbytes + graph.features[v].descriptors.nbytes for v in views)
                                 for views, _ in selected]) / 1e6
        timings = {0: [], 1: [], 2: []}
        for _ in range(args.repeats):  # interleaved, so that a change of the machine's load hits every executor
            for workers, done in timings.items():
                done.append(timed_stages(workers, feature_tasks, graph, selected, pp))
                print({k: v for k, v in done[-1].items() if k not in ("estimates", "same_edges")}, file=sys.stderr)
    # The least disturbed of the repeats: the best time of each stage.
    runs = [{"workers": w, "estimates": done[0]["estimates"], **{k: min(d[k] for d in done) for k in ("startup", "features", "matching", "triplets")}}
            for w, done in timings.items()]
    same = all(identical(d["estimates"], runs[0]["estimates"]) and d["same_edges"] for done in timings.values() for d in done)
    load_end = os.getloadavg()
    n_img, n_tri, n_pairs = len(images), len(selected), len(candidate_pairs(len(images), None))
    lines = [BEGIN,
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, commit {started_at}, {os.cpu_count()} cores shared with other work "
             f"(load average {load[0]:.1f} at the start, {load_end[0]:.1f} at the end), `nice -n 10 python bench/bench_sfm_executor.py "
             f"--views {args.views} --size {args.size[0]} {args.size[1]} --repeats {args.repeats}`: a rendered zoom set of {n_img} views, "
             f"{SFM_FEATURES} SIFT features each, {n_tri} triplets ({PER_IMAGE} per image); each executor {args.repeats}x, interleaved, "
             f"the best time of each stage. Same edges (F's, inliers) and triplet estimates in every run: {'yes' if same else 'NO'}.",
             "",
             "| executor | start-up s | features s | images / minute | matching s | pairs / minute | triplets s | triplets / minute |",
             "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        name = "serial (this process)" if r["workers"] == 0 else f"LocalCluster, {r['workers']} worker process{'es' * (r['workers'] > 1)}"
        lines.append(f"| {name} | {r['startup']:.1f} | {r['features']:.1f} | {60 * n_img / r['features']:.0f} | {r['matching']:.1f} | "
                     f"{60 * n_pairs / r['matching']:.0f} | {r['triplets']:.1f} | {60 * n_tri / r['triplets']:.1f} |")
    serial, two = runs[0], runs[2]
    lines += ["",
              f"2 workers against serial: {serial['features'] / two['features']:.2f}x the images per minute, "
              f"{serial['matching'] / two['matching']:.2f}x the pairs per minute ({n_pairs} pairs, tasks of up to {PAIRS_PER_TASK}), "
              f"{serial['triplets'] / two['triplets']:.2f}x the triplets per minute, before the cluster's start-up of "
              f"{two['startup']:.1f} s. A triplet task pickles to {task_kb:.0f} kB (median), its three images' keypoints "
              f"and descriptors, which the worker reads from the run's feature files instead, are {features_mb:.1f} MB. Serially, OpenCV's SIFT threads and the core's rayon threads already spread one image or "
              "triplet or pair over both cores; a worker process runs one Rust thread (`RAYON_NUM_THREADS=1`) and reads its inputs from "
              "files." + (f" With a load average above the {os.cpu_count()} cores, a second worker finds no free core."
                          if min(load[0], load_end[0]) > (os.cpu_count() or 1) else ""),
              END]
    section = "\n".join(lines)
    print(section)
    if not args.no_doc:
        replace_section(DOC, BEGIN, END, section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
