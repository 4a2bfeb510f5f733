"""Property tests over random formations, poses, turns and weights."""

from __future__ import annotations

import numpy as np
from conftest import BACKENDS, rotate
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formqp


@st.composite
def motions(draw):
    n = draw(st.integers(1, 50))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from([1e-2, 1.0, 30.0, 1e3]))
    shape = rng.normal(size=(n, 2)) * scale * rng.uniform(0.2, 1.0, size=2)
    origin = rng.uniform(-1e3, 1e3, size=2)
    turn = draw(st.floats(-(np.pi - 0.01), np.pi - 0.01))
    start = rotate(shape, rng.uniform(-np.pi, np.pi)) + origin
    goal = rotate(start - start.mean(0), turn) + start.mean(0) + rng.normal(size=2) * 5 * scale
    weights = rng.uniform(0.1, 10.0, size=n) if draw(st.booleans()) else None
    duration = draw(st.floats(0.1, 100.0))
    steps = draw(st.integers(1, 60))
    return start, goal, weights, duration, steps, turn


def _check_against_closed_form(solver, settings_, rtol, motion):
    start, goal, weights, duration, steps, turn = motion
    exact = formqp.closed_form(start, goal, duration, steps, weights=weights)
    plan = formqp.plan(start, goal, duration, steps, solver=solver, weights=weights,
                       settings=settings_)
    scale = max(1.0, float(np.abs(start).max()), float(np.abs(goal).max()))
    assert plan.solution.status is formqp.Status.OPTIMAL
    assert abs(plan.cost - exact.cost) <= rtol * max(exact.cost, 1e-12) + 1e-12 * scale**2
    assert plan.start_error <= rtol * scale
    assert plan.goal_error <= 1e-6 * max(1.0, plan.formation.radius) + 1e-9 * scale
    assert plan.distance_error <= 1e-12 * scale * 64
    if plan.formation.n_agents > 1 and plan.formation.inertia > 0:
        assert abs(plan.heading[-1] - turn) <= 1e-6


_PROFILE = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


@_PROFILE
@given(motions())
def test_clarabel_matches_closed_form(motion):
    _check_against_closed_form(*BACKENDS["clarabel"], motion)


@_PROFILE
@given(motions())
def test_osqp_matches_closed_form(motion):
    _check_against_closed_form(*BACKENDS["osqp"], motion)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(motions())
def test_cvxpy_matches_closed_form(motion):
    _check_against_closed_form(*BACKENDS["cvxpy-clarabel"], motion)


@settings(max_examples=40, deadline=None)
@given(motions(), st.data())
def test_mirror_and_perturbed_goals_are_rejected(motion, data):
    start, goal, weights, *_ = motion
    n = start.shape[0]
    if n < 3 or formqp.make_formation(start, goal).radius < 1e-1:
        return
    mirrored = goal * np.array([-1.0, 1.0])
    try:
        formqp.make_formation(start, mirrored, weights)
    except formqp.FormationError as err:
        assert "goal" in str(err)
    else:  # a mirror of a collinear formation is a rotation of it
        f = formqp.make_formation(start, goal)
        d = f.offsets / np.linalg.norm(f.offsets, axis=1).max()
        assert np.abs(d[:, 0] * d[0, 1] - d[:, 1] * d[0, 0]).max() < 1e-5 or n < 3
    i = data.draw(st.integers(0, n - 1))
    bent = goal.copy()
    bent[i] += 0.1 * max(1.0, formqp.make_formation(start, goal).radius)
    try:
        formqp.make_formation(start, bent, weights)
        raise AssertionError("a moved agent was accepted")
    except formqp.FormationError as err:
        assert "agent" in str(err)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(motions())
def test_cvxpy_osqp_matches_closed_form(motion):
    _check_against_closed_form(*BACKENDS["cvxpy-osqp"], motion)
