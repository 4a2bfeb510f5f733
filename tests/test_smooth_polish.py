"""The polish of smooth plans (dynamics="acceleration") among obstacles.

Clearance is checked by plain geometry on the plan's own agent paths (their quadratic
pieces, sampled 40 times per interval), not by the rows the polish builds; costs
against the closed form without obstacles (a lower bound), the route plan (the polish
must not cost more) and the full double-integrator problem solved by IPOPT with
obstacle rows, started from the velocity plan (an independent solver and start).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from solved_problems import ROOM, table, wall

import formqp
from formqp import Obstacle
from formqp.geometry import containment_violation, rotation_matrix, separation
from formqp.model.problem import reduced_problem
from formqp.model.spatial import any_formation
from formqp.obstacles.rows import Rows
from formqp.obstacles.setup import ControlPoses
from formqp.obstacles.smooth import plan_smooth_global

# The 1.6 m pipe through a 0.7 m door in a 0.2 m wall (scripts/smooth_gap.py): it
# must turn to pass, where the route plan cost 2.3 times IPOPT's.
PIPE_START, PIPE_GOAL = [[-2.0, -0.8], [-2.0, 0.8]], [[2.0, -0.8], [2.0, 0.8]]
PIPE_WALLS = [Obstacle([[-0.1, 0.35], [0.1, 0.35], [0.1, 5.0], [-0.1, 5.0]]),
              Obstacle([[-0.1, -5.0], [0.1, -5.0], [0.1, -0.35], [-0.1, -0.35]])]
PIPE_T, PIPE_K = 4.0, 40
TABLE_START, TABLE_GOAL = table(1.2, 0.5, -2.0), table(1.2, 0.5, 2.0, 0.3)
DOOR = [ROOM, *wall(0.2, 0.75)]


@pytest.fixture(scope="module")
def pipe() -> formqp.Plan:
    return formqp.plan(PIPE_START, PIPE_GOAL, PIPE_T, PIPE_K, constraints=PIPE_WALLS,
                       dynamics="acceleration")


def _clearance(p: formqp.Plan, cons: list, per_interval: int = 40) -> float:
    """Worst violation of the obstacles and regions by the agents' hull (the pipe's
    ends, the table's corners) at ``per_interval`` instants of every interval."""
    t = np.linspace(0.0, p.duration, (p.times.size - 1) * per_interval + 1)
    pts = p.at(t)
    worst = 0.0
    for con in cons:
        if isinstance(con, Obstacle):
            worst = max(worst, float(np.max(con.clearance - separation(pts, con.array)[1])))
        else:
            worst = max(worst, float(containment_violation(pts, con.array).max()))
    return worst


def _jump(p: formqp.Plan) -> float:
    """The largest jump of any agent's velocity across a node."""
    eps = 1e-7
    nodes = p.times[1:-1]
    return float(np.abs(p.velocity_at(nodes - eps) - p.velocity_at(nodes + eps)).max())


def test_polished_pipe_is_clear_and_smooth(pipe):
    assert pipe.route.polished and pipe.route.polish_steps > 0
    assert pipe.route.polish_qps >= pipe.route.polish_steps
    assert pipe.solution.status is formqp.Status.OPTIMAL and pipe.mode == "global"
    assert pipe.max_violation <= 1e-9
    assert _clearance(pipe, PIPE_WALLS) <= 1e-9
    assert _jump(pipe) <= 1e-4
    assert float(np.abs(pipe.velocity_at(np.array([0.0, PIPE_T]))).max()) <= 1e-6
    # The pipe must turn to pass the door: it is narrower than the pipe is long.
    assert float(np.abs(pipe.heading).max()) > 0.5


def test_polished_cost_between_bounds(pipe):
    free = formqp.closed_form(PIPE_START, PIPE_GOAL, PIPE_T, PIPE_K, dynamics="acceleration")
    assert free.cost * (1 - 1e-9) <= pipe.cost <= pipe.route.route_cost
    # The polish removes most of the cells' conservatism here (14.39 to 6.27).
    assert pipe.cost < 0.6 * pipe.route.route_cost


