"""Clutter as users draw it: corridors as unions, non-convex obstacles and regions, a
detailed circle, plan statuses, standard constraints that cannot hold, and
re-planning through a door.

Clearance and containment are checked by shapely on the agents' paths and the body at
dense times (not by formqp's checks); costs against another formulation of the same
scene (a box minus an obstacle for an L corridor, an L obstacle as its two
rectangles) and against IPOPT started from the plan.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

import formqp
from formqp import AgentSpeed, Corridor, Obstacle, Region
from formqp.geometry import rotation_matrix
from formqp.solvers.base import Status

ROOT = Path(__file__).resolve().parents[1]

# An L corridor 1 m wide: along x, then up along y.
LEG1 = [(0.0, 0.0), (5.0, 0.0), (5.0, 1.0), (0.0, 1.0)]
LEG2 = [(4.0, 0.0), (5.0, 0.0), (5.0, 5.0), (4.0, 5.0)]
L_ROOM = [(0, 0), (5, 0), (5, 5), (4, 5), (4, 1), (0, 1)]
ROBOTS = np.array([[-0.5, -0.2], [0.5, -0.2], [0.5, 0.2], [-0.5, 0.2]])
TABLE = np.array([[-0.6, -0.3], [0.6, -0.3], [0.6, 0.3], [-0.6, 0.3]])
C0, C1 = np.array([1.0, 0.5]), np.array([4.5, 4.0])
QUARTER = rotation_matrix(np.pi / 2)


def _bodies(p: formqp.Plan, body: np.ndarray | None, samples: int = 1500) -> list:
    """The convex hull of the agents and the body at dense times, as shapely polygons
    placed by the agents' own positions (rigid fit of the start)."""
    t = np.linspace(0.0, p.duration, samples)
    pts = p.at(t)
    start = p.formation.start
    if body is None:
        return [shapely.MultiPoint(q).convex_hull for q in pts]
    ref = np.concatenate([start, body])
    out = []
    for q in pts:
        # The body moves rigidly with the agents: fit the start onto them.
        a, b = start - start.mean(0), q - q.mean(0)
        ang = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
        placed = (ref - start.mean(0)) @ rotation_matrix(ang).T + q.mean(0)
        out.append(shapely.MultiPoint(placed).convex_hull)
    return out


def _l_scene(constraints, mode="global", steps=40):
    start = C0 + ROBOTS
    goal = C1 + ROBOTS @ QUARTER.T
    return formqp.plan(start, goal, duration=4.0, steps=steps, body=C0 + TABLE,
                       constraints=constraints, mode=mode)


def _ipopt(p: formqp.Plan, **kw) -> float:
    nonconvex = pytest.importorskip("formqp.bench.baselines.nonconvex")
    pytest.importorskip("casadi")
    r = nonconvex.solve_nonconvex(initial=(p.centroid, p.heading), **kw)
    assert r.success
    return float(r.cost)


def test_a_table_turns_the_corner_of_an_l_corridor():
    corridor = Corridor([Region(LEG1), Region(LEG2)])
    p = _l_scene([corridor])
    assert p.mode == "global" and p.solution.status is Status.OPTIMAL
    union = shapely.union_all([shapely.Polygon(LEG1), shapely.Polygon(LEG2)])
    shapes = _bodies(p, C0 + TABLE)
    grown = union.buffer(1e-7)
    assert all(grown.contains(s) for s in shapes)
    # The table fits in neither leg alone somewhere round the corner: the union is used.
    legs = [shapely.Polygon(LEG1).buffer(1e-7), shapely.Polygon(LEG2).buffer(1e-7)]
    assert any(not legs[0].contains(s) and not legs[1].contains(s) for s in shapes)
    # The same scene as a box minus an obstacle, and as an L-shaped room: one optimum.
    box = Region([(0, 0), (5, 0), (5, 5), (0, 5)])
    notch = Obstacle([(0, 1), (4, 1), (4, 5), (0, 5)])
    q = _l_scene([box, notch])
    r = _l_scene([Region(L_ROOM)])
    assert p.cost == pytest.approx(q.cost, rel=1e-4)
    assert r.cost == pytest.approx(q.cost, rel=1e-4)
    ipopt = _ipopt(p, start=C0 + ROBOTS, goal=C1 + ROBOTS @ QUARTER.T, duration=4.0,
                   steps=40, constraints=[box, notch], body=C0 + TABLE)
    assert p.cost <= ipopt * (1 + 1e-4)


def test_corridors_in_the_local_modes_stay_chains_of_convex_regions():
    with pytest.raises(formqp.FormqpError, match=r"Corridor.regions\[0\]: not convex"):
        _l_scene([Corridor([Region(L_ROOM)])], mode="exact")
    with pytest.raises(formqp.InfeasibleError, match="start pose is not inside the corridor"):
        formqp.plan(C0 + 10 + ROBOTS, C1 + ROBOTS, 4.0, 20,
                    constraints=[Corridor([Region(LEG1), Region(LEG2)])])


