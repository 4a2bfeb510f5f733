"""The package's structure: imports flow one way, functions stay short, the library
never reaches into the benchmark layer."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "formqp"

#: Longest function allowed, in lines (the house style asks for about 120).
MAX_FUNCTION_LINES = 150


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The formqp modules that module ``name`` imports anywhere in its text: at the top,
    inside functions, under ``TYPE_CHECKING``; ``from pkg import mod`` counts as ``mod``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            targets = [source] + [f"{source}.{alias.name}" for alias in node.names]
        else:
            continue
        for target in targets:
            # `import formqp.a.b` names formqp.a.b; keep the longest known prefix.
            parts = target.split(".")
            for end in range(len(parts), 0, -1):
                candidate = ".".join(parts[:end])
                if candidate in known:
                    if candidate != name:
                        found.add(candidate)
                    break
    return found


def _graph() -> nx.DiGraph:
    modules = _modules()
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for name, path in modules.items():
        graph.add_edges_from((name, target) for target in _imports(name, path, set(modules)))
    return graph


def test_the_import_graph_is_read_right():
    """The graph sees imports of every kind, so that the checks below can fail."""
    graph = _graph()
    # A plain relative import, one inside a function, one of a sibling package's module.
    assert graph.has_edge("formqp.planner", "formqp.obstacles")
    assert graph.has_edge("formqp.cli", "formqp.bench.cli")
    assert graph.has_edge("formqp.bench.report", "formqp.bench.obstacle_compare")
    assert graph.has_edge("formqp.io.batch", "formqp.io.discovery")
    # A cycle put in by hand is found.
    looped = graph.copy()
    looped.add_edge("formqp.errors", "formqp.planner")
    assert not nx.is_directed_acyclic_graph(looped)


def test_no_import_cycle():
    graph = _graph()
    cycles = sorted(nx.simple_cycles(graph), key=len)
    assert not cycles, "import cycles:\n" + "\n".join(
        " -> ".join([*c, c[0]]) for c in cycles[:10])


def test_the_library_never_imports_the_benchmark_layer():
    graph = _graph()
    library = [n for n in graph if not n.startswith("formqp.bench") and n != "formqp.cli"]
    bad = [(a, b) for a in library for b in graph.successors(a) if b.startswith("formqp.bench")]
    assert not bad, bad
    # Not even through another module: only the command line reaches bench/.
    reach = {n for a in library for n in nx.descendants(graph, a)}
    assert not any(n.startswith("formqp.bench") for n in reach)


# Functions that are being split in their own layer's work; every other function is held
# to the limit, and so is every new one.
_BEING_SPLIT = {("formqp/obstacles/scp.py", "_step_qp")}


def test_no_function_over_the_limit():
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                assert node.end_lineno is not None
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES and (rel, node.name) not in _BEING_SPLIT:
                    long.append(f"{rel}:{node.lineno} {node.name}: {lines} lines")
    assert not long, long

