"""Reference scenarios with known answers, on every installed backend."""

from __future__ import annotations

import numpy as np
import pytest
from solved_problems import EXAMPLE_COST, EXAMPLE_GOAL, EXAMPLE_START, rotate

import formqp


@pytest.mark.parametrize("steps", [1, 10, 100, 1000])
def test_worked_example(backend, steps):
    solver, settings, _ = backend
    plan = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, duration=1.0, steps=steps, solver=solver,
                       settings=settings)
    assert plan.cost == pytest.approx(EXAMPLE_COST, abs=1e-6)
    assert plan.distance_error <= 1e-12
    assert plan.goal_error <= 1e-12
    assert plan.solution.status is formqp.Status.OPTIMAL
    assert plan.times.shape == (steps + 1,)
    assert plan.centroid.shape == (steps + 1, 2)
    assert plan.heading.shape == (steps + 1,)
    assert plan.positions.shape == (steps + 1, 2, 2)
    assert plan.velocities.shape == (steps, 2, 2)


def test_worked_example_by_hand():
    # c moves from (0, 0.5) to (0.75, √3/4); the pipe turns by −30°; I = 2 · 0.5².
    dc = np.array([0.75, np.sqrt(3) / 4 - 0.5])
    expected = (2 * dc @ dc + 0.5 * (np.pi / 6) ** 2) / 2
    plan = formqp.closed_form(EXAMPLE_START, EXAMPLE_GOAL, duration=1.0, steps=7)
    assert plan.cost == pytest.approx(expected, rel=1e-14)
    assert expected == pytest.approx(EXAMPLE_COST, abs=1e-6)
    assert plan.heading[-1] == pytest.approx(-np.pi / 6, rel=1e-14)


def test_optimum_moves_at_constant_rates(backend):
    solver, settings, _ = backend
    plan = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, steps=50, solver=solver, settings=settings)
    v = plan.centroid_velocity
    w = plan.turn_rate
    assert np.allclose(v, v.mean(axis=0), atol=1e-5)
    assert np.allclose(w, w.mean(), atol=1e-5)


def test_at_is_rigid_between_nodes_and_matches_nodes():
    plan = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, steps=3)
    assert np.allclose(plan.at(plan.times), plan.positions, atol=1e-15)
    t = np.linspace(0.0, 1.0, 997)
    pts = plan.at(t)
    gap = np.linalg.norm(pts[:, 0] - pts[:, 1], axis=-1)
    assert np.abs(gap - 1.0).max() <= 1e-14
    # Agents move on arcs, not chords: the midpoint of an interval is off the chord.
    mid = plan.at(0.5 * (plan.times[0] + plan.times[1]))
    chord = 0.5 * (plan.positions[0] + plan.positions[1])
    assert np.linalg.norm(mid - chord, axis=1).max() > 1e-4
    with pytest.raises(ValueError, match="t: times"):
        plan.at(1.5)


def test_velocities_integrate_to_displacement():
    plan = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, steps=400)
    h = plan.times[1] - plan.times[0]
    # Midpoint velocities integrate the arcs to second order.
    moved = plan.velocities.sum(axis=0) * h
    assert np.allclose(moved, EXAMPLE_GOAL - EXAMPLE_START, atol=1e-5)


@pytest.mark.parametrize("winding", [-1, 1, 2])
def test_winding_adds_full_turns(winding):
    start = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.0]])
    goal = rotate(start, 0.4) + [1.0, -2.0]
    plan = formqp.plan(start, goal, steps=200, winding=winding)
    turn = 0.4 + 2 * np.pi * winding
    assert plan.heading[-1] == pytest.approx(turn, abs=1e-12)
    assert plan.goal_error <= 1e-9
    assert plan.cost == pytest.approx(
        formqp.closed_form(start, goal, winding=winding).cost, rel=1e-8)
    assert plan.cost > formqp.closed_form(start, goal).cost


def test_shortest_turn_is_default_either_way():
    start = np.array([[0.0, 0.0], [1.0, 0.0]])
    for angle in (3.0, -3.0):
        plan = formqp.closed_form(start, rotate(start, angle))
        assert plan.heading[-1] == pytest.approx(angle, abs=1e-12)
    # 3.5 rad is −2.78 rad the short way.
    plan = formqp.closed_form(start, rotate(start, 3.5))
    assert plan.heading[-1] == pytest.approx(3.5 - 2 * np.pi, abs=1e-12)


def test_weights_shift_the_centroid_and_the_inertia():
    start = np.array([[0.0, 0.0], [3.0, 0.0]])
    goal = rotate(start, np.pi / 2) + [5.0, 1.0]
    weights = np.array([2.0, 1.0])
    plan = formqp.plan(start, goal, duration=2.0, steps=40, weights=weights)
    f = plan.formation
    assert np.allclose(f.start_centroid, [1.0, 0.0])
    assert f.inertia == pytest.approx(2 * 1.0 + 1 * 4.0)
    # Weighted energy of the recovered agent paths, integrated independently on a fine grid.
    t = np.linspace(0.0, 2.0, 20001)
    vel = np.gradient(plan.at(t), t, axis=0)
    energy = 0.5 * np.trapezoid(np.einsum("n,tn->t", weights, (vel**2).sum(-1)), t)
    assert plan.cost == pytest.approx(energy, rel=1e-5)
    assert plan.cost == pytest.approx(
        formqp.closed_form(start, goal, 2.0, weights=weights).cost, rel=1e-9)


def test_single_agent_moves_straight():
    plan = formqp.plan([[1.0, 2.0]], [[4.0, 6.0]], duration=2.0, steps=10)
    assert plan.cost == pytest.approx(25.0 / 4.0, rel=1e-9)
    assert np.allclose(plan.heading, 0.0)
    assert plan.distance_error == 0.0


def test_large_formation_uses_documented_bound():
    rng = np.random.default_rng(3)
    start = rng.normal(size=(400, 2)) * 10
    goal = rotate(start, 1.1) + [30.0, -4.0]
    plan = formqp.plan(start, goal, steps=20)
    assert plan.distance_error_is_bound
    assert plan.distance_error <= 1e-10
    # The bound really bounds: compare with every pair at a few nodes.
    i, j = np.triu_indices(400, 1)
    d0 = np.linalg.norm(start[i] - start[j], axis=1)
    for k in (0, 7, 20):
        d = np.linalg.norm(plan.positions[k, i] - plan.positions[k, j], axis=1)
        assert np.abs(d - d0).max() <= plan.distance_error + 1e-15


@pytest.mark.parametrize("n", [5, 200])
def test_distance_check_sees_a_bent_formation(n):
    from formqp.recovery.checks import distance_error

    rng = np.random.default_rng(n)
    start = rng.normal(size=(n, 2))
    path = np.stack([rotate(start, a) + a for a in np.linspace(0.0, 1.0, 6)])
    assert distance_error(start, path) <= 1e-12
    path[3, n // 2] += [1e-4, 0.0]
    # Exact for small N, a bound (at most twice the displacement) for large N.
    assert 0.5e-4 <= distance_error(start, path) <= 2.0e-4