def test_an_l_shaped_obstacle_is_split_into_convex_pieces():
    ell = [(-0.5, -1.5), (0.5, -1.5), (0.5, 0.5), (1.5, 0.5), (1.5, 1.5), (-0.5, 1.5)]
    obstacle = Obstacle(ell, clearance=0.1)
    assert len(obstacle.pieces) == 2
    assert shapely.union_all([shapely.Polygon(v) for v in obstacle.pieces]).symmetric_difference(
        shapely.Polygon(ell)).area < 1e-12
    start, goal = [(-2.5, 0.7), (-2.5, 1.3)], [(2.5, 0.3), (2.5, 0.9)]
    p = formqp.plan(start, goal, 4.0, 40, constraints=[obstacle])
    assert p.solution.status is Status.OPTIMAL
    poly = shapely.Polygon(ell)
    assert min(poly.distance(s) for s in _bodies(p, None)) >= 0.1 - 1e-7
    # The same obstacle as its two rectangles: the same plan.
    rects = [Obstacle([(-0.5, -1.5), (0.5, -1.5), (0.5, 1.5), (-0.5, 1.5)], clearance=0.1),
             Obstacle([(0.5, 0.5), (1.5, 0.5), (1.5, 1.5), (0.5, 1.5)], clearance=0.1)]
    q = formqp.plan(start, goal, 4.0, 40, constraints=rects)
    assert p.cost == pytest.approx(q.cost, rel=1e-4)
    ipopt = _ipopt(p, start=start, goal=goal, duration=4.0, steps=40, constraints=rects)
    assert p.cost <= ipopt * (1 + 1e-4)


@pytest.mark.parametrize("kind", [Region, Obstacle])
def test_self_crossing_polygons_name_the_constraint_and_the_value(kind):
    bow = [[0, 0], [2, 0], [2, 2], [1, -1], [0, 2]]
    with pytest.raises(formqp.FormqpError,
                       match=rf"{kind.__name__}.vertices: the boundary crosses itself "
                             r"\(Self-intersection.*got \[\[0.0, 0.0\], \[2.0, 0.0\]"):
        kind(bow)
    with pytest.raises(formqp.FormqpError, match=r"Corridor.regions\[1\].*crosses itself"):
        Corridor([LEG1, bow])


def test_a_2000_vertex_circle_is_planned_round_a_polygon_that_contains_it():
    t = np.linspace(0.0, 2.0 * np.pi, 2000, endpoint=False)
    circle = np.c_[2.0 + 0.6 * np.cos(t), 0.05 + 0.6 * np.sin(t)]
    obstacle = Obstacle(circle, clearance=0.05)
    (outer,) = obstacle.plan_pieces
    poly = shapely.Polygon(circle)
    assert len(outer) <= 64 and shapely.Polygon(outer).contains(poly)
    assert shapely.Polygon(outer).hausdorff_distance(poly) <= 1.5 * 5e-3 * 1.2
    start, goal = [(0.0, -0.3), (0.0, 0.3)], [(4.0, -0.3), (4.0, 0.3)]
    p = formqp.plan(start, goal, 2.0, 60, constraints=[obstacle])
    assert p.solution.status is Status.OPTIMAL and p.max_violation == 0.0
    assert min(poly.distance(s) for s in _bodies(p, None)) >= 0.05 - 1e-7
    # Against the circle as a circumscribed 48-gon (within 0.13 % of its radius).
    a = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    r = 0.6 / np.cos(np.pi / 48)
    ring = Obstacle(np.c_[2.0 + r * np.cos(a), 0.05 + r * np.sin(a)], clearance=0.05)
    q = formqp.plan(start, goal, 2.0, 60, constraints=[ring])
    assert p.cost == pytest.approx(q.cost, rel=5e-3)


def test_a_plan_that_holds_is_optimal_whatever_its_last_qp_said():
    from formqp.planner import _judged

    start, goal = [(-2.0, -0.3), (-2.0, 0.3)], [(2.0, -0.3), (2.0, 0.3)]
    box = Obstacle([(-0.4, -0.4), (0.4, -0.4), (0.4, 0.4), (-0.4, 0.4)])
    p = formqp.plan(start, goal, 2.0, 30, constraints=[box])
    assert p.solution.status is Status.OPTIMAL and "dense check passed" in p.solution.native_status
    # auto picks a backend per step (PIQP for a step of linear rows, Clarabel with cones).
    assert p.scp is not None and p.scp.qp_status.split()[0] in formqp.available_solvers()
    assert sum(n for _, n in p.scp.qp_statuses) <= p.scp.iterations
    inaccurate = dataclasses.replace(p, solution=dataclasses.replace(
        p.solution, status=Status.INACCURATE, native_status="AlmostSolved"))
    judged = _judged(inaccurate)
    assert judged.solution.status is Status.OPTIMAL
    assert "inaccurate (AlmostSolved)" in judged.scp.qp_status
    # A plan through the box is judged by its dense check, not by its QP.
    through = dataclasses.replace(p, centroid=np.linspace([-2.0, 0.0], [2.0, 0.0], 31),
                                  heading=np.zeros(31))
    assert _judged(through).solution.status is Status.INACCURATE


