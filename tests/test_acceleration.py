"""Minimum-acceleration plans (``dynamics="acceleration"``): analytic optima, bounds,
the cvxpy cross-model, the full double-integrator problem, smoothness and errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from solved_problems import BACKENDS, rotate

import formqp

START = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.3]])
WEIGHTS = np.array([1.0, 2.0, 0.5])
CONIC = ["clarabel", "cvxpy-clarabel"]


def _plan(start, goal, solver="clarabel", settings=None, **kw):
    return formqp.plan(start, goal, solver=solver, settings=settings, dynamics="acceleration",
                       **kw)


def _installed(keys):
    have = set(formqp.available_solvers())
    return [k for k in keys if BACKENDS[k][0] in have]


def discrete_cubic_cost(mass: float, move2: float, duration: float, steps: int) -> float:
    """Optimum of ½ ∫ M |c̈|² over piecewise-constant accelerations, rest to rest.

    Node velocities v_k = α k (K − k) solve the discrete problem (its Lagrange
    condition is a constant second difference); summing gives
    J_K = 6 M |Δc|² / T³ · K² / (K² − 1), which tends to the cubic's 6 M |Δc|² / T³.
    """
    return 6.0 * mass * move2 / duration**3 * steps**2 / (steps**2 - 1.0)


@pytest.mark.parametrize("key", _installed(BACKENDS))
@pytest.mark.parametrize("steps", [2, 7, 60])
def test_translation_is_the_discrete_cubic(key, steps):
    solver, settings, rtol = BACKENDS[key]
    goal = START + [3.0, -1.5]
    p = _plan(START, goal, solver, settings, duration=2.0, steps=steps, weights=WEIGHTS)
    exact = discrete_cubic_cost(WEIGHTS.sum(), 3.0**2 + 1.5**2, 2.0, steps)
    assert p.solution.status is formqp.Status.OPTIMAL
    assert p.cost == pytest.approx(exact, rel=rtol)
    assert p.solution.objective == pytest.approx(exact, rel=rtol)
    assert np.abs(p.heading).max() <= 1e-12
    assert p.goal_error <= 1e-7


def test_translation_converges_to_the_cubic_path():
    goal = START + [3.0, -1.5]
    errors = []
    for steps in (20, 40):
        p = _plan(START, goal, duration=2.0, steps=steps)
        t = np.linspace(0.0, 2.0, 201)
        s = t / 2.0
        cubic = START.mean(0) + (3 * s**2 - 2 * s**3)[:, None] * np.array([3.0, -1.5])
        errors.append(np.abs(p.pose(t)[0] - cubic).max())
    assert 3.5 <= errors[0] / errors[1] <= 4.5


def test_end_velocities_converge_to_the_hermite_cubic():
    """From and to given velocities, without rotation: the continuous optimum is the
    cubic Hermite path, ½ M ∫ |c̈|² = ½ M (12 |Δc − T(v₀+v₁)/2|² / T³ + |v₁ − v₀|² / T)."""
    goal = START + [3.0, -1.5]
    v0, v1, T = np.array([1.0, 2.0]), np.array([-0.5, 0.5]), 2.0
    M = 3.0
    gap = np.array([3.0, -1.5]) - T * (v0 + v1) / 2
    exact = 0.5 * M * (12 * gap @ gap / T**3 + (v1 - v0) @ (v1 - v0) / T)
    gaps = []
    for steps in (20, 40):
        p = _plan(START, goal, duration=T, steps=steps, start_velocity=[*v0, 0.0],
                  goal_velocity=[*v1, 0.0])
        assert np.allclose(p.velocity_at(0.0), v0) and np.allclose(p.velocity_at(T), v1)
        gaps.append(p.cost - exact)
    assert gaps[0] > gaps[1] > 0
    assert 3.5 <= gaps[0] / gaps[1] <= 4.5


def _bounds(p: formqp.Plan) -> tuple[float, float]:
    """Each term alone (a lower bound) and the cubic heading (36/35 of the θ̇⁴ term)."""
    f = p.formation
    dc = f.goal_centroid - f.start_centroid
    dth, T, M, inertia = p.heading[-1], p.duration, f.mass, f.inertia
    common = 6 * M * (dc @ dc) / T**3 + 6 * inertia * dth**2 / T**3
    return common + 0.5 * inertia * dth**4 / T**3, common + 36 / 35 * inertia * dth**4 / T**3


def _discrete_cubic_heading(p: formqp.Plan) -> formqp.Plan:
    """The plan with the discrete cubic heading (ω_k ∝ k(K − k)): feasible, so no
    cheaper than the optimum."""
    K, h, dth = p.steps, p.duration / p.steps, p.heading[-1]
    k = np.arange(K + 1)
    rate = 6.0 * dth / (h * K * (K**2 - 1)) * k * (K - k)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * h * (rate[1:] + rate[:-1]))])
    return dataclasses.replace(p, heading=heading, heading_rate=rate)


@pytest.mark.parametrize("key", _installed(CONIC))
@pytest.mark.parametrize("turn", [0.7, 2.5, -3.0])
def test_rotation_lies_between_its_bounds(key, turn):
    solver, settings, rtol = BACKENDS[key]
    goal = rotate(START - START.mean(0), turn) + START.mean(0) + [1.0, 2.0]
    costs = []
    for steps in (40, 80):
        p = _plan(START, goal, solver, settings, duration=1.5, steps=steps, weights=WEIGHTS)
        assert p.solution.status is formqp.Status.OPTIMAL
        # The objective carries the θ̇⁴ epigraph auxiliaries (ε >= y⁴, tight only to the
        # interior point's tolerance); Plan.cost integrates the node rates exactly.
        assert p.solution.objective == pytest.approx(p.cost, rel=1e-6)
        assert p.solution.objective >= p.cost * (1 - 1e-9)
        lower, upper = _bounds(p)
        cubic = _discrete_cubic_heading(p)
        assert abs(cubic.heading[-1] - p.heading[-1]) <= 1e-12
        assert lower < p.cost <= cubic.cost * (1 + rtol)
        costs.append(p.cost)
    # The discrete optima decrease like h²; their limit lies below the continuous cubic.
    limit = (4 * costs[1] - costs[0]) / 3
    assert lower < limit < upper


def test_cost_is_the_agents_acceleration_energy():
    """Plan.cost against ½ Σ m_i ∫ |r̈_i|² from second differences of the agent paths
    (Gauss–Legendre in time): the reduction's identity on the recovered paths."""
    goal = rotate(START - START.mean(0), 2.0) + START.mean(0) + [1.0, 2.0]
    p = _plan(START, goal, duration=1.5, steps=30, weights=WEIGHTS)
    x, w = np.polynomial.legendre.leggauss(6)
    h = p.duration / p.steps
    t = (p.times[:-1, None] + h * (x + 1) / 2).ravel()
    d = h / 200
    acc = (p.at(t + d) - 2 * p.at(t) + p.at(t - d)) / d**2
    energy = 0.5 * np.sum(np.tile(w * h / 2, p.steps)[:, None] * WEIGHTS * np.sum(acc**2, -1))
    assert energy == pytest.approx(p.cost, rel=1e-6)


