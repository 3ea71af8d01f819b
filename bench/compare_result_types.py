"""The decomposition's results as NamedTuples built by `tuple.__new__` (kept) against frozen
`#[pyclass]` objects holding Rust values (the prototype of this commit, switched by
`_core._use_pyclass_results`), on the problems and timing of bench/bench_decompose.py.

The machine is shared and loaded, so both kinds are timed in the same run, alternating in
rounds (A B B A ...), and each figure is the median over the rounds of bench_decompose's figure
(median over 300 problems of each problem's best of 20 calls). Also timed: reading the fields
a caller reads (cameras[1].focal_length, R, focal.condition, motion.converged, pairs[0].fixating,
warnings) from one result.

Run: nice -n 10 .venv/bin/python bench/compare_result_types.py [--no-write]; writes its section
of docs/architecture.md and bench/results.json.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import threeview
from threeview import _core
from bench_decompose import CASES, median_best_us, problems
from record import ROOT, Figure, record

ROUNDS = 8
KINDS = ("namedtuple", "pyclass")


def read_fields(r) -> None:
    r.cameras[1].focal_length, r.cameras[1].R, r.focal.condition, r.motion.converged, r.pairs[0].fixating, r.warnings


def access_us(result, reps: int = 2000) -> float:
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        read_fields(result)
        best = min(best, time.perf_counter() - t)
    return best * 1e6


def main() -> None:
    cases = [(key, label, problems(sigma, 300)) for key, label, sigma in CASES]
    call = {(k, key): [] for k in KINDS for key, _, _ in cases}
    access = {k: [] for k in KINDS}
    try:
        for rnd in range(ROUNDS):
            for kind in KINDS if rnd % 2 == 0 else KINDS[::-1]:
                _core._use_pyclass_results(kind == "pyclass")
                for key, _, ps in cases:
                    call[kind, key].append(median_best_us(lambda p: threeview.decompose(*p[1], *p[2], image_size=p[0].image_size), ps))
                p = cases[0][2][0]
                access[kind].append(access_us(threeview.decompose(*p[1], *p[2], image_size=p[0].image_size)))
    finally:
        _core._use_pyclass_results(False)
    med = lambda v: float(np.median(v))  # noqa: E731
    figures = []
    lines = ["| | NamedTuple (`tuple.__new__`) | frozen `#[pyclass]` | pyclass / NamedTuple (median of the rounds' ratios) |", "|---|---|---|---|"]
    for key, label, _ in cases:
        nt, pc = call["namedtuple", key], call["pyclass", key]
        ratio = med([b / a for a, b in zip(nt, pc)])
        figures += [Figure(f"result_types.namedtuple.{key}_us", f"Python threeview.decompose, NamedTuple results, {label}", med(nt), "us"),
                    Figure(f"result_types.pyclass.{key}_us", f"Python threeview.decompose, pyclass results, {label}", med(pc), "us")]
        lines.append(f"| `threeview.decompose`, {label} | {med(nt):.1f} us | {med(pc):.1f} us | {ratio:.3f} |")
    nt, pc = access["namedtuple"], access["pyclass"]
    figures += [Figure("result_types.namedtuple.read_us", "reading six fields of a result, NamedTuple", med(nt), "us"),
                Figure("result_types.pyclass.read_us", "reading six fields of a result, pyclass", med(pc), "us")]
    lines.append(f"| reading six fields of one result | {med(nt):.2f} us | {med(pc):.2f} us | {med([b / a for a, b in zip(nt, pc)]):.3f} |")
    lines.append(f"\n{ROUNDS} alternating rounds; each round's call figure is bench_decompose's (median over 300 problems of the best of 20 calls).")
    record("result-types", "bench/compare_result_types.py", figures, "\n".join(lines), write="--no-write" not in sys.argv,
           docs=ROOT / "docs" / "architecture.md")


if __name__ == "__main__":
    main()
