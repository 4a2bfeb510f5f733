"""The package's structure: imports flow one way, functions stay short, the library
never reaches into the benchmark layer."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

import formqp
import formqp.obstacles
from formqp.model.constraints import ACCELERATION_ONLY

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


def test_no_function_over_the_limit():
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                assert node.end_lineno is not None
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{rel}:{node.lineno} {node.name}: {lines} lines")
    assert not long, long



# ---------------------------------------------------------------------------
# Every reader of constraints knows every constraint class


def _subclasses(cls: type) -> list[type]:
    out = []
    for sub in cls.__subclasses__():
        out += [sub, *_subclasses(sub)]
    return out


# The move: start (0, 0), (0, 1); the goal turned by 90° and shifted by (2, 0). The
# straight, unconstrained plan breaks every sample below.
_START = np.array([[0.0, 0.0], [0.0, 1.0]])
_GOAL = np.array([[2.0, 0.0], [1.0, 0.0]])
_LEFT = ((-3.0, -3.0), (0.5, -3.0), (0.5, 3.0), (-3.0, 3.0))


def _samples() -> dict[type, formqp.Constraint]:
    from formqp import (
        AgentSpeed,
        CentroidBox,
        CentroidSpeed,
        Corridor,
        HeadingRange,
        Obstacle,
        Region,
        TurnRate,
        Waypoint,
    )

    samples = [CentroidBox(upper=(1.0, math.inf)), CentroidSpeed(0.5), TurnRate(0.5),
               HeadingRange(upper=0.5), Waypoint(time=0.5, centroid=(0.0, 3.0)),
               AgentSpeed(0.5), Region(vertices=_LEFT),
               Obstacle(vertices=((0.6, 0.1), (0.9, 0.1), (0.75, 0.4)), clearance=0.5),
               Corridor(regions=(Region(vertices=_LEFT),)),
               # Only for dynamics="acceleration": the velocity readers refuse them.
               formqp.CentroidAcceleration(0.5), formqp.AngularAcceleration(0.5),
               formqp.AgentAcceleration(0.5)]
    return {type(c): c for c in samples}


class _Unknown(formqp.Constraint):
    """A constraint no reader was written for."""


def _every_class() -> list[type]:
    return [c for c in _subclasses(formqp.Constraint) if c is not _Unknown]


def test_every_constraint_class_has_a_sample():
    """A new Constraint subclass must be added to the samples, and so to the checks below."""
    assert set(_every_class()) == set(_samples())


def _refused(exc: BaseException, cls: type) -> bool:
    """A clear refusal: one of formqp's errors, naming the class."""
    return isinstance(exc, formqp.FormqpError) and cls.__name__ in str(exc)


def _problem(constraints: tuple) -> object:
    from formqp.model.problem import reduced_problem

    return reduced_problem(formqp.make_formation(_START, _GOAL), 1.0, 8, 0, constraints)


def _qp_size(constraints: tuple) -> int:
    from formqp.qp.assembly import assemble

    qp = assemble(_problem(constraints))
    return int(qp.A.shape[0] + qp.n_cones)


def _cvxpy_size(constraints: tuple) -> int:
    import dataclasses

    from formqp.qp.assembly import assemble
    from formqp.solvers.cvxpy_backend import build

    # The model reads the problem's constraints, not the QP's rows: give it the
    # constraint even where the assembly refuses it.
    qp = assemble(_problem(()))
    qp = dataclasses.replace(qp, problem=dataclasses.replace(qp.problem,
                                                             constraints=constraints))
    return len(build(qp)[0].constraints)


def _ipopt_size(constraints: tuple) -> int:
    from formqp.bench.baselines.nonconvex import solve_nonconvex

    corridors = sum(isinstance(c, formqp.Corridor) for c in constraints)
    r = solve_nonconvex(_START, _GOAL, 1.0, 8, constraints=constraints,
                        switch_nodes=[[]] * corridors or None,
                        ipopt_options={"max_iter": 2})
    return r.n_constraints


_MODEL_READERS = {"qp assembly": _qp_size, "cvxpy model": _cvxpy_size,
                  "IPOPT non-convex baseline": _ipopt_size}


@pytest.mark.parametrize("reader", list(_MODEL_READERS))
@pytest.mark.parametrize("cls", [*_every_class(), _Unknown], ids=lambda c: c.__name__)
def test_every_model_reader_models_or_refuses_every_constraint(reader, cls):
    """A reader either adds rows for the constraint or refuses it with a FormqpError
    that names it; it never drops it silently."""
    if reader == "cvxpy model":
        pytest.importorskip("cvxpy")
    if reader.startswith("IPOPT"):
        pytest.importorskip("casadi")
    size = _MODEL_READERS[reader]
    con = _Unknown() if cls is _Unknown else _samples()[cls]
    base = size(())
    try:
        with_it = size((con,))
    except Exception as exc:
        assert _refused(exc, cls), f"{reader} fails on {cls.__name__} unclearly: {exc!r}"
        return
    assert cls is not _Unknown, f"{reader} accepted a constraint it cannot know"
    assert with_it > base, f"{reader} silently skips {cls.__name__}"


@pytest.mark.parametrize("cls", [*_every_class(), _Unknown], ids=lambda c: c.__name__)
def test_the_checks_measure_every_constraint(cls):
    """The checks on recovered paths report each constraint, and the straight plan,
    which breaks every sample, is found to break it."""
    from formqp.recovery.checks import constraint_violations

    p = formqp.closed_form(_START, _GOAL, 1.0, 8)
    con = _Unknown() if cls is _Unknown else _samples()[cls]
    path = formqp.Plan(formation=p.formation, times=p.times, centroid=p.centroid,
                       heading=p.heading, solution=p.solution, constraints=(con,))
    try:
        found = constraint_violations(path)
    except Exception as exc:
        assert _refused(exc, cls), f"the checks fail on {cls.__name__} unclearly: {exc!r}"
        return
    assert cls is not _Unknown, "the checks accepted a constraint they cannot know"
    assert found[con.label()] > 1e-3, found


@pytest.mark.parametrize("cls", _every_class(), ids=lambda c: c.__name__)
def test_the_full_problem_takes_no_constrained_case(cls):
    """The full 2N-state problem models no constraint: the comparison's registry
    declares that it applies to unconstrained cases only."""
    pytest.importorskip("casadi")
    from formqp.bench.cases import Case
    from formqp.bench.methods import FULL_PROBLEM, available_methods
    from formqp.bench.rows import prepare

    full = next(m for m in available_methods() if m.name == FULL_PROBLEM)
    free = Case(name="free", family="test", start=_START, goal=_GOAL, duration=1.0, steps=8)
    assert full.takes(prepare(free))
    if cls in formqp.obstacles.GEOMETRIC:
        return  # not one QP: never a case of the QP comparison (see test_compare)
    if cls in ACCELERATION_ONLY:
        return  # only with dynamics="acceleration", which the QP comparison leaves out
    case = Case(name=cls.__name__, family="test", start=_START, goal=_GOAL, duration=1.0,
                steps=8, constraints=(_samples()[cls],))
    assert not full.takes(prepare(case))