def test_velocities_are_continuous_and_zero_at_rest_ends():
    goal = rotate(START - START.mean(0), 2.0) + START.mean(0) + [1.0, 2.0]
    p = _plan(START, goal, duration=1.5, steps=30)
    assert np.abs(p.velocity_at(np.array([0.0, 1.5]))).max() <= 1e-9
    d = 1e-6
    inner = p.times[1:-1]
    left = (p.at(inner) - p.at(inner - d)) / d
    right = (p.at(inner + d) - p.at(inner)) / d
    speed = np.abs(p.velocity_at(inner)).max()
    assert np.abs(left - right).max() <= 1e-4 * speed
    # The velocity-dynamics optimum jumps to its rate at t = 0.
    jump = formqp.plan(START, goal, duration=1.5, steps=30)
    assert np.abs((jump.at(1e-6) - jump.at(0.0)) / 1e-6).max() > 1.0


CASES = {
    "centroid-acceleration": [formqp.CentroidAcceleration(4.0)],
    "angular-acceleration": [formqp.AngularAcceleration(3.0, start=0.2)],
    "agent-acceleration": [formqp.AgentAcceleration(7.0)],
    "speeds": [formqp.CentroidSpeed(2.0), formqp.TurnRate(1.6), formqp.AgentSpeed(3.2)],
    "box-waypoint": [formqp.CentroidBox(lower=(-0.5, -1.0), upper=(3.0, 1.6)),
                     formqp.Waypoint(0.6, centroid=(0.5, 1.2), heading=0.8),
                     formqp.HeadingRange(-0.1, 1.75)],
}
GOAL = rotate(START - START.mean(0), 1.7) + START.mean(0) + [2.0, 1.0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_constrained_plans_agree_with_the_cvxpy_model(case):
    cons = CASES[case]
    plan = _plan(START, GOAL, duration=1.5, steps=40, constraints=cons)
    ref = _plan(START, GOAL, "cvxpy", {"solver": "CLARABEL"}, duration=1.5, steps=40,
                constraints=cons)
    free = _plan(START, GOAL, duration=1.5, steps=40)
    assert plan.solution.status is formqp.Status.OPTIMAL
    assert plan.cost == pytest.approx(ref.cost, rel=1e-6)
    assert plan.cost > free.cost * (1 + 1e-4), "the case should make a constraint bind"
    assert plan.max_violation <= 1e-6
    assert plan.distance_error <= 1e-12
    # The checks are not vacuous: the free optimum breaks the case.
    assert dataclasses.replace(free, constraints=tuple(cons)).max_violation > 1e-3


def test_agent_acceleration_bound_holds_for_every_agent():
    p = _plan(START, GOAL, duration=1.5, steps=40, constraints=[formqp.AgentAcceleration(7.0)])
    h = p.duration / p.steps
    t = (p.times[:-1, None] + h * np.array([0.1, 0.5, 0.9])).ravel()
    d = h / 50
    acc = (p.at(t + d) - 2 * p.at(t) + p.at(t - d)) / d**2
    assert np.linalg.norm(acc, axis=-1).max() <= 7.0 * (1 + 1e-6)


def test_infeasible_limits_name_the_constraint():
    cons = [formqp.CentroidAcceleration(1.0), formqp.CentroidSpeed(10.0)]
    with pytest.raises(formqp.InfeasibleError) as err:
        _plan(START, GOAL, duration=1.5, steps=30, constraints=cons)
    assert err.value.constraints == (cons[0],)
    with pytest.raises(formqp.InfeasibleError, match="CentroidBox"):
        _plan(START, GOAL, duration=1.5, steps=30, constraints=[formqp.CentroidBox(upper=(1, 9))])


@pytest.mark.skipif("osqp" not in formqp.available_solvers(), reason="osqp missing")
def test_backend_without_cones_refuses_a_turning_formation():
    with pytest.raises(formqp.SolverError, match="second-order cones"):
        _plan(START, GOAL, "osqp", duration=1.5, steps=30)
    with pytest.raises(formqp.SolverError, match="conic solver"):
        _plan(START, GOAL, "cvxpy", {"solver": "OSQP"}, duration=1.5, steps=30)


def test_point_formation_and_bad_arguments():
    one = np.array([[1.0, 2.0]])
    p = _plan(one, one + [2.0, 0.0], "osqp", duration=1.0, steps=10)
    assert p.cost == pytest.approx(discrete_cubic_cost(1.0, 4.0, 1.0, 10), rel=1e-6)
    with pytest.raises(formqp.FormqpError, match="turn rate must be 0"):
        _plan(one, one, start_velocity=[0.0, 0.0, 1.0])
    with pytest.raises(formqp.FormqpError, match="dynamics"):
        formqp.plan(START, GOAL, dynamics="jerk")
    with pytest.raises(formqp.FormqpError, match="start_velocity"):
        _plan(START, GOAL, start_velocity=[1.0, 2.0])
    with pytest.raises(formqp.FormqpError, match="goal_velocity"):
        _plan(START, GOAL, goal_velocity=[1.0, np.nan, 0.0])
    with pytest.raises(formqp.FormqpError, match="only apply with"):
        formqp.plan(START, GOAL, start_velocity=[1.0, 2.0, 0.0])
    with pytest.raises(formqp.FormqpError, match="only applies with"):
        formqp.plan(START, GOAL, constraints=[formqp.AgentAcceleration(3.0)])
    with pytest.raises(formqp.FormqpError, match=r"CentroidAcceleration\.max"):
        formqp.CentroidAcceleration(-1.0)
    # Obstacles are planned through the global mode's cells (tests/test_smooth_clutter.py):
    # one far from a move without a turn leaves the closed form.
    moved = START + [2.0, 1.0]
    far = _plan(START, moved, steps=20, constraints=[formqp.Obstacle([(5, 5), (6, 5), (6, 6)])])
    exact = formqp.closed_form(START, moved, 1.0, 20, dynamics="acceleration").cost
    assert far.cost == pytest.approx(exact, rel=1e-6)


def test_full_double_integrator_problem_agrees_to_second_order():
    pytest.importorskip("casadi")
    from formqp.bench.baselines.full_acceleration import solve_full_acceleration

    rng = np.random.default_rng(4)
    start = rng.normal(size=(4, 2))
    goal = rotate(start - start.mean(0), 1.2) + start.mean(0) + [2.0, 1.0]
    weights = rng.uniform(0.5, 2.0, size=4)
    gaps = []
    for steps in (20, 40):
        red = _plan(start, goal, duration=2.0, steps=steps, weights=weights)
        full = solve_full_acceleration(start, goal, duration=2.0, steps=steps, weights=weights)
        assert full.success, full.status
        assert full.distance_error <= 1e-7
        gaps.append(full.cost - red.cost)
    assert abs(gaps[1]) <= 1e-3 * red.cost
    assert 3.0 <= gaps[0] / gaps[1] <= 5.0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(2, 40), st.floats(-3.0, 3.0),
       st.sampled_from([0.1, 1.0, 20.0]))
