"""The global mode: routes through configuration-space cells, then the exact polish.

Cells are checked by plain geometry (:func:`formqp.geometry.separation`, the dense
check of :mod:`formqp.recovery.checks`), not by the cell code; costs against
IPOPT started from the plan (an independent solver of the non-convex problem) or
against the exact mode started from hand-made routes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from solved_problems import ROOM, table, wall

import formqp
from formqp import InfeasibleError, Obstacle
from formqp.geometry import body_hull, containment_violation, rotation_matrix, separation
from formqp.model.formation import make_formation
from formqp.model.problem import reduced_problem
from formqp.obstacles import global_mode
from formqp.obstacles.cells import build_cells, slice_edges
from formqp.recovery.checks import geometric_violations
from formqp.recovery.trajectory import Trajectory

PIPE_START = [[-2.0, -0.8], [-2.0, 0.8]]
PIPE_GOAL = [[2.0, -0.8], [2.0, 0.8]]
THIN_DOOR = [Obstacle([[-0.1, 0.35], [0.1, 0.35], [0.1, 5.0], [-0.1, 5.0]]),
             Obstacle([[-0.1, -5.0], [0.1, -5.0], [0.1, -0.35], [-0.1, -0.35]])]


def _checked(p: formqp.Plan) -> formqp.Plan:
    """Every global plan: clear on the dense check, never worse than its route."""
    assert p.mode == "global" and p.route is not None
    assert p.max_violation <= 1e-9 * 4.0
    assert p.cost <= p.route.route_cost * (1 + 1e-12)
    return p


def _ipopt_from(p: formqp.Plan, **kw: object) -> float:
    nonconvex = pytest.importorskip("formqp.bench.baselines.nonconvex")
    pytest.importorskip("casadi")
    r = nonconvex.solve_nonconvex(initial=(p.centroid, p.heading), **kw)
    assert r.success
    return float(r.cost)


def test_upright_pipe_through_a_narrower_door():
    # The pipe (1.6 m) is longer than the door (0.7 m) and starts upright: the straight
    # line gives the heading no first-order reason to turn. Best known: 4.8215.
    p = _checked(formqp.plan(PIPE_START, PIPE_GOAL, 4.0, 100, constraints=THIN_DOOR))
    assert p.cost == pytest.approx(4.8215, abs=5e-4)
    ipopt = _ipopt_from(p, start=PIPE_START, goal=PIPE_GOAL, duration=4.0, steps=100,
                        constraints=THIN_DOOR)
    assert p.cost <= ipopt * (1 + 1e-5)


def test_box_on_the_straight_line():
    start, goal = [[-2.5, -0.6], [-2.5, 0.6]], [[2.5, -0.6], [2.5, 0.6]]
    box = [Obstacle([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])]
    p = _checked(formqp.plan(start, goal, 4.0, 30, constraints=box))
    # The exact mode from detours above and below (by hand): the global plan is as good.
    s = np.linspace(0, 1, 31)
    costs = []
    for side in (1.0, -1.0):
        c = np.stack([-2.5 + 5 * s, side * 1.6 * np.sin(np.pi * s)], axis=1)
        q = formqp.plan(start, goal, 4.0, 30, constraints=box, mode="exact",
                        initial=(c, np.zeros(31)))
        costs.append(q.cost)
    assert p.cost <= min(costs) * (1 + 1e-4)


def test_table_through_a_door():
    start, goal = table(1.2, 0.5, -2.0), table(1.2, 0.5, 2.0, 0.3)
    cons = [ROOM, *wall(0.2, 0.75)]
    p = _checked(formqp.plan(start, goal, 5.0, 30, constraints=cons))
    ipopt = _ipopt_from(p, start=start, goal=goal, duration=5.0, steps=30, constraints=cons)
    assert p.cost <= ipopt * (1 + 1e-4)


def test_door_narrower_than_the_shape_has_no_route():
    # A 1.2 × 0.5 table cannot pass a 0.4 m gap in any heading.
    start, goal = table(1.2, 0.5, -2.0), table(1.2, 0.5, 2.0)
    with pytest.raises(InfeasibleError, match="no route exists") as err:
        formqp.plan(start, goal, 5.0, 20, constraints=[ROOM, *wall(0.2, 0.4)])
    assert "narrowest passage is 0.4 m" in str(err.value)
    assert "smallest width is 0.5 m" in str(err.value)


def test_start_not_clear_names_the_constraint():
    start, goal = table(1.2, 0.5, -0.05, 0.5), table(1.2, 0.5, 2.0)
    with pytest.raises(InfeasibleError, match="start pose is not clear") as err:
        formqp.plan(start, goal, 5.0, 20, constraints=wall(0.2, 0.8))
    assert err.value.constraints


def test_random_poses_in_cells_are_clear():
    rng = np.random.default_rng(3)
    shape = np.array([[0.0, -0.8], [0.3, 0.0], [0.0, 0.8]])     # counter-clockwise
    obstacles = [(o.array, 0.05) for o in THIN_DOOR]
    region = ROOM.array
    cells = build_cells(shape, obstacles, [region], (-3.5, -3.0, 3.5, 3.0),
                        slice_edges(-math.pi / 2, math.pi / 2, math.radians(10)), 4.0)
    assert len(cells) > 20
    for n in rng.integers(0, len(cells), 300):
        cell = cells.cells[n]
        w = rng.dirichlet(np.ones(len(cell.vertices)))
        c, th = w @ cell.vertices, rng.uniform(cell.lo, cell.hi)
        pts = c + shape @ rotation_matrix(th).T
        for obst, clearance in obstacles:
            assert separation(pts, obst)[1] >= clearance
        assert containment_violation(pts, region) == 0.0


def test_a_move_inside_one_cell_is_clear_between_nodes():
    # Two random poses of one cell joined by a straight move, checked densely.
    rng = np.random.default_rng(5)
    f = make_formation(PIPE_START, PIPE_GOAL)
    shape = body_hull(f.offsets)
    cells = build_cells(shape, [(o.array, 0.0) for o in THIN_DOOR], [], (-5, -5, 5, 5),
                        slice_edges(-math.pi / 2, math.pi / 2, math.radians(10)), 4.0)
    problem = reduced_problem(f, 1.0, 1, 0, THIN_DOOR)
    for n in rng.integers(0, len(cells), 100):
        cell = cells.cells[n]
        a, b = (rng.dirichlet(np.ones(len(cell.vertices))) @ cell.vertices for _ in range(2))
        th = rng.uniform(cell.lo, cell.hi, 2)
        path = Trajectory(f, problem.times, np.stack([a, b]), th, problem.constraints)
        assert max(geometric_violations(path, samples=64).values()) == 0.0


def test_route_plan_stands_when_the_polish_fails(monkeypatch):
    def fail(*args: object, **kwargs: object) -> None:
        raise formqp.ConvergenceError("no polish here", None)

    # Every polish: from the route plans (their first runs, then their searches) and the
    # last resort from the straight line.
    for name in ("first_plan", "finish_plan", "plan_geometric"):
        monkeypatch.setattr(global_mode, name, fail)
    p = _checked(formqp.plan(PIPE_START, PIPE_GOAL, 4.0, 30, constraints=THIN_DOOR))
    assert not p.route.polished and "no polish here" in p.route.polish_error
    assert p.cost == pytest.approx(p.route.route_cost)
    assert len(p.route.route_cells) == len(p.route.route) >= 2


def test_windowed_obstacles_have_cells():
    # A window from 3 s, and one of an instant at a node (a phase of that node alone):
    # cells per phase (tests/test_time_windows.py), the global mode plans both.
    box = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]
    ends = [[-2.0, 0.0], [-1.0, 0.0]], [[2.0, 0.0], [3.0, 0.0]]
    for window in ({"start": 3.0}, {"start": 2.0, "end": 2.0}):
        p = formqp.plan(*ends, 4.0, 20, constraints=[Obstacle(box, **window)])
        assert p.mode == "global" and p.route is not None
        assert p.max_violation <= 1e-9


def test_unknown_mode_lists_the_modes():
    with pytest.raises(formqp.FormqpError, match="'global', 'exact', 'conservative'"):
        formqp.plan(PIPE_START, PIPE_GOAL, 4.0, 10, constraints=THIN_DOOR, mode="local")


def test_a_budget_limited_polish_is_clear_and_no_worse_than_its_route():
    # A box just off the line: the line-pattern search after the first converged plan
    # takes many steps. Budgets that end the first run (the route plan stands) and the
    # search (its best converged plan) both give plans clear on an independent dense
    # check and no costlier than the route plan; a larger budget is never worse.
    start, goal = [[-2.5, -0.6], [-2.5, 0.6]], [[2.5, -0.6], [2.5, 0.6]]
    box = [Obstacle([[-0.5, -0.45], [0.5, -0.45], [0.5, 0.55], [-0.5, 0.55]])]
    f = make_formation(start, goal)
    problem = reduced_problem(f, 4.0, 30, 0, box)
    costs, polished = [], []
    for budget in (2, 45, 400):
        p = _checked(global_mode.plan_global(problem, polish_steps=budget))
        path = Trajectory(f, problem.times, p.centroid, p.heading, problem.constraints)
        assert max(geometric_violations(path, samples=64).values()) <= 1e-9
        if p.route.polished:
            assert p.scp is not None and p.scp.iterations <= budget
        costs.append(p.cost)
        polished.append(p.route.polished)
    # 2 steps end the first run; 45 end the search after the first converged plan.
    assert polished == [False, True, True]
    assert costs[0] == pytest.approx(p.route.route_cost)
    assert costs[2] <= costs[1] * (1 + 1e-9) and costs[1] < costs[0]


def _levers(monkeypatch: pytest.MonkeyPatch, on: bool) -> None:
    """The polish's speed levers (a shifted pattern's run stopped once hopeless, a
    later start's search only near the best plan, far obstacle rows screened, a
    backend per step, shifts only of touched obstacles, a wider first line trust
    region from a plan, a later start's first run stopped once out of reach of the
    best plan, switches moved only on routes near the cheapest, a shifted pattern's
    run stopped once out of reach, a plan searched once, a cheaper shifted run that ran
    out of steps finished, a shifted run stopped once back at the plan, a rejected step
    shrinking its trust regions at once, the rows' curvature in the steps) on, or off
    as before them."""
    from formqp import planner
    from formqp.obstacles import exact, modes, searches
    monkeypatch.setattr(searches, "HOPELESS", on)
    monkeypatch.setattr(global_mode, "SEARCH_WITHIN", 5e-3 if on else None)
    monkeypatch.setattr(exact, "SCREEN_LINES", on)
    monkeypatch.setattr(planner, "PER_STEP", on)
    monkeypatch.setattr(searches, "ACTIVE_WITHIN", 1e-3 if on else None)
    monkeypatch.setattr(exact, "PLAN_LINE_TRUST", 0.06 if on else None)
    monkeypatch.setattr(modes, "REACH", 3.0 if on else None)
    monkeypatch.setattr(global_mode, "RESPLIT_WITHIN", 1.5 if on else None)
    monkeypatch.setattr(searches, "SHIFT_REACH", 3.0 if on else None)
    monkeypatch.setattr(modes, "SEARCH_ONCE", on)
    monkeypatch.setattr(searches, "SHIFT_FINISH", on)
    monkeypatch.setattr(searches, "RETURN_WITHIN", exact.SAME_POSE if on else None)
    monkeypatch.setattr(exact, "TRUST_FIRST", on)
    monkeypatch.setattr(exact, "CURVATURE", on)


@pytest.mark.parametrize("case, steps", [
    # A pipe through a door whose line-pattern search gains 0.38 % in four shifts,
    # a long pipe round a box just off the straight line (two starts), and a table
    # between eight boxes, most of them never touched.
    ("door", 50), ("box", 80), ("warehouse", 60)])
def test_the_cheaper_polish_keeps_the_full_search_cost(monkeypatch, case, steps):
    from formqp.bench.global_cases import cases, held_out
    if case == "door":
        c = next(c for c in cases(64, 0) if c.name == "door_pipe_15")
    else:
        name = "box_off_the_line" if case == "box" else "warehouse_8_boxes"
        c = next(c for c, _ in held_out(with_slow=False) if c.name == name)

    def run() -> formqp.Plan:
        return _checked(formqp.plan(c.start, c.goal, c.duration, steps,
                                    constraints=c.constraints, body=c.body))

    _levers(monkeypatch, False)
    full = run()
    _levers(monkeypatch, True)
    fast = run()
    # (Speed is the benchmark's to show; here the cost and the checks.)
    assert fast.route.polished and fast.route.polish_qps >= fast.scp.iterations > 0
    assert fast.cost <= full.cost * (1 + 1e-3)
    assert fast.cost <= fast.route.route_cost
    # An independent dense check of the returned path.
    f = make_formation(c.start, c.goal)
    path = Trajectory(f, fast.times, fast.centroid, fast.heading, fast.constraints, c.body)
    assert max(geometric_violations(path, samples=64).values(), default=0.0) <= 1e-9


def test_a_rejected_step_shrinks_its_trust_regions_without_cones(monkeypatch):
    """With TRUST_FIRST no step QP of a plan without speed limits has a cone (a rejected
    step is not retried with the remainder bounds' cones), so PIQP solves every step;
    without it the box's polish retries some steps with cones. Both plans are clear."""
    from formqp.bench.global_cases import held_out
    from formqp.obstacles import exact
    from formqp.obstacles import setup as obstacle_setup
    c = next(c for c, _ in held_out(with_slow=False) if c.name == "box_off_the_line")
    real = obstacle_setup.get_solver
    cones: list[int] = []

    def spying(name):
        solve = real(name)

        def run(qp, **settings):
            cones.append(qp.n_cones)
            return solve(qp, **settings)
        return run

    monkeypatch.setattr(obstacle_setup, "get_solver", spying)
    # The second start's run rejects a step after its fifth accepted one: let it run
    # on (stopped once out of reach at 10 times its last steps' gain, not 3).
    from formqp.obstacles import modes
    monkeypatch.setattr(modes, "REACH", 10.0)
    plans = {}
    for first in (True, False):
        monkeypatch.setattr(exact, "TRUST_FIRST", first)
        cones.clear()
        plans[first] = _checked(formqp.plan(c.start, c.goal, c.duration, 80,
                                            constraints=c.constraints))
        assert cones and (max(cones) == 0) == first, (first, max(cones))
    assert plans[True].scp.qp_status.startswith("piqp")
    assert plans[True].cost <= plans[False].cost * (1 + 1e-5)


def _generated_with(monkeypatch: pytest.MonkeyPatch, name: str, module: object,
                    switch: str, value: object) -> formqp.Plan:
    """The global plan of a generated case at K = 50 with one lever set."""
    from formqp.bench.global_cases import cases
    c = next(c for c in cases(64, 0) if c.name == name)
    monkeypatch.setattr(module, switch, value)
    return _checked(formqp.plan(c.start, c.goal, c.duration, 50, constraints=c.constraints))


def test_a_plan_two_routes_reach_is_searched_once(monkeypatch):
    # Both routes of this L passage polish to one first plan; its line-pattern search,
    # run again from the second, would repeat the first step for step.
    from formqp.obstacles import modes
    again, once = (_generated_with(monkeypatch, "passage_L_0", modes, "SEARCH_ONCE", on)
                   for on in (False, True))
    assert again.route.polishes == once.route.polishes == 2
    assert once.route.polish_qps < again.route.polish_qps
    assert once.cost == pytest.approx(again.cost, rel=1e-9)


def test_a_shift_that_returns_to_the_plan_stops(monkeypatch):
    # A pipe through a door: shifted patterns whose lines go back to the plan's were
    # run until they converged to it again; stopped once back near it, the search
    # ends at the same plan in fewer steps.
    from formqp.obstacles import exact, searches
    converged, stopped = (_generated_with(monkeypatch, "door_pipe_7", searches,
                                          "RETURN_WITHIN", value)
                          for value in (None, exact.SAME_POSE))
    assert stopped.route.polish_qps < converged.route.polish_qps
    assert stopped.cost == pytest.approx(converged.cost, rel=1e-9)
    assert np.abs(stopped.centroid - converged.centroid).max() <= 1e-6


def test_a_cheaper_shift_that_ran_out_of_steps_is_finished(monkeypatch):
    # Two boxes on the line: the search's run for the wrap that pays was cheaper than
    # the best plan when its steps ran out, and dropping it left the plan 1.7 % above
    # the local optimum that finishing it reaches. That was with plain steps: with the
    # rows' curvature in them the run converges within its steps, and reaches that
    # optimum without being finished.
    from formqp.bench.global_cases import cases
    from formqp.obstacles import exact, searches
    monkeypatch.setattr(exact, "CURVATURE", False)
    dropped, finished = (_generated_with(monkeypatch, "box_on_line_7", searches,
                                         "SHIFT_FINISH", on) for on in (False, True))
    assert finished.cost < dropped.cost * (1 - 1e-2)
    monkeypatch.setattr(exact, "CURVATURE", True)
    curved = _generated_with(monkeypatch, "box_on_line_7", searches, "SHIFT_FINISH", False)
    assert curved.cost <= finished.cost * (1 + 1e-6)
    # IPOPT on the joint problem, started from the plan, finds nothing cheaper nearby.
    c = next(c for c in cases(64, 0) if c.name == "box_on_line_7")
    ipopt = _ipopt_from(finished, start=c.start, goal=c.goal, duration=c.duration,
                        steps=50, constraints=c.constraints)
    assert finished.cost <= ipopt * (1 + 1e-5)


@pytest.mark.slow
def test_warehouse_at_400_steps_is_polished():
    # At K = 400 a step on lines turned far left a violation of 1e-5 m with a tiny
    # predicted gain, which ended the polish as if stationary at a violation: the
    # route plan (0.7 % dearer) was returned. IPOPT started from the plan judges it.
    from formqp.bench.global_cases import held_out, run_ipopt
    c, steps = held_out(with_slow=True)[-1]
    assert steps == 400
    p = _checked(formqp.plan(c.start, c.goal, c.duration, steps, constraints=c.constraints,
                             body=c.body))
    assert p.route.polished and p.cost <= p.route.route_cost
    warm = run_ipopt(c, steps, initial=(p.centroid, p.heading), limit=300.0)
    assert warm["status"] == "ok"
    assert p.cost <= warm["cost"] * (1 + 1e-3)
    f = make_formation(c.start, c.goal)
    path = Trajectory(f, p.times, p.centroid, p.heading, p.constraints, c.body)
    assert max(geometric_violations(path, samples=64).values(), default=0.0) <= 1e-9


@pytest.mark.parametrize("gap", [0.0, 0.005, 0.01])
def test_an_end_against_a_wall_has_a_route(gap):
    """A pipe parked against (or 1 cm from) a room's edge, and a goal touching a box:
    no cell of a heading slice holds such an end (turned within the slice, the pipe
    would cross the edge), yet a plan exists, here the unconstrained one. The cells of
    the end's own heading hold it, so the global mode plans it at the closed form
    instead of saying that no route exists."""
    room = formqp.Region([[0, 0], [10, 0], [10, 4], [0, 4]])
    box = formqp.Obstacle([[6, 0], [7, 0], [7, 1], [6, 1]])
    start, goal = [[gap, 1], [gap, 2]], [[6, 1], [6, 2]]   # the goal's agent 0 touches the box
    p = formqp.plan(start, goal, duration=5, steps=20, constraints=[room, box])
    assert p.cost == pytest.approx(formqp.closed_form(start, goal, 5, 20).cost, rel=1e-7)
    assert max(p.violations.values()) <= 1e-9


@pytest.mark.parametrize("count, apart", [(5, 0.0), (16, 0.0), (17, 0.0), (400, 0.0),
                                          (60, 100.0)])
def test_a_cells_vertices_stay_connected_and_keep_their_nearest(count, apart):
    """Beyond DENSE_UP_TO vertices a cell joins each to its nearest ones and a hub, not
    every pair: the vertices must stay connected (a path hops through the same convex
    cell; two far clusters have nearest neighbours only among themselves) and each
    keeps its edge to its nearest neighbour."""
    from scipy.sparse import csgraph, csr_matrix

    from formqp.obstacles import graph
    pts = np.random.default_rng(count).normal(size=(count, 3))
    pts[count // 2:] += apart
    a, b = graph.cell_pairs(pts)
    assert np.all(a < b) and len(set(zip(a.tolist(), b.tolist(), strict=True))) == a.size
    if count <= graph.DENSE_UP_TO:
        assert a.size == count * (count - 1) // 2
    else:
        assert a.size < count * (count - 1) // 2
    adj = csr_matrix((np.ones(a.size), (a, b)), shape=(count, count))
    assert csgraph.connected_components(adj, directed=False)[0] == 1
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.diag(np.full(count, np.inf))
    nearest = d.argmin(axis=1)
    pairs = set(zip(a.tolist(), b.tolist(), strict=True))
    assert all((min(i, j), max(i, j)) in pairs for i, j in enumerate(nearest.tolist()))

