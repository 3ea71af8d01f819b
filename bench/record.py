"""Benchmarks write their own figures: each run prints every figure beside its target and the
previous recorded figure, stores it in ``bench/results.json`` (machine-readable, committed) and
rewrites its generated section of ``docs/benchmarks.md`` (between ``<!-- generated: NAME -->``
and ``<!-- /generated: NAME -->``) with the date, the commit and the machine.

Figures typed into the docs by hand went stale unnoticed (issue 20); a figure here exists only
because a script measured it.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results.json"
DOCS = ROOT / "docs" / "benchmarks.md"


@dataclass(frozen=True)
class Figure:
    key: str  # stable identifier, e.g. "decompose.rust.exact_us"
    label: str
    value: float
    unit: str
    #: A bound the figure must meet (an issue's target), or None.
    target: float | None = None
    #: "lower" when smaller is better (times), "higher" for rates.
    better: str = "lower"

    def meets(self) -> bool | None:
        if self.target is None:
            return None
        return self.value <= self.target if self.better == "lower" else self.value >= self.target


def commit() -> str:
    """Short commit hash, with "+changes" when the work tree differs from it."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        return head + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    """CPU model, cores and the 1-minute load average (a loaded machine inflates times)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}"


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def report_line(fig: Figure, previous: dict | None) -> str:
    parts = [f"{fig.label}: {_fmt(fig.value)} {fig.unit}"]
    met = fig.meets()
    if met is not None:
        bound = "<=" if fig.better == "lower" else ">="
        parts.append(f"target {bound} {_fmt(fig.target)} {'met' if met else 'NOT MET'}")
    if previous:
        change = fig.value / previous["value"] - 1 if previous["value"] else float("nan")
        parts.append(f"previous {_fmt(previous['value'])} ({change:+.0%}, {previous['date']}, {previous['commit']})")
    return "; ".join(parts)


def record(section: str, script: str, figures: list[Figure], body_markdown: str, *, write: bool = True, doc: Path = DOCS) -> None:
    """Print the figures beside target and previous value; unless ``write`` is False, store
    them and replace the generated section ``section`` of ``doc`` (docs/benchmarks.md unless
    a page of its own) by ``body_markdown`` under a line naming the script, date, commit and
    machine."""
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    stamp = {"date": _dt.date.today().isoformat(), "commit": commit(), "machine": machine()}
    print(f"\n{section} ({stamp['date']}, commit {stamp['commit']}, {stamp['machine']}):")
    for fig in figures:
        print("  " + report_line(fig, results.get(fig.key)))
    if not write:
        return
    for fig in figures:
        results[fig.key] = {"value": fig.value, "unit": fig.unit, "target": fig.target, "label": fig.label} | stamp
    RESULTS.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    header = f"*Written by `{script}` on {stamp['date']}, commit {stamp['commit']}, {stamp['machine']}.*\n\n"
    begin, end = f"<!-- generated: {section} -->", f"<!-- /generated: {section} -->"
    replace_section(doc, begin, end, f"{begin}\n{header}{body_markdown.rstrip()}\n{end}")
    print(f"  -> {RESULTS.relative_to(ROOT)}, {doc.relative_to(ROOT)} section {section!r}")


def best(fn, repeat: int, clock=time.perf_counter):
    """The smallest time of ``repeat`` calls of ``fn`` by ``clock`` (wall time by default;
    ``time.thread_time`` for the calling thread's CPU), and the last call's result."""
    times, out = [], None
    for _ in range(repeat):
        start = clock()
        out = fn()
        times.append(clock() - start)
    return min(times), out


def replace_section(doc: Path, begin: str, end: str, block: str) -> None:
    """Replace everything from the line ``begin`` to the line ``end`` of ``doc`` by ``block``
    (which carries the markers again). A doc without them is an error naming them: a section
    appended at the end of a page would be in the wrong place."""
    text = doc.read_text()
    pattern = re.compile(re.escape(begin) + ".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{doc.relative_to(ROOT)} has no section marked {begin!r} ... {end!r}: add the two marker lines where it belongs")
    doc.write_text(pattern.sub(lambda _: block, text, count=1))


def target_cell(fig: Figure) -> str:
    if fig.target is None:
        return ""
    bound = "<=" if fig.better == "lower" else ">="
    return f"{bound} {_fmt(fig.target)} ({'met' if fig.meets() else 'not met'})"