def test_random_motions_respect_the_bounds(seed, steps, turn, scale):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 8))
    start = rng.normal(size=(n, 2)) * scale + rng.uniform(-100, 100, size=2)
    goal = rotate(start - start.mean(0), turn) + start.mean(0) + rng.normal(size=2) * scale
    weights = rng.uniform(0.2, 5.0, size=n)
    duration = float(rng.uniform(0.2, 20.0))
    p = _plan(start, goal, duration=duration, steps=steps, weights=weights)
    assert p.solution.status is formqp.Status.OPTIMAL
    lower, _ = _bounds(p)
    assert lower * (1 - 1e-7) <= p.cost <= _discrete_cubic_heading(p).cost * (1 + 1e-7)
    assert p.goal_error <= 1e-7 * max(1.0, scale)
    assert p.distance_error <= 1e-10 * max(1.0, scale) * 100
    assert np.abs(p.velocity_at(np.array([0.0, duration]))).max() <= 1e-7 * max(1.0, scale)


SMOOTH = """
name = "smooth"
duration = 2.0
steps = 20
dynamics = "acceleration"
start = [[0.0, 0.0], [1.0, 0.0]]
goal = [[3.0, 1.0], [4.0, 1.0]]
"""


def test_scenario_files_take_the_dynamics():
    from formqp.io.scenario import parse_scenario, run_scenario

    s = parse_scenario(SMOOTH + 'goal_velocity = [1.0, 0.0, 0.0]\n'
                       '[[constraints]]\ntype = "CentroidAcceleration"\nmax = 9.0\n')
    assert s.dynamics == "acceleration" and s.goal_velocity == (1.0, 0.0, 0.0)
    r = run_scenario(s)
    direct = _plan(s.start, s.goal, duration=2.0, steps=20, goal_velocity=[1.0, 0.0, 0.0],
                   constraints=s.constraints)
    assert r.cost == pytest.approx(direct.cost, rel=1e-9)
    assert r.plan.dynamics == "acceleration"
    assert r.metadata()["plan"]["dynamics"] == "acceleration"
    rest = run_scenario(parse_scenario(SMOOTH))
    assert rest.unconstrained_cost == pytest.approx(discrete_cubic_cost(2.0, 10.0, 2.0, 20))


