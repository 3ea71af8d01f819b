"""The Python package's import circles and cross-module private imports, from the source alone
(stdlib ``ast``, nothing imported):

    python bench/import_graph.py [FILE_OR_FOLDER ...]   # default: python/threeview tests bench

Prints each circle of ``threeview`` modules importing one another (imports inside functions
count: they still tie the modules together), then each use of another module's private name
(``from m import _name`` or ``m._name`` on an imported module ``m``). Private modules
(``threeview._core``, ``threeview._validate``) are the package's internals: importing them is
not a private name. Exit status 1 when it found anything."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = ROOT / "python"
DEFAULT_PATHS = [PACKAGE_DIR / "threeview", ROOT / "tests", ROOT / "bench"]


def module_name(path: Path) -> str:
    """``threeview.sfm.run`` for a package file; the file's stem for tests and benches."""
    try:
        parts = list(path.relative_to(PACKAGE_DIR).with_suffix("").parts)
    except ValueError:
        return path.stem
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> set[str]:
    names = {module_name(p) for p in (PACKAGE_DIR / "threeview").rglob("*.py")}
    return names | {f"threeview.{p.name.split('.')[0]}" for p in (PACKAGE_DIR / "threeview").glob("_*.so")}


def absolute(module: str, level: int, target: str | None, is_package: bool) -> str:
    """The absolute name of a relative import's ``target``."""
    if level == 0:
        return target or ""
    base = module.split(".")
    base = base[: len(base) - level + (1 if is_package else 0)]
    return ".".join(base + ([target] if target else []))


def scan(path: Path, modules: set[str]):
    """(modules this file imports, [(line, what)] private names it uses)."""
    me = module_name(path)
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == "__init__.py"
    imports, private, aliases = set(), [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    imports.add(a.name)
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom):
            source = absolute(me, node.level, node.module, is_package)
            for a in node.names:
                full = f"{source}.{a.name}"
                if full in modules:  # a submodule
                    imports.add(full)
                    aliases[a.asname or a.name] = full
                elif source in modules:
                    imports.add(source)
                    if a.name.startswith("_") and not a.name.startswith("__") and source != me:
                        private.append((node.lineno, f"from {source} import {a.name}"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            chain, base = [node.attr], node.value
            while isinstance(base, ast.Attribute):
                chain.append(base.attr)
                base = base.value
            if isinstance(base, ast.Name) and base.id in aliases:
                owner = ".".join([aliases[base.id], *reversed(chain[1:])])
                if owner in modules and f"{owner}.{node.attr}" not in modules and owner != me:
                    private.append((node.lineno, f"{owner}.{node.attr}"))
    return imports - {me}, sorted(set(private))


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def main(argv: list[str]) -> int:
    sys.setrecursionlimit(10_000)
    paths = [Path(a).resolve() for a in argv] or DEFAULT_PATHS
    files = sorted({f for p in paths for f in ([p] if p.is_file() else p.rglob("*.py"))})
    modules = package_modules()
    graph, problems = {}, 0
    for f in sorted((PACKAGE_DIR / "threeview").rglob("*.py")):
        graph[module_name(f)] = scan(f, modules)[0]
    for component in circles(graph):
        problems += 1
        print("circle: " + " <-> ".join(component))
    for f in files:
        for line, what in scan(f, modules)[1]:
            problems += 1
            print(f"private: {f.relative_to(ROOT)}:{line}: {what}")
    if not problems:
        print("no import circles, no cross-module private imports")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
