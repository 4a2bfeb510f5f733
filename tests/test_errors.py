"""Every kind of bad input raises its own error with a message that names the culprit."""

from __future__ import annotations

import numpy as np
import pytest
from solved_problems import EXAMPLE_GOAL, EXAMPLE_START, rotate

import formqp

TRIANGLE = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 1.0], [1.5, 1.5]])
MOVED = rotate(TRIANGLE, 0.7) + [3.0, 1.0]


def test_errors_form_one_tree():
    for cls in (formqp.FormationError, formqp.InfeasibleError, formqp.SolverError,
                formqp.SolverUnavailableError):
        assert issubclass(cls, formqp.FormqpError)
    assert issubclass(formqp.FormqpError, ValueError)
    assert issubclass(formqp.SolverUnavailableError, formqp.SolverError)


def test_mirror_image_is_named():
    mirrored = MOVED * np.array([1.0, -1.0])
    with pytest.raises(formqp.FormationError, match="mirror image") as err:
        formqp.plan(TRIANGLE, mirrored)
    assert "agents 0," in str(err.value)


def test_changed_distance_names_the_agents():
    bent = MOVED.copy()
    bent[2] += [0.3, 0.0]
    with pytest.raises(formqp.FormationError, match=r"agents \d and 2|agents 2 and \d") as err:
        formqp.plan(TRIANGLE, bent)
    assert "apart at the start" in str(err.value)


def test_reordered_agents_are_named():
    swapped = MOVED[[0, 2, 1, 3]]
    with pytest.raises(formqp.FormationError, match="reordered") as err:
        formqp.plan(TRIANGLE, swapped)
    assert "goal agent 1 matches start agent 2" in str(err.value)


@pytest.mark.parametrize("bad, field", [
    (np.zeros((3,)), "start"),
    (np.zeros((2, 3)), "start"),
    (np.zeros((0, 2)), "start"),
    ([["a", "b"]], "start"),
])
def test_bad_start_shapes(bad, field):
    with pytest.raises(formqp.FormationError, match=f"^{field}: "):
        formqp.plan(bad, EXAMPLE_GOAL)


def test_agent_count_mismatch():
    with pytest.raises(formqp.FormationError, match="goal: has 3 agents but start has 2"):
        formqp.plan(EXAMPLE_START, np.zeros((3, 2)))


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_positions_name_the_agent(value):
    goal = EXAMPLE_GOAL.copy()
    goal[1, 0] = value
    with pytest.raises(formqp.FormationError, match="goal: agent 1 has a non-finite position"):
        formqp.plan(EXAMPLE_START, goal)


@pytest.mark.parametrize("weights, message", [
    ([1.0, 0.0], "agent 1 has weight 0.0"),
    ([-1.0, 1.0], "agent 0 has weight -1.0"),
    ([1.0, np.nan], "agent 1 has weight nan"),
    ([1.0], r"expected shape \(2,\)"),
])
def test_bad_weights(weights, message):
    with pytest.raises(formqp.FormationError, match=message):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, weights=weights)


@pytest.mark.parametrize("kwargs, message", [
    ({"duration": 0.0}, "duration: must be finite and > 0"),
    ({"duration": -1.0}, "duration: must be finite and > 0"),
    ({"duration": np.inf}, "duration: must be finite and > 0"),
    ({"duration": "1"}, "duration: expected a number"),
    ({"steps": 0}, "steps: must be >= 1"),
    ({"steps": 2.5}, "steps: expected an integer"),
    ({"steps": True}, "steps: expected an integer"),
    ({"winding": 0.5}, "winding: expected an integer"),
    ({"constraints": ["speed"]}, r"constraints\[0\]: expected a formqp constraint"),
])
def test_bad_arguments(kwargs, message):
    with pytest.raises(formqp.FormqpError, match=message):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, **kwargs)


