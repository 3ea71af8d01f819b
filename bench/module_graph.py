"""The module graph of the Rust core: its circles, its floors, its long functions and files.

Reads the `crate::...` and `super::...` paths of `crates/threeview/src` (use lines and paths
written inline, test modules included), resolves re-exports of `lib.rs` (`crate::Camera`) to
the module that defines them, and prints:
- every circle of the import graph (a strongly connected set of modules), or "no circles";
- each module's floor: 0 for a module that imports none, else one above the highest module
  it imports (so no arrow can point up once there are no circles);
- with --sizes, the functions over 120 lines and the files over 600 lines in `crates/`.

A module declaring a child (`mod select;`) is not an import; using the child's items is.
Exit status 1 when there is a circle (or, with --sizes, an oversized function or file).

    python bench/module_graph.py [--sizes] [--edges]
"""

import re
import sys
from itertools import dropwhile
from pathlib import Path

from import_graph import circles  # the same Tarjan search over a module graph

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "crates" / "threeview" / "src"
MAX_FUNCTION_LINES = 120
MAX_FILE_LINES = 600


def module_of(path: Path) -> str:
    """`init/select.rs` -> `init::select`, `init/mod.rs` -> `init`, `lib.rs` -> `crate`."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "mod":
        parts.pop()
    if parts == ["lib"]:
        return "crate"
    return "::".join(parts)


def strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def use_paths(text: str) -> list[str]:
    """Every path of a `use` tree (braces expanded) and every inline path into the crate: from
    `crate::`, `super::`, `self::` or a child module the file declares (`mod bytes;`)."""
    children = re.findall(r"^\s*(?:pub(?:\([\w:]+\))?\s+)?mod\s+(\w+)\s*;", text, flags=re.M)
    starts = ("crate", "super", "self", *children)
    paths = []
    for tree in re.findall(r"\buse\s+([^;]+);", text):
        paths.extend(expand(re.sub(r"\s+", "", tree)))
    body = re.sub(r"\buse\s+[^;]+;", "", text)
    paths.extend(re.findall(r"(?<![\w$:])((?:" + "|".join(starts) + r")(?:::\w+)+)", body))
    # `use super::*` is a test module's view of its own file.
    return [p for p in paths if p.split("::")[0] in starts and p != "super::*"]


def expand(tree: str) -> list[str]:
    """`a::{b, c::{d, e}}` -> `a::b`, `a::c::d`, `a::c::e`."""
    if "{" not in tree:
        return [tree.split(" as ")[0]]
    head, rest = tree.split("{", 1)
    inner = rest[: rest.rfind("}")]
    items, depth, start = [], 0, 0
    for k, ch in enumerate(inner):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(inner[start:k])
            start = k + 1
    items.append(inner[start:])
    out = []
    for item in filter(None, items):
        out.extend(head + sub if sub != "self" else head.rstrip(":") for sub in expand(item))
    return out


def resolve(path: str, here: str, modules: set[str], reexports: dict[str, str]) -> str | None:
    """The module a path names or takes an item from (None for the crate root's own items)."""
    parts = path.split("::")
    own = here.split("::") if here != "crate" else []
    if parts[0] == "super":
        ups = len(parts) - len(list(dropwhile(lambda part: part == "super", parts)))
        parts = own[: len(own) - ups] + parts[ups:]
    elif parts[0] == "self":
        parts = own + parts[1:]
    elif parts[0] == "crate":
        parts = parts[1:]
    else:  # a child module of `here`
        parts = own + parts
    for n in range(len(parts), 0, -1):
        name = "::".join(parts[:n])
        if name in modules:
            return name
    if parts and parts[0] in reexports:
        return reexports[parts[0]]
    return None


def graph() -> dict[str, set[str]]:
    files = sorted(SRC.rglob("*.rs"))
    modules = {module_of(f) for f in files}
    lib = strip_comments((SRC / "lib.rs").read_text())
    reexports = {}
    for path in use_paths(lib):
        module = resolve(path, "crate", modules, {})
        if module is not None:
            reexports[path.split("::")[-1]] = module
    edges: dict[str, set[str]] = {}
    for f in files:
        here = module_of(f)
        if here == "crate":
            continue
        targets = {resolve(p, here, modules, reexports) for p in use_paths(strip_comments(f.read_text()))}
        edges[here] = {t for t in targets if t is not None and t != here and t != "crate"}
    return edges


def floors(edges: dict[str, set[str]]) -> dict[str, int]:
    floor: dict[str, int] = {}

    def of(v: str) -> int:
        if v not in floor:
            floor[v] = 0  # a guard against circles (reported separately)
            floor[v] = 1 + max((of(w) for w in edges.get(v, ())), default=-1)
        return floor[v]

    for v in edges:
        of(v)
    return floor


def oversized() -> list[str]:
    """Functions over MAX_FUNCTION_LINES and files over MAX_FILE_LINES lines in crates/ and fuzz/."""
    out = []
    for f in sorted([*(ROOT / "crates").rglob("*.rs"), *(ROOT / "fuzz").rglob("*.rs")]):
        if "target" in f.parts:
            continue
        lines = f.read_text().splitlines()
        name = f.relative_to(ROOT)
        if len(lines) > MAX_FILE_LINES:
            out.append(f"file {name}: {len(lines)} lines")
        for k, line in enumerate(lines):
            m = re.match(r"(\s*)(?:pub(?:\([\w:]+\))?\s+)?(?:const\s+)?(?:unsafe\s+)?fn\s+(\w+)", line)
            if not m or line.rstrip().endswith(";"):
                continue
            indent = m.group(1)
            # The function ends at the first closing brace at its own indentation.
            for end in range(k + 1, len(lines)):
                if lines[end].startswith(indent + "}") and not lines[end].startswith(indent + "} else"):
                    if end - k + 1 > MAX_FUNCTION_LINES:
                        out.append(f"function {name}:{k + 1} {m.group(2)}: {end - k + 1} lines")
                    break
    return out


def main() -> int:
    edges = graph()
    found = circles(edges)
    for c in found:
        print("circle: " + " <-> ".join(c))
    if not found:
        print("no circles")
        by_floor: dict[int, list[str]] = {}
        for module, floor in floors(edges).items():
            by_floor.setdefault(floor, []).append(module)
        for floor in sorted(by_floor):
            print(f"floor {floor}: {', '.join(sorted(by_floor[floor]))}")
    if "--edges" in sys.argv:
        for module in sorted(edges):
            print(f"{module} -> {', '.join(sorted(edges[module]))}")
    bad = oversized() if "--sizes" in sys.argv else []
    for line in bad:
        print(line)
    return 1 if found or bad else 0


if __name__ == "__main__":
    sys.exit(main())
