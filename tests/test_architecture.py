"""The package's shape, checked from its modules' own import statements (docs/architecture.md).

The graph is tools/import_graph.py's: every import statement counts, lazy ones inside
functions and `if TYPE_CHECKING:` ones included; `from P import x` ties a module to P
(and to P.x where x is a module).

What is checked:

- no import cycle among the modules of server_py/iec_motion;
- layers: a module imports only modules of its own layer or of those below it (LAYERS);
- the service names no engine. Precisely, no module under iec_motion/service/
  (a) imports a module under iec_motion/engines/ other than the registry
      (iec_motion.engines), the engine interface (engines.base), the shapes of an
      engine's preparation (engines.preparation) and the IEC core (engines.ga);
  (b) compares a value with an engine's kind or wire enum: no `==`, `!=`, `in`,
      `not in`, `is` or `match` case with "generate", "edit", "retrieve" (any kind in
      engines.KINDS) or pb.ENGINE_GENERATE / ENGINE_EDIT / ENGINE_RETRIEVE as an operand,
      alone or in a tuple, list or set literal. Tables that translate the wire's enums
      into kinds (convert.ENGINE_KINDS) are data, not branches, and are allowed;
- every engine's background preparation has a preparer of that name in the service,
  and the registry gives the work of that name in the shape its preparer runs;
- the diagrams in docs/architecture.md are those the imports make now;
- no file of the package is over MAX_LINES lines, generated protobuf code aside, but
  those in OVER_LIMIT_LEFT, each of which must still be over (the list only shrinks).
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "server_py" / "iec_motion"
sys.path.insert(0, str(ROOT / "tools"))

import import_graph  # noqa: E402

from iec_motion import engines  # noqa: E402

MAX_LINES = 600

#: Lowest first. A module is in the layer of the longest prefix that names it.
LAYERS: list[tuple[str, ...]] = [
    # motion data: reading, writing, geometry; and plumbing every layer may use
    (
        "errors",  # the refusals every layer raises, with their status
        "rotations",
        "kinematics",
        "motion",
        "bvh",
        "skeleton",
        "ops",
        "cache",
        "progress",
        "parallel",
        "lru",
    ),
    ("library", "names"),  # the library; the names a user reads for its entries
    ("engines",),  # pure numpy/scipy: no gRPC, no service
    ("proto", "service"),  # the wire and the server
    ("client", "rate", "cli", "__main__"),  # what people and programs run
]

#: Service modules may import these of the engines.
ENGINE_INTERFACE = {
    "iec_motion.engines",
    "iec_motion.engines.base",
    "iec_motion.engines.ga",
    "iec_motion.engines.preparation",
}

#: Files still over MAX_LINES, each being split by concern (issue 24): remove a file
#: from here once it is under; a file not listed must stay under. None is left: keep
#: it so (split a module that grows past the limit by concern).
OVER_LIMIT_LEFT: set[str] = set()

WIRE_ENUMS = {"ENGINE_GENERATE", "ENGINE_EDIT", "ENGINE_RETRIEVE"}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph.module_graph(PACKAGE)


def _layer(module: str) -> int:
    rest = module.removeprefix("iec_motion.").split(".")
    for n, names in enumerate(LAYERS):
        if rest[0] in names:
            return n
    raise AssertionError(f"{module} is in no layer: add its name to LAYERS")


def _service_modules(graph: dict[str, set[str]]) -> list[str]:
    return sorted(m for m in graph if m.startswith("iec_motion.service."))


def test_the_graph_sees_lazy_and_type_checking_imports(graph: dict[str, set[str]]) -> None:
    # Guards the checks below: a graph blind to these would find no cycle anywhere.
    assert "iec_motion.library" in graph["iec_motion.engines.retrieve"]  # TYPE_CHECKING
    assert "iec_motion.library" in graph["iec_motion.engines.retrieve"]  # and lazy
    assert "iec_motion.service.server" in graph["iec_motion.cli"]  # lazy
    assert import_graph.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [
        ["a", "b", "c"]
    ]


def test_no_import_cycles(graph: dict[str, set[str]]) -> None:
    assert import_graph.cycles(graph) == []


def test_each_module_imports_only_its_layer_and_below(graph: dict[str, set[str]]) -> None:
    wrong = sorted(
        f"{m} -> {t}"
        for m, targets in graph.items()
        if m != "iec_motion"
        for t in targets
        if _layer(t) > _layer(m)
    )
    assert wrong == []


def test_the_service_imports_no_engine_module(graph: dict[str, set[str]]) -> None:
    importing = {
        m: sorted(
            t for t in graph[m] if t.startswith("iec_motion.engines") and t not in ENGINE_INTERFACE
        )
        for m in _service_modules(graph)
    }
    importing = {m: ts for m, ts in importing.items() if ts}
    assert importing == {}


def _names_an_engine(node: ast.expr, kinds: set[str]) -> bool:
    if isinstance(node, ast.Constant):
        return isinstance(node.value, str) and node.value in kinds
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return any(_names_an_engine(e, kinds) for e in node.elts)
    if isinstance(node, ast.Attribute):
        return node.attr in WIRE_ENUMS
    if isinstance(node, ast.Name):
        return node.id in WIRE_ENUMS
    return False


def _engine_branches(path: Path, kinds: set[str]) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        operands: list[ast.expr] = []
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
        elif isinstance(node, ast.MatchValue):
            operands = [node.value]
        if any(_names_an_engine(x, kinds) for x in operands):
            out.append(f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', '?')}")
    return out


def test_the_service_branches_on_no_engine() -> None:
    kinds = set(engines.KINDS)
    found = [
        b for p in sorted((PACKAGE / "service").rglob("*.py")) for b in _engine_branches(p, kinds)
    ]
    assert found == []
    # The check itself finds such branches.
    sample = ast.parse(
        'if kind == "generate" or k in ("x", "edit") or e is pb.ENGINE_RETRIEVE:\n    pass'
    )
    compares = [n for n in ast.walk(sample) if isinstance(n, ast.Compare)]
    assert len(compares) == 3
    assert all(any(_names_an_engine(x, kinds) for x in [c.left, *c.comparators]) for c in compares)


def test_every_engine_preparation_has_its_preparer() -> None:
    from iec_motion.engines.preparation import PerLibrary, PerOptions
    from iec_motion.service.preparation import TablePreparer
    from iec_motion.service.readiness import IndexPreparer

    classes = [engines.engine_class(k) for k in engines.KINDS]
    assert [c.kind for c in classes] == list(engines.KINDS)
    wanted = {c.preparation for c in classes if c.preparation}
    assert wanted == {TablePreparer.name, IndexPreparer.name}
    # What each preparer runs, found by name through the registry, in its shape.
    assert isinstance(engines.preparation_work(TablePreparer.name), PerOptions)
    assert isinstance(engines.preparation_work(IndexPreparer.name), PerLibrary)
    assert all((c.preparation_work() is None) == (not c.preparation) for c in classes)


def test_no_file_over_the_line_limit() -> None:
    lengths = {
        p.relative_to(PACKAGE).as_posix(): len(p.read_text(encoding="utf-8").splitlines())
        for p in PACKAGE.rglob("*.py")
        if not p.name.endswith(("_pb2.py", "_pb2_grpc.py"))
    }
    over = {name for name, n in lengths.items() if n > MAX_LINES}
    assert over - OVER_LIMIT_LEFT == set(), {n: lengths[n] for n in over - OVER_LIMIT_LEFT}
    assert OVER_LIMIT_LEFT - over == set(), "now under the limit: unlist it"


def test_the_diagrams_in_the_docs_are_the_imports(graph: dict[str, set[str]]) -> None:
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    shown = re.findall(r"```mermaid\n(.*?)```", text, flags=re.S)
    made = [
        import_graph.diagram(graph, "iec_motion"),
        import_graph.diagram(graph, "iec_motion", "iec_motion.engines", 4),
    ]
    # Out of date: paste `python tools/import_graph.py [--under iec_motion.engines
    # --depth 4]` (the lines before its cycle count) into the document.
    assert [s.strip() for s in shown[:2]] == [m.strip() for m in made]