@pytest.mark.parametrize("make, message", [
    (lambda: formqp.CentroidSpeed(0.0), "CentroidSpeed.max: must be > 0"),
    (lambda: formqp.TurnRate(-1.0), "TurnRate.max: must be > 0"),
    (lambda: formqp.AgentSpeed(np.nan), "AgentSpeed.max: expected a finite number"),
    (lambda: formqp.CentroidBox(lower=(1.0, 0.0), upper=(0.0, 1.0)), "on axis x"),
    (lambda: formqp.CentroidBox(lower=(1.0,)), "CentroidBox.lower: expected two numbers"),
    (lambda: formqp.HeadingRange(1.0, 0.0), "HeadingRange: lower 1.0 exceeds upper 0.0"),
    (lambda: formqp.Waypoint(0.5), "Waypoint: give a centroid, a heading or both"),
    (lambda: formqp.Waypoint(0.5, heading=0.1, start=0.2), "Waypoint: start and end do not"),
    (lambda: formqp.TurnRate(1.0, start=0.8, end=0.2), "window end 0.2 is before its start"),
])
def test_bad_constraints(make, message):
    with pytest.raises(formqp.FormqpError, match=message):
        make()


def test_waypoint_outside_the_horizon():
    with pytest.raises(formqp.FormqpError, match=r"time 2.0 is outside \[0, 1.0\]"):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL,
                    constraints=[formqp.Waypoint(2.0, centroid=(0.0, 0.0))])


@pytest.mark.parametrize("solver, settings, name", [
    ("clarabel", {"tol_gap_rell": 1e-9}, "tol_gap_rell"),
    ("osqp", {"epsabs": 1e-9}, "epsabs"),
    ("cvxpy", {"solver": "CLARABEL", "bogus": 1}, "bogus"),
    ("cvxpy", {"solver": "OSQP", "max_iters": 10}, "max_iters"),
])
def test_unknown_settings_are_rejected(solver, settings, name):
    with pytest.raises(formqp.SolverError, match=f"unknown setting.*{name}"):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver=solver, settings=settings)


def test_unknown_cvxpy_solver():
    with pytest.raises(formqp.SolverError, match=r"solver 'NOPE' is not installed.*CLARABEL"):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="cvxpy", settings={"solver": "NOPE"})


def test_unknown_backend_lists_installed():
    installed = ", ".join(formqp.available_solvers())
    with pytest.raises(formqp.SolverError,
                       match=f"unknown solver 'gurobi'; installed: {installed}") as info:
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="gurobi")
    # Unavailable is for a known backend whose package is missing.
    assert not isinstance(info.value, formqp.SolverUnavailableError)


def test_missing_backend_names_the_pip_extra(monkeypatch):
    import formqp.solvers as registry

    real = registry._load
    monkeypatch.setattr(registry, "_load", lambda name: None if name == "cvxpy" else real(name))
    with pytest.raises(formqp.SolverUnavailableError, match=r'pip install "formqp\[cvxpy\]"'):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="cvxpy")
    assert "cvxpy" not in formqp.available_solvers()


def test_solver_that_stops_early_is_an_error_not_a_plan():
    start, goal = TRIANGLE, MOVED
    cons = [formqp.CentroidSpeed(4.0, end=0.5)]
    with pytest.raises(formqp.SolverError, match="max_iterations"):
        formqp.plan(start, goal, solver="clarabel", constraints=cons, settings={"max_iter": 2})


def test_inaccurate_answer_is_flagged_not_optimal():
    # OSQP at its own loose default tolerance: formqp's residual check must notice.
    # A speed limit that binds in the first half.
    start = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.3]])
    goal = rotate(start, 2.0) + [3.0, 1.0]
    cons = [formqp.CentroidSpeed(1.8, end=0.5)]
    loose = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False}
    with pytest.warns(formqp.InaccurateSolutionWarning, match="not accurate"):
        plan = formqp.plan(start, goal, solver="osqp", constraints=cons, settings=loose)
    assert plan.solution.status is formqp.Status.INACCURATE
    exact = formqp.plan(start, goal, constraints=cons)
    assert exact.solution.status is formqp.Status.OPTIMAL
    assert abs(plan.cost - exact.cost) > 1e-5 * exact.cost