def test_formqp_plan_passes_a_clear_obstacle_plan_without_expect(tmp_path):
    scene = tmp_path / "ell.toml"
    scene.write_text(
        'name = "ell"\nduration = 4.0\nsteps = 30\n'
        'start = [[-2.5, 0.7], [-2.5, 1.3]]\ngoal = [[2.5, 0.3], [2.5, 0.9]]\n'
        '[[constraints]]\ntype = "Obstacle"\n'
        'vertices = [[-0.5, -1.5], [0.5, -1.5], [0.5, 0.5], [1.5, 0.5], [1.5, 1.5], '
        '[-0.5, 1.5]]\n')
    res = subprocess.run([sys.executable, "-m", "formqp.cli", "plan", str(scene), "--out",
                          str(tmp_path / "o"), "--no-plot", "--quiet"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "status optimal" in res.stdout and "[expect]" not in res.stderr


def test_no_expect_failure_says_so_and_clarabel_is_not_suggested_to_itself():
    from formqp.io.scenario import ScenarioResult, load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "between_obstacles.toml")
    p = formqp.plan(scenario.start, scenario.goal, scenario.duration, 20, solver="clarabel")
    bad = dataclasses.replace(p, solution=dataclasses.replace(p.solution,
                                                              status=Status.INACCURATE))
    result = ScenarioResult(scenario=scenario, plan=bad, status="inaccurate", error=None,
                            solver="clarabel", steps=20, unconstrained_cost=p.cost,
                            constraints_bind=False, wall_time=0.0)
    text = result.report()
    assert "try tighter tolerances in settings" in text and "or clarabel" not in text


DOOR = [Obstacle([(1.9, -3.0), (2.1, -3.0), (2.1, -0.4), (1.9, -0.4)]),
        Obstacle([(1.9, 0.4), (2.1, 0.4), (2.1, 3.0), (1.9, 3.0)])]
PAIR_START, PAIR_GOAL = [(0.0, 1.0), (0.0, 1.4)], [(4.0, 1.0), (4.0, 1.4)]


def test_standard_constraints_that_cannot_hold_alone_give_the_usual_error():
    plain = AgentSpeed(1.0)
    with pytest.raises(formqp.InfeasibleError) as alone:
        formqp.plan(PAIR_START, PAIR_GOAL, 2.0, 30, constraints=[plain])
    with pytest.raises(formqp.InfeasibleError) as cluttered:
        formqp.plan(PAIR_START, PAIR_GOAL, 2.0, 30, constraints=[*DOOR, plain])
    assert str(cluttered.value) == str(alone.value)
    assert cluttered.value.constraints == (plain,)


def test_standard_constraints_that_bind_on_the_detour_are_named():
    # 4 m in 2 s needs 2 m/s; the way through the door about 2.3 m/s.
    with pytest.raises(formqp.ConvergenceError) as err:
        formqp.plan(PAIR_START, PAIR_GOAL, 2.0, 30, constraints=[*DOOR, AgentSpeed(2.1)])
    text = str(err.value)
    assert "breaks AgentSpeed(max=2.1) (exceeded by" in text and len(text) < 400
    assert "not a proof" in text


def test_replanning_through_a_door_keeps_every_tick_clear():
    room = Region([(-3.5, -3.0), (3.5, -3.0), (3.5, 3.0), (-3.5, 3.0)])
    wall = [Obstacle([(-0.1, 0.45), (0.1, 0.45), (0.1, 3.0), (-0.1, 3.0)]),
            Obstacle([(-0.1, -3.0), (0.1, -3.0), (0.1, -0.45), (-0.1, -0.45)])]
    shape = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 0.3]])
    T, K = 4.0, 30
    rp = formqp.Replanner(shape, T, K, constraints=[room, *wall])
    pose, goal = shape + [-2.5, 1.2], shape + [2.5, -0.8]
    walls = shapely.union_all([shapely.Polygon(w.array) for w in wall])
    inside = shapely.Polygon(room.array).buffer(1e-7)
    costs = []
    for tick in range(8):
        p = rp.plan(pose, goal)
        assert p.solution.status is Status.OPTIMAL
        bodies = _bodies(p, None, 600)
        assert max(walls.intersection(s).area for s in bodies) <= 1e-10
        assert all(inside.contains(s) for s in bodies)
        costs.append(p.cost)
        if tick == 3:
            cold = formqp.plan(pose, goal, T, K, constraints=[room, *wall])
            assert p.cost == pytest.approx(cold.cost, rel=1e-3)
            ipopt = _ipopt(p, start=pose, goal=goal, duration=T, steps=K,
                           constraints=[room, *wall])
            assert p.cost <= ipopt * (1 + 1e-4)
        pose = p.at(2 * T / K)
    assert rp._clutter is not None and rp._clutter.cold == 1 and rp._clutter.warm == 7
    # Moving along the plan leaves less to do: the costs fall tick by tick.
    assert all(b < a for a, b in itertools.pairwise(costs))