@pytest.mark.parametrize("extra, field", [
    ('\n', "dynamics"),
    ('start_velocity = [1.0, 2.0]\n', "start_velocity"),
    ('goal_velocity = [1.0, "a", 0.0]\n', "goal_velocity[1]"),
])
def test_scenario_errors_name_the_field(extra, field):
    from formqp.errors import ScenarioError
    from formqp.io.scenario import parse_scenario

    text = SMOOTH.replace('"acceleration"', '"jerk"') if field == "dynamics" else SMOOTH
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text + extra, source="case.toml")
    assert field in str(err.value)


def test_scenario_refuses_acceleration_fields_with_velocity_dynamics():
    from formqp.errors import ScenarioError
    from formqp.io.scenario import parse_scenario

    text = SMOOTH.replace('dynamics = "acceleration"\n', "")
    with pytest.raises(ScenarioError, match="start_velocity"):
        parse_scenario(text + "start_velocity = [0.0, 0.0, 0.0]\n")
    with pytest.raises(ScenarioError, match="AgentAcceleration"):
        parse_scenario(text + '[[constraints]]\ntype = "AgentAcceleration"\nmax = 2.0\n')


# 3-D: a level tetrahedron (z a principal axis) that climbs and yaws.
TETRA = np.array([[1.0, 0.0, 0.5], [-1.0, 0.0, 0.5], [0.0, 1.2, -0.5], [0.0, -1.2, -0.5]])


