"""3-D formations that stay level and yaw: closed form on every backend, constraints
against the cvxpy model, the tilt error, the full 3-D problem, properties."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from solved_problems import BACKENDS

import formqp

# z is a principal axis (Σ m d_x d_z = Σ m d_y d_z = 0): the yaw path is then a
# geodesic of the full rigid-body problem too.
TETRA = np.array([[1.0, 0.0, 0.5], [-1.0, 0.0, 0.5], [0.0, 1.2, -0.5], [0.0, -1.2, -0.5]])


def yawed(points: np.ndarray, angle: float, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = points.mean(axis=0)
    return (points - m) @ Rotation.from_euler("z", angle).as_matrix().T + m + np.asarray(shift)


def closed(start, goal, weights=None):
    """Centroids, I_z and M by hand."""
    w = np.ones(len(start)) if weights is None else np.asarray(weights)
    c0, c1 = w @ start / w.sum(), w @ goal / w.sum()
    d = start - c0
    iz = float(np.sum(w * (d[:, 0] ** 2 + d[:, 1] ** 2)))
    return c0, c1, iz, w.sum()


@pytest.mark.parametrize("turn", [0.0, 1.1, -2.9])
def test_closed_form_on_every_backend(backend, turn):
    solver, options, rtol = backend
    start = TETRA + [10.0, -5.0, 30.0]
    goal = yawed(start, turn, (3.0, 1.0, 12.0))
    weights = np.array([1.0, 2.0, 0.5, 1.5])
    T = 4.0
    c0, c1, iz, mass = closed(start, goal, weights)
    exact = (mass * np.sum((c1 - c0) ** 2) + iz * turn**2) / (2 * T)
    p = formqp.plan(start, goal, duration=T, steps=40, solver=solver, settings=options,
                    weights=weights)
    assert p.solution.status is formqp.Status.OPTIMAL
    assert p.cost == pytest.approx(exact, rel=rtol)
    assert formqp.closed_form(start, goal, T, 40, weights=weights).cost == pytest.approx(
        exact, rel=1e-12)
    assert p.positions.shape == (41, 4, 3)
    assert p.goal_error <= 1e-6 and p.distance_error <= 1e-12
    assert p.heading[-1] == pytest.approx(turn, abs=1e-6)
    # The vertical offsets add nothing to the turning energy: I_z ignores them.
    assert p.formation.inertia == pytest.approx(iz)


def test_tilted_goal_names_the_angle():
    tilt = Rotation.from_euler("x", 11.5, degrees=True).as_matrix()
    goal = (TETRA - TETRA.mean(0)) @ tilt.T + [1.0, 2.0, 3.0]
    with pytest.raises(formqp.FormationError,
                       match=r"goal is tilted by 11\.5° about the x axis: only turns about "
                             r"the vertical are supported"):
        formqp.plan(TETRA, goal)
    pitch = Rotation.from_euler("zy", [40, -20], degrees=True).as_matrix()
    with pytest.raises(formqp.FormationError, match=r"tilted by 20\.0°"):
        formqp.plan(TETRA, (TETRA - TETRA.mean(0)) @ pitch.T)
    stretched = TETRA.copy()
    stretched[0, 2] += 0.3
    with pytest.raises(formqp.FormationError, match="agents 0 and"):
        formqp.plan(TETRA, stretched)
    with pytest.raises(formqp.FormationError, match=r"shape \(N, 2\) or \(N, 3\)"):
        formqp.plan(np.zeros((4, 4)), np.zeros((4, 4)))
    with pytest.raises(formqp.FormationError, match="goal: has 3 agents"):
        formqp.plan(TETRA, TETRA[:3])


def test_vertical_line_works_like_a_point():
    line = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0]])
    p = formqp.plan(line, line + [1.0, 2.0, 3.0], duration=2.0, steps=10, solver="osqp")
    assert p.formation.inertia == 0.0
    assert p.cost == pytest.approx(3 * 14 / 4, rel=1e-9)
    assert np.all(p.heading == 0.0)
    with pytest.raises(formqp.FormationError, match=r"tilted by 90\.0°"):
        formqp.plan(line, line[:, [2, 1, 0]])


START = TETRA + [0.0, 0.0, 10.0]
GOAL = yawed(START, 2.0, (6.0, 2.0, 4.0))
CASES = {
    "speed-3d": [formqp.CentroidSpeed(1.7, end=2.0)],
    "altitude": [formqp.CentroidBox(lower=(-10, -10, 9.5), upper=(10, 10, 12.0), end=2.5)],
    "agent-speed": [formqp.AgentSpeed(2.3, end=2.0)],
    "turn": [formqp.TurnRate(0.45, end=1.5), formqp.HeadingRange(-0.1, 1.1, end=2.5)],
    "waypoint": [formqp.Waypoint(1.3, centroid=(1.0, 3.0, 15.0), heading=0.4)],
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("pair", [("clarabel", None, {"solver": "CLARABEL"}, 1e-7),
                                  ("osqp", None, {"solver": "OSQP"}, 1e-6)],
                         ids=["clarabel", "osqp"])
def test_constraints_agree_with_the_cvxpy_model(case, pair):
    solver, options, reference, rtol = pair
    cons = CASES[case]
    plan = formqp.plan(START, GOAL, duration=4.0, steps=40, solver=solver, settings=options,
                       constraints=cons)
    ref = formqp.plan(START, GOAL, duration=4.0, steps=40, solver="cvxpy", settings=reference,
                      constraints=cons)
    free = formqp.closed_form(START, GOAL, 4.0, 40)
    assert plan.solution.status is formqp.Status.OPTIMAL
    assert plan.cost == pytest.approx(ref.cost, rel=rtol)
    assert plan.cost > free.cost * (1 + 1e-4), "the case should make a constraint bind"
    assert plan.max_violation <= 1e-6
    assert plan.distance_error <= 1e-12
    assert dataclasses.replace(free, constraints=tuple(cons)).max_violation > 1e-3


def test_agent_speed_uses_the_horizontal_radius():
    p = formqp.plan(START, GOAL, duration=4.0, steps=40,
                    constraints=[formqp.AgentSpeed(2.3, end=2.0)])
    assert p.formation.radius == pytest.approx(1.2)
    speeds = np.linalg.norm(p.velocity_at(np.linspace(0.0, 2.0, 401)[:-1]), axis=-1)
    assert speeds.max() <= 2.3 * (1 + 1e-7)


def test_planar_only_features_are_clear_errors():
    with pytest.raises(formqp.FormqpError, match="body: a carried body is planar"):
        formqp.plan(START, GOAL, body=[(0, 0), (1, 0), (0, 1)])
    with pytest.raises(formqp.FormqpError, match="3 coordinates but the formation is 2-D"):
        formqp.plan(START[:, :2], START[:, :2] + 1,
                    constraints=[formqp.CentroidBox(upper=(1, 2, 3))])
    with pytest.raises(formqp.FormqpError, match="2 coordinates but the formation is 3-D"):
        formqp.plan(START, GOAL, constraints=[formqp.Waypoint(0.5, centroid=(1, 2))])


def test_full_3d_problem_agrees_to_second_order():
    pytest.importorskip("casadi")
    from formqp.bench.baselines.full_spatial import solve_full_spatial

    goal = yawed(TETRA, 1.0, (2.0, 1.0, 1.5))
    gaps = []
    for steps in (20, 40):
        red = formqp.plan(TETRA, goal, duration=2.0, steps=steps)
        full = solve_full_spatial(TETRA, goal, duration=2.0, steps=steps)
        assert full.success, full.status
        assert full.distance_error <= 1e-7
        gaps.append(red.cost - full.cost)
    assert gaps[0] > gaps[1] > 0
    assert gaps[1] <= 1e-3 * red.cost
    assert 3.0 <= gaps[0] / gaps[1] <= 5.0


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(1, 60), st.floats(-3.1, 3.1),
       st.sampled_from([1e-2, 1.0, 100.0]), st.sampled_from(["clarabel", "osqp"]))
def test_random_level_motions_meet_the_closed_form(seed, steps, turn, scale, solver):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 80))
    start = rng.normal(size=(n, 3)) * scale + rng.uniform(-1e3, 1e3, size=3)
    goal = yawed(start, turn, rng.normal(size=3) * 5 * scale)
    weights = rng.uniform(0.1, 10.0, size=n)
    duration = float(rng.uniform(0.1, 50.0))
    exact = formqp.closed_form(start, goal, duration, steps, weights=weights)
    p = formqp.plan(start, goal, duration, steps, solver=solver, weights=weights)
    rtol = BACKENDS[solver][2]
    size = max(1.0, float(np.abs(start).max()))
    assert p.solution.status is formqp.Status.OPTIMAL
    assert abs(p.cost - exact.cost) <= rtol * max(exact.cost, 1e-12) + 1e-12 * size**2
    assert p.goal_error <= 1e-6 * max(1.0, scale) + 1e-9 * size
    assert p.distance_error <= 1e-12 * size * 64


def test_scenarios_in_3d(tmp_path):
    from pathlib import Path

    from formqp.errors import ScenarioError
    from formqp.io.scenario import load_scenario, parse_scenario, run_scenario

    root = Path(__file__).resolve().parents[1] / "scenarios"
    for name, n in (("drone_square_3d", 4), ("drone_show_3d_300", 300)):
        s = load_scenario(root / f"{name}.toml")
        assert s.start.shape == (n, 3)
        r = run_scenario(s)
        cf = formqp.closed_form(s.start, s.goal, s.duration, s.steps)
        assert r.ok and r.constraints_bind is False
        assert r.cost == pytest.approx(cf.cost, rel=1e-9)
        assert abs(cf.cost - s.expect.cost) <= s.expect.tolerance
    files = r.files(plot=True)
    assert files["plan.png"][:8] == b"\x89PNG\r\n\x1a\n"
    rows = files["trajectory.csv"].decode().splitlines()
    assert rows[0].split(",")[3:6] == ["x", "y", "z"]
    assert len(rows) == 1 + 101 * 300
    last = [float(v) for v in rows[-1].split(",")[3:6]]
    assert np.allclose(last, r.plan.positions[-1, -1])
    tilted = """
name = "tilted"
duration = 1.0
start = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
goal = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.9799247046208296, 0.19936793441719372]]
"""
    with pytest.raises(ScenarioError, match=r"goal.*tilted by 11\.5° about the x axis"):
        parse_scenario(tilted)
    with pytest.raises(ScenarioError, match=r"start\[1\].*triple"):
        parse_scenario(tilted.replace("[1.0, 0.0, 0.0], [0.0, 1.0", "[1.0, 0.0], [0.0, 1.0"))
