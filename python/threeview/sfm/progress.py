"""Progress of an ``sfm`` run: each stage named on stderr and timed (``StageTimer``), bars
(tqdm on stderr) for the long ones; silent when not verbose."""

from __future__ import annotations

import sys
import time


class StageTimer:
    """Calls a stage's function, naming it first; ``seconds``: wall time per stage name."""

    def __init__(self, verbose: bool):
        self.seconds, self.verbose = {}, verbose

    def __call__(self, name, fn, *a, **k):
        if self.verbose:
            print(f"threeview sfm: {name}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        out = fn(*a, **k)
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
        return out


def progress(iterable, *, total=None, desc: str = "", verbose: bool = True):
    if not verbose:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=f"  {desc}", leave=True, dynamic_ncols=True)
