"""One three-view decomposition (focal lengths + motion), Rust and Python, beside the peer
poselib.focals_from_fundamental (two-view focal lengths from one F) in the same run.

Data: random scenes with three different focal lengths, 100 matches per pair (the sign and
parallax tests use them): exact F, and F from the normalised 8-point method on 0.5 px noise.
Each figure is the median over the problems of each problem's best of 20 calls (the best of a
problem's repetitions is its cost without preemption by other processes).

Run: `make bench` (or .venv/bin/python bench/bench_decompose.py [--no-write]); it runs
`cargo bench --bench decompose` itself and writes its section of docs/benchmarks.md.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import threeview
from threeview.synthetic import random_scene
from threeview.views import PAIRS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import ROOT, Figure, record, target_cell  # noqa: E402

#: Targets of issue 20 (microseconds).
TARGETS = {"rust.exact": 20.0, "rust.noisy": 30.0, "python.exact": 40.0, "python.noisy": 40.0}
CASES = (("exact", "exact F", 0.0), ("noisy", "noisy F (0.5 px, 8-point)", 0.5))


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


def median_best_us(fn, items, reps: int = 20) -> float:
    times = []
    for it in items:
        best = float("inf")
        for _ in range(reps):
            t = time.perf_counter()
            fn(it)
            best = min(best, time.perf_counter() - t)
        times.append(best * 1e6)
    return float(np.median(times))


def rust_figures() -> dict[str, float]:
    out = subprocess.run(["cargo", "bench", "-q", "-p", "threeview", "--bench", "decompose", "--", "--json"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return {r["case"]: r["median_us"] for r in rows}


def main() -> None:
    import poselib

    rust = rust_figures()
    figures, rows = [], []
    for key, label, sigma in CASES:
        ps = problems(sigma, 300)
        ours = median_best_us(lambda p: threeview.decompose(*p[1], *p[2], image_size=p[0].image_size), ps)
        pp = np.array([511.5, 383.5])
        ok = [p for p in ps if _real_two_view(p)]
        bougnoux = median_best_us(lambda p: threeview.two_view_focal_lengths(p[1][0], image_size=p[0].image_size), ok)
        peer = median_best_us(lambda p: poselib.focals_from_fundamental(p[1][0], pp, pp), ok)
        fr = Figure(f"decompose.rust.{key}_us", f"Rust threeview::decompose, {label}", rust[key], "us", TARGETS[f"rust.{key}"])
        fp = Figure(f"decompose.python.{key}_us", f"Python threeview.decompose, {label}", ours, "us", TARGETS[f"python.{key}"])
        fb = Figure(f"decompose.python_two_view.{key}_us", f"Python threeview.two_view_focal_lengths (one F), {label}", bougnoux, "us")
        fpeer = Figure(f"decompose.poselib.{key}_us", f"poselib.focals_from_fundamental (one F, peer), {label}", peer, "us")
        figures += [fr, fp, fb, fpeer]
        rows.append((label, fr, fp, fb, fpeer))
    # This machine's speed drifts by up to 1.4x between runs minutes apart (the peer too), so the
    # ratios to the peer timed in the same run are the figures to compare across runs.
    lines = ["| | Rust `threeview::decompose` | Python `threeview.decompose` | Python `two_view_focal_lengths` (one F) | peer `poselib.focals_from_fundamental` (one F) | Rust / peer | Python / peer |",
             "|---|---|---|---|---|---|---|"]
    for label, fr, fp, fb, fpeer in rows:
        lines.append(f"| {label} | {fr.value:.1f} us, target {target_cell(fr)} | {fp.value:.1f} us, target {target_cell(fp)} | "
                     f"{fb.value:.1f} us | {fpeer.value:.1f} us | {fr.value / fpeer.value:.1f}x | {fp.value / fpeer.value:.1f}x |")
    record("decompose", "bench/bench_decompose.py", figures, "\n".join(lines), write="--no-write" not in sys.argv)


if __name__ == "__main__":
    main()
