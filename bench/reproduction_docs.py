"""Puts the output of `threeview simulate -o OUT` into the docs: the figures into docs/figures and
OUT/summary.md (tables, the paper's claims judged on that run, date and commit) into the section
of docs/reproduction.md between the markers SIM_BEGIN and SIM_END.

Run: .venv/bin/python bench/reproduction_docs.py OUT [--command "threeview simulate -o OUT"]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIGURES = ("fig7_views.png", "fig8_focal.png", "fig9_translation.png", "fig10_rotation.png", "fig8_focal_per_camera.png",
           "fig9_translation_per_pair.png", "fig10_rotation_per_pair.png")
BEGIN, END = "<!-- SIM_BEGIN (written by bench/reproduction_docs.py) -->", "<!-- SIM_END -->"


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
    # The summary's own title becomes a sub-heading of the document.
    body = summary.read_text().replace("# Simulation summary (paper Sec. 10)\n", "", 1).replace("\n## ", "\n### ")
    doc_path = REPO / "docs" / "reproduction.md"
    doc = doc_path.read_text()
    if BEGIN not in doc or END not in doc:
        print(f"{doc_path} has no section marked {BEGIN} ... {END}", file=sys.stderr)
        return 2
    a, b = doc.index(BEGIN), doc.index(END) + len(END)
    doc_path.write_text(doc[:a] + f"{BEGIN}\nCommand: `{command}`.\n{body}\n{END}" + doc[b:])
    print(f"wrote {doc_path} and {len(FIGURES)} figures into docs/figures")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
