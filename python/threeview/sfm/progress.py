"""Progress bars (tqdm on stderr) for the long stages; silent when not verbose."""

from __future__ import annotations


def progress(iterable, *, total=None, desc: str = "", verbose: bool = True):
    if not verbose:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=f"  {desc}", leave=True, dynamic_ncols=True)
