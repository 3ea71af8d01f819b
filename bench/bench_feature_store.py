"""Memory of the view graph of a long sequence (issue 16): the features held while matching.

A rendered walk through the demo's room corner (``threeview.sfm.synthetic.walk``, 640 x 480,
COLMAP's 8,192 SIFT features per frame) of N frames, each matched with the next 8 (a video's
window), through ``build_view_graph`` twice in the same run: its ``FeatureStore`` keeping a
window of features (``cache_size(8)``, now), and keeping every frame's (the code before held
them all in a list; emulated by an unbounded cache). Peak of tracemalloc (numpy's arrays
among it) over the whole stage, and wall time; the two graphs' matches, F's and inliers are
asserted identical. Writes its table into docs/sfm.md (date, commit).

Run: nice -n 10 .venv/bin/python bench/bench_feature_store.py [--frames 100,300]
"""

from __future__ import annotations

import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_strecha import commit, replace_doc_block  # noqa: E402

from threeview.executor import Executor  # noqa: E402
from threeview.sfm import viewgraph  # noqa: E402
from threeview.sfm.options import SFM_FEATURES  # noqa: E402
from threeview.sfm.run import LOCAL_THREADS  # noqa: E402
from threeview.sfm.synthetic import walk  # noqa: E402

WINDOW = 8


def graph_of(files, sizes, work: Path, cached_all: bool):
    window_cache = viewgraph.cache_size
    if cached_all:
        viewgraph.cache_size = lambda window: None
    try:
        tracemalloc.start()
        t0 = time.perf_counter()
        with Executor(workers=0, threads=LOCAL_THREADS) as ex:
            graph = viewgraph.build_view_graph(files, sizes, work, settings=viewgraph.FeatureSettings(n_features=SFM_FEATURES, max_size=None),
                                               executor=ex, window=WINDOW, verbose=False)
        wall = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    finally:
        viewgraph.cache_size = window_cache
    return graph, peak / 2**20, wall


def main():
    args = sys.argv[1:]
    counts = [int(n) for n in args[args.index("--frames") + 1].split(",")] if "--frames" in args else [100, 300]
    started_at = commit()
    rows = []
    for n in counts:
        images, _ = walk(n, (640, 480), seed=0)
        with tempfile.TemporaryDirectory(prefix="bench-store-") as tmp:
            folder = Path(tmp)
            files = []
            for k, im in enumerate(images):
                files.append(folder / f"frame{k:06d}.png")
                cv2.imwrite(str(files[-1]), im)
            sizes = [(640, 480)] * n
            results = {}
            for cached_all in (False, True):
                results[cached_all] = graph_of(files, sizes, folder / ("all" if cached_all else "window"), cached_all)
            store = results[False][0].features
            per_frame = np.mean([store[v].keypoints.nbytes + store[v].descriptors.nbytes for v in range(n)]) / 2**20
        (now, peak_now, wall_now), (before, peak_before, wall_before) = results[False], results[True]
        assert now.edges.keys() == before.edges.keys() and now.tried == before.tried
        for key, e in now.edges.items():
            b = before.edges[key]
            assert np.array_equal(e.matches, b.matches) and np.array_equal(e.inliers, b.inliers) and np.array_equal(e.F, b.F)
        rows.append(f"| {n} | {len(now.tried)} | {len(now.edges)} | {per_frame:.2f} MB | {peak_before:.0f} MB | {peak_now:.0f} MB | "
                    f"{wall_before:.1f} s | {wall_now:.1f} s |")
        print(rows[-1], flush=True)
    lines = [f"Rendered walk (`threeview.sfm.synthetic.walk`), 640 x 480, {SFM_FEATURES} SIFT features per frame, each frame "
             f"matched with the next {WINDOW}; `build_view_graph` with every frame's features held (before) and with a "
             f"`FeatureStore` window (`cache_size({WINDOW})`, now), the same matches, F's and inliers (asserted).",
             "",
             "| frames | pairs matched | edges | features per frame | peak traced memory, all held | peak, a window | "
             "wall, all held | wall, a window |",
             "|---|---|---|---|---|---|---|---|", *rows]
    replace_doc_block("bench_feature_store", lines, f"run at commit {started_at}")


if __name__ == "__main__":
    main()
