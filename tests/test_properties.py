"""Property tests over random formations, poses, turns and weights."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from solved_problems import BACKENDS, closed_form_cost, rotate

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
def test_piqp_matches_closed_form(motion):
    _check_against_closed_form(*BACKENDS["piqp"], motion)
    # And the closed form written from the geometry alone, not by formqp.
    start, goal, weights, duration, steps, _ = motion
    plan = formqp.plan(start, goal, duration, steps, solver="piqp", weights=weights)
    scale = max(1.0, float(np.abs(start).max()), float(np.abs(goal).max()))
    exact = closed_form_cost(start, goal, duration, weights)
    assert abs(plan.cost - exact) <= 1e-6 * max(exact, 1e-12) + 1e-12 * scale**2


@st.composite
def limited_motions(draw):
    """A motion with a box that cuts into it up to a time between nodes and a turn-rate
    limit on another window: both bind, and both are linear rows (PIQP's problems)."""
    n = draw(st.integers(2, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from([0.1, 1.0, 30.0]))
    shape = rng.normal(size=(n, 2)) * scale
    turn = draw(st.floats(-3.0, 3.0).filter(lambda t: abs(t) > 0.1))
    move = np.array([draw(st.floats(1.0, 10.0)), draw(st.floats(-3.0, 3.0))]) * scale
    start = rotate(shape, rng.uniform(-np.pi, np.pi)) + rng.uniform(-100, 100, size=2)
    goal = rotate(start - start.mean(0), turn) + start.mean(0) + move
    duration = draw(st.floats(0.5, 20.0))
    steps = draw(st.integers(4, 60))
    h = duration / steps
    # A window end strictly between two nodes.
    end = (draw(st.integers(1, steps - 2)) + draw(st.floats(0.05, 0.95))) * h
    reach = draw(st.floats(0.1, 0.8)) * end / duration
    c0 = start.mean(0)
    box = formqp.CentroidBox(upper=(c0[0] + reach * move[0], np.inf), end=end)
    lo = draw(st.floats(0.0, 0.5)) * duration
    rate = formqp.TurnRate(max=draw(st.floats(0.2, 0.9)) * abs(turn) / duration,
                           start=lo, end=lo + draw(st.floats(0.1, 0.5)) * duration)
    return start, goal, duration, steps, [box, rate]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(limited_motions())
def test_piqp_keeps_windows_that_end_between_nodes(motion):
    """PIQP (what ``auto`` uses for linear rows) against the cvxpy model, written from
    the constraint objects, and the limits measured on the agent paths."""
    start, goal, duration, steps, cons = motion
    plan = formqp.plan(start, goal, duration, steps, solver="piqp", constraints=cons)
    ref = formqp.plan(start, goal, duration, steps, solver="cvxpy", constraints=cons,
                      settings={"solver": "CLARABEL"})
    assert plan.solution.status is ref.solution.status is formqp.Status.OPTIMAL
    # The reference stops at CLARABEL's absolute gap of 1e-8 (its default), a relative
    # 6e-6 on a cost of 1.6e-3 (a short move far from the origin that hypothesis found).
    assert abs(plan.cost - ref.cost) <= 1e-6 * ref.cost + 1e-8
    size = max(1.0, float(np.abs(goal - start).max()))
    assert plan.violations[cons[0].label()] <= 1e-7 * size
    # A rate is held to the residual tolerance of its own unit's largest bound (at
    # least 1 rad/s): hypothesis found a PIQP plan 3.1e-8 rad/s over a limit of 0.25,
    # a relative 1.2e-7 of it, which that tolerance (1e-6 rad/s here) admits.
    assert plan.violations[cons[1].label()] <= formqp.solvers.RESIDUAL_TOL * max(
        1.0, cons[1].max)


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


@st.composite
def point_sets_and_boxes(draw):
    """Point sets (their hulls: points, segments, polygons) near a rotated rectangle."""
    n = draw(st.integers(1, 8))
    coords = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
    pts = np.array(draw(st.lists(st.tuples(coords, coords), min_size=n, max_size=n)))
    w, h = draw(st.floats(0.1, 2.0)), draw(st.floats(0.1, 2.0))
    a = draw(st.floats(0.0, np.pi))
    box = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    return pts, box @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])


@settings(max_examples=200, deadline=None)
@given(point_sets_and_boxes())
def test_hull_separation_is_the_largest_gap_over_all_directions(case):
    # A certificate and a bound, independent of how the separation is computed: the
    # returned line has exactly the returned gap, and no direction of a fine fan
    # separates the hull from the obstacle by more.
    from formqp.geometry import hull_separation

    pts, box = case
    normal, gap = hull_separation(pts[None], box)
    u, g = normal[0], float(gap[0])
    assert abs(np.linalg.norm(u) - 1.0) < 1e-9
    assert abs((pts @ u).min() - (box @ u).max() - g) < 1e-9
    fan = np.linspace(0.0, 2.0 * np.pi, 7200, endpoint=False)
    dirs = np.stack([np.cos(fan), np.sin(fan)], axis=1)
    widest = float(((pts @ dirs.T).min(axis=0) - (box @ dirs.T).max(axis=0)).max())
    assert g >= widest - 1e-9
    # The fan's best direction is within 2.6e-5 rad of the best one.
    assert g <= widest + 1e-3 * (1.0 + np.abs(pts).max())


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 9), st.integers(0, 9), st.integers(0, 2**32 - 1))
def test_select_rows_is_the_dense_selection(m, n, seed):
    # The split of rows PIQP takes is built without scipy's checks: its arrays must
    # still be what scipy would accept and what dense indexing gives.
    import scipy.sparse as sp

    from formqp.qp.assembly import select_rows

    rng = np.random.default_rng(seed)
    A = sp.random(m, n, 0.4, format="csc", random_state=rng)
    mask = rng.random(m) < 0.5
    B = select_rows(A, mask)
    B.check_format(full_check=True)
    assert B.shape == (int(mask.sum()), n)
    assert np.array_equal(B.toarray(), A.toarray()[mask])
    z = rng.normal(size=n)
    assert np.allclose(B @ z, A.toarray()[mask] @ z)
