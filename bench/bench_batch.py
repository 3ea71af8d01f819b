"""Throughput of `threeview batch` and of `simulate` on the executor, on this machine: rendered
triplets per minute serially in this process and on LocalClusters of 1 and 2 worker processes,
the per-job overhead of the executor against a direct call, the round trip of an empty task,
and the simulation's wall time at K trials per noise level serially and on the cluster.

Writes its section of docs/batch.md (with the date, the commit and the load average, since the
machine is shared); run it with `nice -n 10 .venv/bin/python bench/bench_batch.py`.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import commit, replace_section  # noqa: E402

from threeview import batch, simulation  # noqa: E402
from threeview.executor import Executor  # noqa: E402
from threeview.render import corner_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "batch.md"
BEGIN, END = "<!-- bench_batch.py begin -->", "<!-- bench_batch.py end -->"


def render_manifest(folder: Path, n: int, size) -> Path:
    lines = ["job,image0,image1,image2"]
    for seed in range(n):
        paths = []
        for k, img in enumerate(corner_scene(seed=seed, image_size=size).images):
            paths.append(f"t{seed}_{k}.png")
            cv2.imwrite(str(folder / paths[-1]), img)
        lines.append(f"t{seed}," + ",".join(paths))
    path = folder / "manifest.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def noop(x):
    return x


def timed_batch(jobs, out: Path, settings, workers: int) -> dict:
    start = time.perf_counter()
    with Executor(workers=workers, dashboard_address=None) as executor:
        ready = time.perf_counter()
        rows = batch.run_batch(jobs, out, settings, executor, progress=False)
        ran = time.perf_counter()
        if workers:
            t = time.perf_counter()
            list(executor.map(noop, range(200)))
            empty = (time.perf_counter() - t) / 200
        else:
            empty = 0.0
    failed = sum(r["status"] == "failed" for r in rows)
    return {"workers": workers, "startup": ready - start, "wall": ran - ready, "failed": failed,
            "job_seconds": sum(r["seconds"] for r in rows), "empty_task": empty}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triplets", type=int, default=6, help="rendered triplets per run (default 6)")
    ap.add_argument("--size", type=int, nargs=2, default=(1024, 768), metavar=("W", "H"), help="image size (default the demo's 1024 768)")
    ap.add_argument("--trials", type=int, default=100_000, help="simulation trials per noise level (default 100,000)")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[1.0], help="simulation noise levels (default 1.0)")
    ap.add_argument("--no-doc", action="store_true", help="print only, do not write docs/batch.md")
    args = ap.parse_args()
    load = os.getloadavg()
    settings = batch.Settings()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        jobs = batch.read_manifest(render_manifest(tmp, args.triplets, tuple(args.size)))
        batch.run_job(jobs[0], settings, str(tmp / "warm-up"))  # imports and first-call costs out of the direct timing
        runs = []
        for workers in (0, 1, 2):
            runs.append(timed_batch(jobs, tmp / f"out{workers}", settings, workers))
            print(runs[-1], file=sys.stderr)
    sim = []
    for workers in (0, 2):
        start = time.perf_counter()
        with Executor(workers=workers, dashboard_address=None) as executor:
            simulation.run(args.sigmas, args.trials, peers=False, progress=False, executor=executor)
        sim.append((workers, time.perf_counter() - start))
        print(sim[-1], file=sys.stderr)

    n = args.triplets
    load_end = os.getloadavg()
    lines = [BEGIN,
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, commit {commit()}, {os.cpu_count()} cores shared with other "
             f"work (load average {load[0]:.1f} at the start, {load_end[0]:.1f} at the end), `nice -n 10 python bench/bench_batch.py"
             f" --triplets {n} --size {args.size[0]} {args.size[1]} --trials {args.trials}`: {n} rendered demo triplets "
             f"({args.size[0]}x{args.size[1]}, default settings: 12,000 SIFT features, bundle adjustment, every output).",
             "",
             "| executor | start-up s | batch wall s | triplets / minute | wall per job s | outside the jobs, per job s | failed |",
             "|---|---|---|---|---|---|---|"]
    for r in runs:
        name = "serial (direct calls in this process)" if r["workers"] == 0 else f"LocalCluster, {r['workers']} worker process{'es' * (r['workers'] > 1)}"
        outside = (r["wall"] * max(r["workers"], 1) - r["job_seconds"]) / n
        lines.append(f"| {name} | {r['startup']:.1f} | {r['wall']:.1f} | {60 * n / r['wall']:.1f} | {r['wall'] / n:.2f} | "
                     f"{outside:.3f} | {r['failed']} |")
    one, serial = runs[1], runs[0]
    overhead = (one["wall"] - one["job_seconds"] - (serial["wall"] - serial["job_seconds"])) / n
    lines += ["",
              "\"Outside the jobs\" is the batch's wall time (times the workers) less the time each job measured inside "
              "itself: the summary, idle workers and, on the cluster, scheduling and returning the rows. The executor's per-job overhead "
              f"against a direct call, 1 worker against serial: {1000 * overhead:+.0f} ms per job; an empty task's round trip: "
              f"{1000 * one['empty_task']:.1f} ms (1 worker), {1000 * runs[2]['empty_task']:.1f} ms (2). The wall times per "
              "job differ by more than that between runs on this shared machine (other work, and in-process calls whose "
              "Rust and BLAS threads compete with it, where each worker has one thread).",
              "",
              f"2 workers against 1: {runs[1]['wall'] / runs[2]['wall']:.2f}x the triplets per minute; the simulation on 2 workers "
              f"against serial: {sim[0][1] / sim[1][1]:.2f}x." + (" A second worker process gains only the cores that are free: "
              f"with a load average above the {os.cpu_count()} cores, little." if max(load[0], load_end[0]) > (os.cpu_count() or 1) else ""),
              "",
              f"`simulate` at K = {args.trials:,} trials per noise level (sigma {', '.join(f'{s:g}' for s in args.sigmas)} px, "
              f"no peers, {simulation.TRIALS_PER_TASK:,} trials per task), including the cluster's start-up:",
              "",
              "| executor | wall s | trials / s |",
              "|---|---|---|"]
    for workers, seconds in sim:
        name = "serial (this process, the Rust core on every core)" if workers == 0 else f"LocalCluster, {workers} worker processes"
        lines.append(f"| {name} | {seconds:.1f} | {args.trials * len(args.sigmas) / seconds:,.0f} |")
    lines.append(END)
    section = "\n".join(lines)
    print(section)
    if not args.no_doc:
        replace_section(DOC, BEGIN, END, section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
