"""Every constraint, on every kind of plan, with windows that end between nodes.

The native assemblers read each constraint through one table
(:data:`formqp.qp.canon.CANON_METHODS`); the cvxpy models write the problem again from
the constraint objects. Both must give the same optimum, and the plan must keep the
constraint on the agent paths themselves, measured in the window between nodes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import formqp
from formqp import (
    AgentAcceleration,
    AgentSpeed,
    AngularAcceleration,
    CentroidAcceleration,
    CentroidBox,
    CentroidSpeed,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from formqp.model.constraints import Constraint
from formqp.qp.canon import CANON_METHODS
from formqp.solvers.base import Status

TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.8, 0.3]])
SHIFT = np.array([4.0, 0.0, 1.0])
TURN = 1.0
STEPS = 10


def _yaw(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])[:points.shape[1],
                                                                 :points.shape[1]]
    centre = points.mean(axis=0)
    return (points - centre) @ rot.T + centre


#: kind of plan -> (dimension, dynamics)
KINDS = {"planar": (2, "velocity"), "3-D": (3, "velocity"),
         "smooth planar": (2, "acceleration"), "smooth 3-D": (3, "acceleration")}
#: Windows that end (and start) between the nodes of a 10-step, 1 s plan.
WINDOWS = {"to 0.505": (None, 0.505), "0.15 to 0.455": (0.15, 0.455)}


def _constraint(name: str, dim: int, start: float | None, end: float) -> Constraint:
    """One constraint of each class, tight for the motion of the tests."""
    window = {"start": start, "end": end}
    big = (10.0,) * dim
    return {
        "box": lambda: CentroidBox(lower=tuple(-b for b in big), upper=(1.5, *big[1:]),
                                   **window),
        "heading": lambda: HeadingRange(lower=-1.0, upper=0.3, **window),
        "waypoint": lambda: Waypoint(time=end, centroid=(1.0, 0.6, 0.3)[:dim], heading=0.2),
        "turn-rate": lambda: TurnRate(max=0.6, **window),
        "centroid-speed": lambda: CentroidSpeed(max=3.0, **window),
        "agent-speed": lambda: AgentSpeed(max=3.5, **window),
        "centroid-acceleration": lambda: CentroidAcceleration(max=15.0, **window),
        "angular-acceleration": lambda: AngularAcceleration(max=3.5, **window),
        "agent-acceleration": lambda: AgentAcceleration(max=18.0, **window),
    }[name]()


NAMES = ["box", "heading", "waypoint", "turn-rate", "centroid-speed", "agent-speed",
         "centroid-acceleration", "angular-acceleration", "agent-acceleration"]


def test_the_table_reads_every_constraint_class() -> None:
    """Each public constraint class of the reduced problem has one reading."""
    readable = {cls for cls in vars(formqp.model.constraints).values()
                if isinstance(cls, type) and issubclass(cls, Constraint) and cls is not Constraint}
    assert readable == set(CANON_METHODS)
    assert {type(_constraint(n, 2, None, 0.5)) for n in NAMES} == readable


#: Acceleration limits only apply to smooth plans.
CASES = [(kind, name) for kind in KINDS for name in NAMES
         if KINDS[kind][1] == "acceleration" or "acceleration" not in name]


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_native_and_cvxpy_agree_and_paths_keep_the_limit(kind: str, name: str,
                                                         window: str) -> None:
    dim, dynamics = KINDS[kind]
    start = TRIANGLE[:, :dim]
    goal = _yaw(start, TURN) + SHIFT[:dim]
    con = _constraint(name, dim, *WINDOWS[window])
    free = formqp.plan(start, goal, 1.0, STEPS, dynamics=dynamics)
    native = formqp.plan(start, goal, 1.0, STEPS, constraints=[con], dynamics=dynamics)
    ref = formqp.plan(start, goal, 1.0, STEPS, constraints=[con], dynamics=dynamics,
                      solver="cvxpy", settings={"solver": "CLARABEL"})
    assert native.solution.status is ref.solution.status is Status.OPTIMAL
    # The constraint matters: the plan without it breaks it, and is cheaper.
    assert max(replace(free, constraints=(con,)).violations.values()) > 1e-2
    assert native.cost > free.cost
    assert native.cost == pytest.approx(ref.cost, rel=2e-6)
    # Measured on the agent paths, between nodes too.
    assert max(native.violations.values()) < 1e-6


def test_a_3d_box_ending_between_nodes_holds_throughout() -> None:
    """3-D, a box whose window ends inside an interval: every backend keeps the
    centroid in the box on the whole window (the cvxpy model's optimum, 48.06)."""
    box = CentroidBox(lower=(-10, -10, -10), upper=(1, 10, 10), end=0.505)
    costs = []
    for solver in formqp.available_solvers():
        plan = formqp.plan(TRIANGLE, TRIANGLE + SHIFT, 1.0, STEPS, solver=solver,
                           constraints=[box])
        assert plan.solution.status is Status.OPTIMAL, solver
        assert max(plan.violations.values()) < 1e-6, solver
        t = np.linspace(0.0, 0.505, 203)
        centroid = plan.at(t).mean(axis=1)
        assert centroid[:, 0].max() <= 1.0 + 1e-6, solver
        costs.append(plan.cost)
    assert costs == pytest.approx([48.0625] * len(costs), rel=1e-5)


def test_a_smooth_box_ending_between_nodes_holds_throughout() -> None:
    """Smooth plans bound the Bézier control points of every interval the window
    overlaps: the centroid's quadratic stays in the box between nodes too."""
    start = TRIANGLE[:, :2]
    box = CentroidBox(lower=(-10, -10), upper=(1, 10), end=0.505)
    costs = []
    for solver in ("clarabel", "piqp", "cvxpy"):
        if solver not in formqp.available_solvers():
            continue
        plan = formqp.plan(start, start + SHIFT[:2], 1.0, STEPS, solver=solver,
                           constraints=[box], dynamics="acceleration")
        assert plan.solution.status is Status.OPTIMAL, solver
        t = np.linspace(0.0, 0.505, 404)
        assert plan.at(t).mean(axis=1)[:, 0].max() <= 1.0 + 1e-6, solver
        assert max(plan.violations.values()) < 1e-6, solver
        costs.append(plan.cost)
    assert len(costs) >= 2 and costs == pytest.approx([costs[0]] * len(costs), rel=1e-6)


def test_an_unknown_constraint_class_is_an_error() -> None:
    class Sideways(Constraint):
        pass

    for dynamics in ("velocity", "acceleration"):
        with pytest.raises(formqp.FormqpError, match="Sideways"):
            formqp.plan(TRIANGLE[:, :2], TRIANGLE[:, :2] + 1.0, constraints=[Sideways()],
                        dynamics=dynamics)


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_of_plan_gives_its_rows_their_units(kind: str) -> None:
    """Rate rows of velocity plans bound node differences (rate × h); a smooth plan
    bounds node rates (unit 1) and velocity differences (acceleration × h); poses are
    in their own units. Residuals divide by these units for every kind of plan."""
    from formqp.model.dynamics import acceleration_problem
    from formqp.model.problem import reduced_problem
    from formqp.model.spatial import any_formation
    from formqp.qp.acceleration import assemble_acceleration
    from formqp.qp.assembly import assemble
    from formqp.qp.spatial import assemble_spatial

    dim, dynamics = KINDS[kind]
    start = TRIANGLE[:, :dim]
    cons = [TurnRate(max=0.6, end=0.505), _constraint("box", dim, None, 0.505),
            CentroidSpeed(max=3.0)]
    if dynamics == "acceleration":
        cons.append(AngularAcceleration(max=3.5))
    problem = reduced_problem(any_formation(start, _yaw(start, TURN) + SHIFT[:dim]), 1.0,
                              STEPS, 0, cons)
    if dynamics == "acceleration":
        qp = assemble_acceleration(acceleration_problem(problem, None, None))
    else:
        qp = (assemble if dim == 2 else assemble_spatial)(problem)
    h = 1.0 / STEPS
    rate_unit = h if dynamics == "velocity" else 1.0

    def units(con: Constraint, cones: bool = False) -> set[float]:
        owner = qp.labels.index(con.label())
        unit, owners = (qp.cone_unit, qp.cone_owner) if cones else (qp.row_unit, qp.row_owner)
        assert unit is not None
        return set(np.unique(unit[owners == owner]).tolist())

    assert units(cons[0]) == {rate_unit}
    assert units(cons[1]) == {1.0}
    assert units(cons[2], cones=True) == {rate_unit}
    if dynamics == "acceleration":
        assert units(cons[3]) == {h}
