"""The decomposition's results as NamedTuples built by `tuple.__new__` (kept) against frozen
`#[pyclass]` objects holding Rust values (the prototype of this commit, switched by
`_core._use_pyclass_results`), on the problems and timing of bench/bench_decompose.py.

The machine is shared and loaded, so both kinds are timed in the same run, alternating call by
call (A B, then B A, ...: both see the same load); each figure is bench_decompose's (median over
300 problems of each problem's best of 20 calls of that kind). Also timed: reading the fields
a caller reads (cameras[1].focal_length, R, focal.condition, motion.converged, pairs[0].fixating,
warnings) from one result.

Run: nice -n 10 .venv/bin/python bench/compare_result_types.py [--no-write]; writes its section
of docs/architecture.md and bench/results.json.
"""

from __future__ import annotations

import sys
import time
from typing import Callable

import numpy as np

import threeview
from threeview import _core
from bench_decompose import CASES, problems
from record import ROOT, Figure, record

KINDS = ("namedtuple", "pyclass")
REPS = 20


def read_fields(r) -> None:
    r.cameras[1].focal_length, r.cameras[1].R, r.focal.condition, r.motion.converged, r.pairs[0].fixating, r.warnings


def best_us_alternating(fns: dict[str, Callable[[], object]], reps: int) -> dict[str, float]:
    """Each kind's best time of its call over ``reps`` calls, the kinds alternating call by call;
    the result kind is switched before each call, outside the timed part."""
    best = dict.fromkeys(fns, float("inf"))
    try:
        for rep in range(reps):
            for kind in KINDS if rep % 2 == 0 else KINDS[::-1]:
                _core._use_pyclass_results(kind == "pyclass")
                t = time.perf_counter()
                fns[kind]()
                best[kind] = min(best[kind], time.perf_counter() - t)
    finally:
        _core._use_pyclass_results(False)
    return {k: v * 1e6 for k, v in best.items()}


def decompose(p):
    return threeview.decompose(*p[1], *p[2], image_size=p[0].image_size)


def main() -> None:
    figures = []
    lines = ["| | NamedTuple (`tuple.__new__`) | frozen `#[pyclass]` | pyclass / NamedTuple (median over the problems) |", "|---|---|---|---|"]
    for key, label, sigma in CASES:
        per_problem = [best_us_alternating({k: lambda: decompose(p) for k in KINDS}, REPS) for p in problems(sigma, 300)]
        nt, pc = (float(np.median([b[k] for b in per_problem])) for k in KINDS)
        ratio = float(np.median([b["pyclass"] / b["namedtuple"] for b in per_problem]))
        figures += [Figure(f"result_types.namedtuple.{key}_us", f"Python threeview.decompose, NamedTuple results, {label}", nt, "us"),
                    Figure(f"result_types.pyclass.{key}_us", f"Python threeview.decompose, pyclass results, {label}", pc, "us")]
        lines.append(f"| `threeview.decompose`, {label} | {nt:.1f} us | {pc:.1f} us | {ratio:.3f} |")
    p = problems(0.0, 1)[0]
    results = {}
    for kind in KINDS:
        _core._use_pyclass_results(kind == "pyclass")
        results[kind] = decompose(p)
    read = best_us_alternating({k: (lambda r=results[k]: read_fields(r)) for k in KINDS}, 4000)
    figures += [Figure("result_types.namedtuple.read_us", "reading six fields of a result, NamedTuple", read["namedtuple"], "us"),
                Figure("result_types.pyclass.read_us", "reading six fields of a result, pyclass", read["pyclass"], "us")]
    lines.append(f"| reading six fields of one result (best of 4000) | {read['namedtuple']:.2f} us | {read['pyclass']:.2f} us | "
                 f"{read['pyclass'] / read['namedtuple']:.3f} |")
    record("result-types", "bench/compare_result_types.py", figures, "\n".join(lines), write="--no-write" not in sys.argv,
           docs=ROOT / "docs" / "architecture.md")


if __name__ == "__main__":
    main()
