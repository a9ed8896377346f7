"""The import graph of a Python package, read from its modules' own import statements.

    python tools/import_graph.py [PACKAGE_DIR] [--depth N] [--under PREFIX] [--all-edges]

prints the package-level graph (which subpackage or top-level module imports which;
modules folded to their first N name parts, default 2) as a Mermaid diagram, then the
import cycles among the modules (none, one hopes). --under keeps the modules under one
prefix (iec_motion.engines, say); an edge that a longer path implies is left out of the
diagram unless --all-edges (the graph has no cycle, so that drops no dependency).
docs/architecture.md shows its output; tests/test_architecture.py asserts on the same
graph.

Every import statement counts, wherever it stands: at the top, inside a function (a lazy
import) or under `if TYPE_CHECKING:`: each can tie two modules together. `from P import
x` is an edge to P and, where x is a module, to P.x, so `from . import x` in a
subpackage's module ties it to the subpackage's __init__ (what the project's
import-cycles hook counts too). Generated protobuf modules are left out.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

__all__ = ["cycles", "layers", "mermaid", "module_graph", "modules", "reduced"]

Graph = dict[str, set[str]]


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package at `root`."""
    out: dict[str, Path] = {}
    for path in sorted(root.rglob("*.py")):
        if path.name.endswith(("_pb2.py", "_pb2_grpc.py")):
            continue
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _imported(name: str, path: Path, tree: ast.AST) -> Iterable[str]:
    """The dotted names every import statement of a module names."""
    is_package = path.name == "__init__.py"
    here = name.split(".") if is_package else name.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = here[: len(here) - node.level + 1] if node.level else []
            dotted = ".".join(base + (node.module.split(".") if node.module else []))
            yield dotted
            yield from (f"{dotted}.{a.name}" for a in node.names)


def module_graph(root: Path) -> Graph:
    """Module -> the package's modules it imports (the top package itself left out:
    every module is inside it)."""
    mods = modules(root)
    top = root.name
    graph: Graph = {m: set() for m in mods}
    for name, path in mods.items():
        for target in _imported(name, path, ast.parse(path.read_text(encoding="utf-8"))):
            while target and target not in mods:
                target = target.rpartition(".")[0]
            if target and target != name and target != top:
                graph[name].add(target)
    return graph


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for v in sorted(graph):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return sorted(out)


def layers(graph: Mapping[str, set[str]], depth: int = 2) -> Graph:
    """The graph with every module folded into its first `depth` name parts
    (iec_motion.engines.generate.table -> iec_motion.engines at depth 2), self-edges
    dropped: which part of the package needs which."""

    def fold(m: str) -> str:
        return ".".join(m.split(".")[:depth])

    out: Graph = {}
    for m, targets in graph.items():
        out.setdefault(fold(m), set()).update(fold(t) for t in targets)
    for m, targets in out.items():
        targets.discard(m)
    return out


def reduced(graph: Mapping[str, set[str]]) -> Graph:
    """The graph without the edges a longer path implies (its transitive reduction,
    for an acyclic graph): what a reader of the diagram needs, no more."""

    def reach(start: str) -> set[str]:
        seen: set[str] = set()
        todo = [start]
        while todo:
            for w in graph.get(todo.pop(), ()):
                if w not in seen:
                    seen.add(w)
                    todo.append(w)
        return seen

    out: Graph = {}
    for m, targets in graph.items():
        implied = set().union(*(reach(t) for t in targets)) if targets else set()
        out[m] = {t for t in targets if t not in implied}
    return out


def mermaid(graph: Mapping[str, set[str]], top: str) -> str:
    """A Mermaid flowchart of the graph, names without the top package's prefix."""

    def short(m: str) -> str:
        return m.removeprefix(top + ".")

    def node(m: str) -> str:
        return short(m).replace(".", "_")

    lines = ["flowchart TD"]
    linked = {t for ts in graph.values() for t in ts}
    for m in sorted(graph):
        if graph[m] or m in linked:  # a module with no edge (the top __init__) is left out
            lines.append(f"    {node(m)}[{short(m)}]")
    for m in sorted(graph):
        for t in sorted(graph[m]):
            lines.append(f"    {node(m)} --> {node(t)}")
    return "\n".join(lines)


def diagram(
    graph: Mapping[str, set[str]],
    top: str,
    under: str = "",
    depth: int = 2,
    *,
    all_edges: bool = False,
) -> str:
    """The mermaid diagram of the modules under `under` (all: ""), folded to `depth`
    name parts, without the arrows a longer path implies unless `all_edges`."""
    shown = {
        m: {t for t in ts if t.startswith(under)} for m, ts in graph.items() if m.startswith(under)
    }
    folded = layers(shown, depth)
    return mermaid(folded if all_edges else reduced(folded), top)


def main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("package", nargs="?", default="server_py/iec_motion")
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--under", default="")
    p.add_argument("--all-edges", action="store_true")
    args = p.parse_args(argv[1:])
    root = Path(args.package).resolve()
    graph = module_graph(root)
    print(diagram(graph, root.name, args.under, args.depth, all_edges=args.all_edges))
    found = cycles(graph)
    print(f"\n{len(found)} import cycle(s) among {len(graph)} modules")
    for group in found:
        print("  " + ", ".join(group))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