def _yawed(points, angle, shift):
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    m = points.mean(0)
    return (points - m) @ turn.T + m + np.asarray(shift)


@pytest.mark.parametrize("key", _installed(BACKENDS))
def test_3d_translation_is_the_discrete_cubic(key):
    solver, settings, rtol = BACKENDS[key]
    goal = TETRA + [3.0, 1.0, 2.0]
    p = _plan(TETRA, goal, solver, settings, duration=2.0, steps=30)
    assert p.solution.status is formqp.Status.OPTIMAL
    assert p.cost == pytest.approx(discrete_cubic_cost(4.0, 14.0, 2.0, 30), rel=rtol)
    assert p.positions.shape == (31, 4, 3)


@pytest.mark.parametrize("key", _installed(CONIC))
def test_3d_yaw_lies_between_its_bounds(key):
    solver, settings, rtol = BACKENDS[key]
    goal = _yawed(TETRA, 2.2, (2.0, 1.0, 1.5))
    p = _plan(TETRA, goal, solver, settings, duration=2.0, steps=60)
    lower, _ = _bounds(p)  # with I = I_z, the horizontal inertia
    assert p.formation.inertia == pytest.approx(2 * 1.0 + 2 * 1.44)
    assert lower < p.cost <= _discrete_cubic_heading(p).cost * (1 + rtol)
    ref = _plan(TETRA, goal, "cvxpy", {"solver": "CLARABEL"}, duration=2.0, steps=60,
                constraints=[formqp.CentroidSpeed(1.9), formqp.AgentAcceleration(8.5)])
    mine = _plan(TETRA, goal, duration=2.0, steps=60,
                 constraints=[formqp.CentroidSpeed(1.9), formqp.AgentAcceleration(8.5)])
    assert mine.cost == pytest.approx(ref.cost, rel=1e-6)
    assert mine.cost > p.cost * (1 + 1e-4)
    assert mine.max_violation <= 1e-6
    with pytest.raises(formqp.FormqpError, match=r"4 numbers \(v_x, v_y, v_z, yaw rate\)"):
        _plan(TETRA, goal, start_velocity=[1.0, 0.0, 0.0])


def test_full_3d_double_integrator_problem_agrees_to_second_order():
    pytest.importorskip("casadi")
    from formqp.bench.baselines.full_acceleration import solve_full_acceleration

    goal = _yawed(TETRA, 1.2, (2.0, 1.0, 1.5))
    gaps = []
    for steps in (20, 40):
        red = _plan(TETRA, goal, duration=2.0, steps=steps)
        full = solve_full_acceleration(TETRA, goal, duration=2.0, steps=steps)
        assert full.success, full.status
        assert full.distance_error <= 1e-7
        gaps.append(full.cost - red.cost)
    assert 3.0 <= gaps[0] / gaps[1] <= 5.0
