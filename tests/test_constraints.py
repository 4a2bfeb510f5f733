"""Constrained plans: agreement with the cvxpy model, feasibility on the recovered paths,
infeasibility reported with the conflicting constraints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from solved_problems import rotate

import formqp

START = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.3]])
GOAL = rotate(START, 2.0) + [3.0, 1.0]

CASES = {
    "speed": [formqp.CentroidSpeed(1.8, end=0.5)],
    "turn-window": [formqp.TurnRate(1.5, start=0.25, end=0.75)],
    "box-detour": [formqp.CentroidBox(lower=(-1.0, -0.5), upper=(4.0, 0.6), end=0.6),
                   formqp.Waypoint(0.5, centroid=(1.0, 0.0))],
    "agent-speed": [formqp.AgentSpeed(3.0, end=0.5)],
    "waypoint-pose": [formqp.Waypoint(0.37, centroid=(0.0, 2.0), heading=1.5),
                      formqp.HeadingRange(-0.1, 2.1)],
    "mixed": [formqp.CentroidSpeed(3.5), formqp.TurnRate(2.5, start=0.2, end=0.8),
              formqp.CentroidBox(lower=(-1, -0.2), upper=(4, 1.2)),
              formqp.HeadingRange(-0.1, 2.05), formqp.Waypoint(0.5, centroid=(1.0, 1.0)),
              formqp.AgentSpeed(6.0)],
}

# Each native backend against the cvxpy model with the same cone handling.
PAIRS = {
    "clarabel": ("clarabel", None, {"solver": "CLARABEL"}, 1e-7),
    "osqp": ("osqp", None, {"solver": "OSQP"}, 1e-6),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("pair", sorted(PAIRS))
def test_backend_agrees_with_cvxpy_model(case, pair):
    solver, settings, reference, rtol = PAIRS[pair]
    cons = CASES[case]
    ref = formqp.plan(START, GOAL, steps=60, solver="cvxpy", constraints=cons, settings=reference)
    plan = formqp.plan(START, GOAL, steps=60, solver=solver, constraints=cons, settings=settings)
    assert plan.solution.status is formqp.Status.OPTIMAL
    assert plan.cost == pytest.approx(ref.cost, rel=rtol)
    free = formqp.closed_form(START, GOAL, steps=60).cost
    assert plan.cost > free * (1 + 1e-4), "the case should make a constraint bind"
    assert plan.max_violation <= 1e-6
    assert plan.distance_error <= 1e-12
    assert plan.goal_error <= 1e-9


@pytest.mark.parametrize("case", sorted(CASES))
def test_checks_see_violations_of_the_free_optimum(case):
    """The recovered-path checks are not vacuous: the unconstrained optimum breaks the case."""
    free = formqp.closed_form(START, GOAL, steps=60)
    probe = dataclasses.replace(free, constraints=tuple(CASES[case]))
    assert probe.max_violation > 1e-3


def test_agent_speed_bound_is_conservative_and_holds_everywhere():
    limit = 3.0
    plan = formqp.plan(START, GOAL, steps=80, constraints=[formqp.AgentSpeed(limit, end=0.5)])
    t = np.linspace(0.0, 0.5, 4001)
    vel = np.gradient(plan.at(t), t, axis=0)
    speed = np.linalg.norm(vel, axis=-1).max(axis=1)
    assert speed.max() <= limit * (1 + 1e-4)
    bound = (np.linalg.norm(plan.centroid_velocity, axis=1)
             + plan.formation.radius * np.abs(plan.turn_rate))[:40]
    assert bound.max() <= limit * (1 + 1e-7)
    assert bound.max() >= limit * (1 - 1e-4)  # the bound binds somewhere


def test_waypoint_between_nodes_is_met_exactly(backend):
    solver, settings, _ = backend
    way = formqp.Waypoint(0.4321, centroid=(0.5, 2.5), heading=0.3)
    plan = formqp.plan(START, GOAL, steps=10, solver=solver, constraints=[way], settings=settings)
    c, th = plan.pose(0.4321)
    assert np.allclose(c, (0.5, 2.5), atol=1e-7)
    assert th == pytest.approx(0.3, abs=1e-7)
    # The same pose re-derived from the agent positions alone.
    pts = plan.at(0.4321)
    assert np.allclose(pts.mean(axis=0), (0.5, 2.5), atol=1e-7)


def test_time_windows_pick_nodes_and_intervals():
    times = np.linspace(0.0, 1.0, 11)
    con = formqp.TurnRate(1.0, start=0.25, end=0.7)
    # Every interval that overlaps [0.25, 0.7], [0.2, 0.3] included.
    assert np.flatnonzero(con.interval_mask(times)).tolist() == [2, 3, 4, 5, 6]
    assert np.flatnonzero(con.node_mask(times)).tolist() == [3, 4, 5, 6, 7]
    assert np.flatnonzero(con.bound_nodes(times)).tolist() == [2, 3, 4, 5, 6, 7]
    # A window of zero length inside an interval: that interval and its two nodes.
    point = formqp.HeadingRange(-1.0, 1.0, start=0.35, end=0.35)
    assert np.flatnonzero(point.interval_mask(times)).tolist() == [3]
    assert np.flatnonzero(point.bound_nodes(times)).tolist() == [3, 4]


def test_centroid_speed_polygon_is_an_inner_approximation():
    # OSQP's polygon is inside the disc: it may cost more, never less, than the cone.
    cons = [formqp.CentroidSpeed(1.8, end=0.5)]
    cone = formqp.plan(START, GOAL, steps=60, solver="clarabel", constraints=cons)
    poly = formqp.plan(START, GOAL, steps=60, solver="osqp", constraints=cons)
    assert poly.cost >= cone.cost * (1 - 1e-9)
    assert poly.cost <= cone.cost * 1.01
    assert "64-gon" in poly.solution.approximation
    speed = np.linalg.norm(poly.centroid_velocity, axis=1)
    assert speed[:30].max() <= 1.8 * (1 + 1e-7)


INFEASIBLE = {
    "too-slow": ([formqp.CentroidSpeed(1.0)], ["CentroidSpeed(max=1.0)"]),
    "heading-range": ([formqp.HeadingRange(-0.1, 1.9), formqp.CentroidSpeed(10.0)],
                      ["HeadingRange(lower=-0.1, upper=1.9)"]),
    "box-vs-waypoint": ([formqp.TurnRate(10.0), formqp.CentroidBox(upper=(2.0, np.inf), end=0.6),
                         formqp.Waypoint(0.5, centroid=(2.5, 0.0))],
                        ["CentroidBox(end=0.6, lower=(-inf, -inf), upper=(2.0, inf))",
                         "Waypoint(time=0.5, centroid=(2.5, 0.0))"]),
}


@pytest.mark.parametrize("case", sorted(INFEASIBLE))
def test_infeasible_constraints_are_named(backend, case):
    solver, settings, _ = backend
    cons, culprits = INFEASIBLE[case]
    with pytest.raises(formqp.InfeasibleError) as err:
        formqp.plan(START, GOAL, steps=100, solver=solver, constraints=cons, settings=settings)
    assert sorted(err.value.labels) == sorted(culprits)
    # The objects themselves, not copies: a caller can drop them from its list.
    assert all(any(c is given for given in cons) for c in err.value.constraints)
    for label in culprits:
        assert label in str(err.value)


def test_window_ending_between_nodes_holds_up_to_its_end():
    # Nodes every 0.1 s; the window ends at 0.35 s, inside [0.3, 0.4]: nodes 0..4 are
    # bound, so the centroid stays in the box until 0.35 s and leaves it after 0.4 s.
    box = formqp.CentroidBox(upper=(0.5, np.inf), end=0.35)
    plan = formqp.plan(START, GOAL, steps=10, constraints=[box])
    x = plan.centroid[:, 0]
    assert x[4] == pytest.approx(0.5, abs=1e-7)   # binds at the end of the last interval
    assert x[5] > 0.5                              # and not after it
    assert plan.pose(0.35)[0][0] <= 0.5 + 1e-9
    assert plan.max_violation <= 1e-9
