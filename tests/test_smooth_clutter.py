"""Smooth plans (dynamics="acceleration") among regions and obstacles.

Clearance is checked by plain geometry on the plan's own agent paths (their
quadratic pieces, sampled densely), not by the cells; costs against the closed form
without obstacles (a lower bound), a smooth plan forced along the velocity plan's
route (a feasible plan, so an upper bound) and the full double-integrator problem
solved by IPOPT with obstacle rows, started from the velocity plan (an independent
solver and start).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from solved_problems import ROOM, table, wall

import formqp
from formqp import FormqpError, InfeasibleError, Obstacle, SolverError
from formqp.geometry import containment_violation, halfplanes, separation
from formqp.model.dynamics import acceleration_problem
from formqp.model.problem import reduced_problem
from formqp.model.spatial import any_formation
from formqp.obstacles.cells import Cell, CellSet
from formqp.obstacles.graph import Route
from formqp.obstacles.smooth import smooth_route_qp
from formqp.qp.acceleration import assemble_acceleration
from formqp.recovery.plan import recover
from formqp.solvers import get_solver

START, GOAL = table(1.2, 0.5, -2.0), table(1.2, 0.5, 2.0, 0.3)
DOOR = [ROOM, *wall(0.2, 0.75)]
T, K = 5.0, 30


@pytest.fixture(scope="module")
def door() -> formqp.Plan:
    return formqp.plan(START, GOAL, T, K, constraints=DOOR, dynamics="acceleration")


@pytest.fixture(scope="module")
def door_velocity() -> formqp.Plan:
    return formqp.plan(START, GOAL, T, K, constraints=DOOR)


def _clearance(p: formqp.Plan, cons: list, per_interval: int = 40) -> float:
    """Worst violation of the obstacles and regions by the agents' hull (the table's
    corners are its agents) at ``per_interval`` instants of every interval."""
    t = np.linspace(0.0, p.duration, K * per_interval + 1)
    pts = p.at(t)
    worst = 0.0
    for con in cons:
        if isinstance(con, Obstacle):
            gap = separation(pts, con.array)[1]
            worst = max(worst, float(np.max(con.clearance - gap)))
        else:
            worst = max(worst, float(containment_violation(pts, con.array).max()))
    return worst


def _along(route: formqp.RouteInfo, cons: list) -> formqp.Plan:
    """The smooth plan forced through the cells of a velocity plan's route, at its
    switch nodes."""
    cells = []
    for verts, (lo, hi) in zip(route.route_cells, route.route_slices, strict=True):
        v = np.array(verts)
        normals, offsets = halfplanes(v)
        cells.append(Cell(0, lo, hi, v, normals, offsets))
    cs = CellSet(tuple(cells), np.array([0.0]), 0.0, ())
    path = Route(tuple(range(len(cells))), np.zeros((len(cells) + 1, 3)), 0.0)
    problem = reduced_problem(any_formation(START, GOAL), T, K)
    base = assemble_acceleration(replace(acceleration_problem(problem), free_heading=True))
    solution = get_solver("clarabel")(smooth_route_qp(base, cs, path, route.switch_nodes))
    return replace(recover(base, solution), constraints=tuple(cons))


def test_door_cost_between_known_bounds(door, door_velocity):
    assert door.solution.status is formqp.Status.OPTIMAL and door.mode == "global"
    # Lower: the same smooth problem without the door (closed form, no turn).
    free = formqp.closed_form(START, GOAL, T, K, dynamics="acceleration")
    assert door.cost >= free.cost * (1 - 1e-9)
    # Upper: a feasible smooth plan along the velocity plan's route.
    along = _along(door_velocity.route, DOOR)
    assert _clearance(along, DOOR) <= 1e-9
    assert door.cost <= along.cost * (1 + 1e-9)
    assert door.cost > free.cost * (1 + 1e-4)        # the door does bind


def test_dense_check_and_continuous_velocity(door):
    assert door.max_violation <= 1e-9
    assert _clearance(door, DOOR) <= 1e-9
    # The quadratic the checks read: at mid-interval the Bézier point of the control
    # points c_k, c_k + (h/2) v_k, c_{k+1}.
    h = T / K
    mid = 0.5 * (door.times[:-1] + door.times[1:])
    c, _ = door.pose(mid)
    control = door.centroid[:-1] + 0.5 * h * door.centroid_rate[:-1]
    bezier = 0.25 * (door.centroid[:-1] + 2 * control + door.centroid[1:])
    np.testing.assert_allclose(c, bezier, atol=1e-7)
    # Velocities continuous across every node, at rest at the ends.
    eps = 1e-7
    nodes = door.times[1:-1]
    left, right = door.velocity_at(nodes - eps), door.velocity_at(nodes + eps)
    assert float(np.abs(left - right).max()) <= 1e-4
    assert float(np.abs(door.velocity_at(np.array([0.0, T]))).max()) <= 1e-6


@pytest.mark.slow
def test_agrees_with_ipopt_with_obstacles(door, door_velocity):
    baseline = pytest.importorskip("formqp.bench.baselines.full_acceleration")
    pytest.importorskip("casadi")
    r = baseline.solve_full_acceleration(START, GOAL, T, K, constraints=DOOR,
                                         initial=door_velocity.positions)
    assert r.success
    # IPOPT samples the obstacles (6 instants per interval) and its agents move on
    # their own quadratics: its cost may lie a little below any plan that is clear at
    # every instant. The polished plan is within 1 % of it (the route plan was 2.8 %
    # above).
    assert door.route.polished
    assert r.cost * (1 - 1e-3) <= door.cost <= r.cost * 1.01


@pytest.mark.slow
def test_gap_wider_than_the_shape_costs_the_free_plan():
    # A triangle through a 1 m gap fits without turning: the walls bind nowhere.
    start = [[-2.5, 0.0], [-2.0, 0.3], [-2.0, -0.3]]
    goal = [[2.0, 0.0], [2.5, 0.3], [2.5, -0.3]]
    walls = wall(0.3, 1.0)
    p = formqp.plan(start, goal, 4.0, 30, constraints=walls, dynamics="acceleration")
    free = formqp.closed_form(start, goal, 4.0, 30, dynamics="acceleration")
    assert p.cost == pytest.approx(free.cost, rel=1e-6)
    assert p.max_violation <= 1e-9


def test_start_velocity_and_region():
    # Starting in motion, inside a room with a box to pass: the end rates hold.
    box = Obstacle([[-0.4, -0.4], [0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]])
    start = [[-2.5, -0.3], [-2.5, 0.3]]
    goal = [[2.5, -0.3], [2.5, 0.3]]
    p = formqp.plan(start, goal, 4.0, 30, constraints=[ROOM, box], dynamics="acceleration",
                    start_velocity=(0.5, 0.0, 0.0))
    assert p.solution.status is formqp.Status.OPTIMAL
    np.testing.assert_allclose(p.centroid_rate[0], [0.5, 0.0], atol=1e-7)
    t = np.linspace(0.0, 4.0, 30 * 40 + 1)
    seg = p.at(t)
    assert float(np.min(separation(seg, box.array)[1])) >= -1e-9
    assert float(containment_violation(seg, ROOM.array).max()) <= 1e-9


@pytest.mark.slow
def test_obstacle_with_a_time_window():
    # A box on the line between t = 1 and t = 3: clear of it then, free before and after.
    box = Obstacle([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]], start=1.0, end=3.0)
    start, goal = [[-2.0, -0.5], [-2.0, 0.5]], [[2.0, -0.5], [2.0, 0.5]]
    p = formqp.plan(start, goal, 4.0, 30, constraints=[box], dynamics="acceleration")
    assert p.solution.status is formqp.Status.OPTIMAL and p.max_violation <= 1e-9
    t = np.linspace(1.0, 3.0, 20 * 40 + 1)
    assert float(np.min(separation(p.at(t), box.array)[1])) >= -1e-9
    free = formqp.closed_form(start, goal, 4.0, 30, dynamics="acceleration")
    assert p.cost > free.cost * (1 + 1e-3)


def test_door_narrower_than_the_shape_has_no_route():
    with pytest.raises(InfeasibleError, match="no route exists"):
        formqp.plan(START, table(1.2, 0.5, 2.0), T, 20, constraints=[ROOM, *wall(0.2, 0.4)],
                    dynamics="acceleration")


def test_start_not_clear_is_infeasible():
    with pytest.raises(InfeasibleError, match="start pose is not clear") as err:
        formqp.plan(table(1.2, 0.5, -0.05, 0.5), GOAL, T, 20, constraints=wall(0.2, 0.8),
                    dynamics="acceleration")
    assert err.value.constraints


def test_standard_constraints_alone_infeasible_name_themselves():
    limit = formqp.CentroidSpeed(0.1)
    with pytest.raises(InfeasibleError) as err:
        formqp.plan(START, GOAL, T, 20, constraints=[*DOOR, limit], dynamics="acceleration")
    assert err.value.constraints == (limit,)


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"mode": "exact"}, FormqpError, "global mode's cells only"),
    ({"mode": "conservative"}, FormqpError, "global mode's cells only"),
    ({"solver": "osqp"}, SolverError, "second-order cones"),
    ({"solver": "cvxpy"}, SolverError, "no model of regions"),
    ({"start_velocity": (1.0, 0.0)}, FormqpError, "start_velocity"),
    ({"transform": "similarity"}, FormqpError, "dynamics"),
])
def test_bad_combinations(kwargs, error, match):
    if kwargs.get("solver") and kwargs["solver"] not in formqp.available_solvers():
        pytest.skip(f"{kwargs['solver']} not installed")
    with pytest.raises(error, match=match):
        formqp.plan(START, GOAL, T, 10, constraints=DOOR, dynamics="acceleration", **kwargs)


def test_a_smooth_plan_from_against_a_wall_is_the_free_one():
    """A pipe parked against a room's edge, at rest: the fixed start touches the outside
    of every backed-off cell, yet the smooth plan exists and is the unconstrained one
    (the closed form), clear by the dense check."""
    room = formqp.Region([[0, 0], [10, 0], [10, 4], [0, 4]])
    start, goal = [[0, 1], [0, 2]], [[5, 1], [5, 2]]
    p = formqp.plan(start, goal, duration=5, steps=20, constraints=[room],
                    dynamics="acceleration")
    free = formqp.closed_form(start, goal, 5, 20, dynamics="acceleration")
    assert p.cost == pytest.approx(free.cost, rel=1e-7)
    assert max(p.violations.values()) <= 1e-9
