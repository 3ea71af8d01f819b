"""Puts the output of `threeview simulate -o OUT` into the docs: the figures into docs/figures and
OUT/summary.md (tables, the paper's claims judged on that run, date and commit) into the section
of docs/reproduction.md between the markers SIM_BEGIN and SIM_END. With --variant, the failures,
pooled errors and claims of a second run (another scene) go between VARIANT_BEGIN and VARIANT_END.

Run: .venv/bin/python bench/reproduction_docs.py OUT [--command "threeview simulate -o OUT"]
         [--variant OUT2 --variant-command "threeview simulate -o OUT2 --scene ..."]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIGURES = ("fig7_views.png", "fig8_focal.png", "fig9_translation.png", "fig10_rotation.png", "fig8_focal_per_camera.png",
           "fig9_translation_per_pair.png", "fig10_rotation_per_pair.png")
BEGIN, END = "<!-- SIM_BEGIN (written by bench/reproduction_docs.py) -->", "<!-- SIM_END -->"
VARIANT_BEGIN, VARIANT_END = "<!-- VARIANT_BEGIN (written by bench/reproduction_docs.py) -->", "<!-- VARIANT_END -->"
# The parts of a variant's summary that go into the docs (its heading lines start with these).
VARIANT_PARTS = ("## Failures", "## Pooled", "## The paper's claims")


def _as_subsections(summary: str, parts=None) -> str:
    """The summary without its title, its sections one level down (only ``parts`` if given)."""
    head, *sections = summary.replace("# Simulation summary (paper Sec. 10)\n", "", 1).split("\n## ")
    kept = [sec for sec in sections if parts is None or any(("## " + sec).startswith(p) for p in parts)]
    return head + "".join("\n### " + sec for sec in kept)


def _replace(doc: str, begin: str, end: str, body: str) -> str:
    if begin not in doc or end not in doc:
        raise SystemExit(f"docs/reproduction.md has no section marked {begin} ... {end}")
    a, b = doc.index(begin), doc.index(end) + len(end)
    return doc[:a] + f"{begin}\n{body}\n{end}" + doc[b:]


def main(argv: list[str]) -> int:
    if not argv or argv[0].startswith("--"):
        print(__doc__, file=sys.stderr)
        return 2
    out = Path(argv[0])
    command = argv[argv.index("--command") + 1] if "--command" in argv else f"threeview simulate -o {out}"
    summary = out / "summary.md"
    missing = [p for p in (summary, *(out / f for f in FIGURES)) if not p.exists()]
    if missing:
        print(f"not an output of `threeview simulate`: missing {', '.join(map(str, missing))}", file=sys.stderr)
        return 2
    for f in FIGURES:
        shutil.copyfile(out / f, REPO / "docs" / "figures" / f)
    doc_path = REPO / "docs" / "reproduction.md"
    doc = _replace(doc_path.read_text(), BEGIN, END, f"Command: `{command}`.\n" + _as_subsections(summary.read_text()))
    if "--variant" in argv:
        variant = Path(argv[argv.index("--variant") + 1]) / "summary.md"
        if not variant.exists():
            print(f"not an output of `threeview simulate`: missing {variant}", file=sys.stderr)
            return 2
        vcommand = argv[argv.index("--variant-command") + 1] if "--variant-command" in argv else "threeview simulate"
        doc = _replace(doc, VARIANT_BEGIN, VARIANT_END, f"Command: `{vcommand}`.\n" + _as_subsections(variant.read_text(), VARIANT_PARTS))
    doc_path.write_text(doc)
    print(f"wrote {doc_path} and {len(FIGURES)} figures into docs/figures")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