def test_polished_pipe_agrees_with_ipopt(pipe):
    baseline = pytest.importorskip("formqp.bench.baselines.full_acceleration")
    pytest.importorskip("casadi")
    velocity = formqp.plan(PIPE_START, PIPE_GOAL, PIPE_T, PIPE_K, constraints=PIPE_WALLS)
    r = baseline.solve_full_acceleration(PIPE_START, PIPE_GOAL, PIPE_T, PIPE_K,
                                         constraints=PIPE_WALLS, initial=velocity.positions)
    assert r.success
    # IPOPT keeps the agents clear at 6 instants per interval only and its agents move
    # on their own quadratics (rigid at the nodes): a local optimum of a slightly
    # different discretisation. Within 1 % either way (measured −0.03 %).
    assert r.cost * 0.99 <= pipe.cost <= r.cost * 1.01


def _door_problem(steps: int) -> formqp.model.problem.ReducedProblem:
    problem = reduced_problem(any_formation(TABLE_START, TABLE_GOAL), 5.0, steps)
    return replace(problem, constraints=tuple(DOOR))


@pytest.fixture(scope="module")
def door20() -> formqp.Plan:
    return plan_smooth_global(_door_problem(20))


@pytest.mark.parametrize("budget", [0, 1])
def test_failed_polish_keeps_the_route_plan(budget, door20):
    # Too few steps to converge: the route plan stands, clear and no dearer.
    p = plan_smooth_global(_door_problem(20), polish_steps=budget)
    assert not p.route.polished and p.route.polish_error
    # One step from each route plan polished, or none at all.
    assert p.route.polish_steps == budget * p.route.polishes and p.scp is None
    assert p.cost == pytest.approx(p.route.route_cost, rel=1e-12)
    assert _clearance(replace(p, constraints=tuple(DOOR)), DOOR) <= 1e-9
    assert door20.route.polished
    # The route plan that stands has its switches refined: no dearer than the one the
    # polish started from.
    assert p.cost <= door20.route.route_cost * (1 + 1e-9)
    assert door20.cost <= p.cost


def test_control_pose_cost_is_the_plans_cost():
    # A turning smooth plan without obstacles: the control poses' cost formula against
    # the plan's own (integrated by recovery from its paths).
    start = [[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]]
    goal = [[3.0, 1.0], [3.0, 2.0], [2.2, 1.5]]
    p = formqp.plan(start, goal, 2.0, 24, dynamics="acceleration")
    f = p.formation
    control = ControlPoses(24, 2.0 / 24, np.zeros(3), f.mass, f.inertia)
    c, th = control.poses(p.centroid, p.heading, p.centroid_rate, p.heading_rate)
    assert control.cost(c, th) == pytest.approx(p.cost, rel=1e-9)
    back = control.nodes(c, th)
    np.testing.assert_allclose(back[0], p.centroid, atol=1e-12)
    np.testing.assert_allclose(back[2], p.centroid_rate, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9),
       st.floats(-np.pi, np.pi), st.floats(0.1, 1.0), st.floats(-np.pi, np.pi))
def test_triangle_rows_bound_the_bezier_piece(ctrl, psi, radius, phase):
    """Rows at both ends of the three edges of a control triangle, with the sagitta
    margin, bound the line's value on the whole quadratic piece: sampled densely."""
    pts = np.array(ctrl).reshape(3, 3)            # (a, m, b) × (x, y, θ)
    control = ControlPoses(1, 1.0, np.zeros(3), 1.0, 1.0)
    poses = np.concatenate([pts[[0, 1, 2, 0]], pts[2:]])
    b = radius * np.array([np.cos(phase), np.sin(phase)])
    u = np.array([np.cos(psi), np.sin(psi)])
    seg = control.segments(np.array([0]))[0]
    node = np.concatenate([seg, seg + 1])
    rows = Rows(node=node, interval=np.concatenate([seg, seg]),
                offset=np.tile(b, (6, 1)), normal=np.tile(u, (6, 1)), bound=np.zeros(6),
                owner=np.zeros(6, int), line=np.full(6, -1), group=np.zeros(6, int))
    bound = float(rows.value(poses[:, :2], poses[:, 2]).max())
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    curve = (1 - s) ** 2 * pts[0] + 2 * s * (1 - s) * pts[1] + s**2 * pts[2]
    vertex = curve[:, :2] + np.einsum("tab,b->ta", rotation_matrix(curve[:, 2]), b)
    assert float((vertex @ u).max()) <= bound + 1e-12
