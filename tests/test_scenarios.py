"""Scenario files: loading, validation messages, running, and the output files."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path

import numpy as np
import pytest

import formqp
from formqp.io.scenario import (
    CONSTRAINT_TYPES,
    ScenarioError,
    atomic_write,
    load_scenario,
    parse_scenario,
    run_scenario,
    trajectory_csv,
    write_files,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
SHIPPED = sorted(SCENARIOS.glob("*.toml"))

PIPE = """
name = "pipe"
duration = 1.0
start = [[0.0, 0.0], [0.0, 1.0]]
goal = [[0.5, 0.0], [1.0, 0.8660254037844386]]
"""
TRIANGLE = """
name = "tri"
duration = 2.0
steps = 20
start = [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]]
"""


def deformable_closed_form(s) -> float:
    """(M |Δc|² + tr(ΔA D ΔAᵀ)) / (2 t_f), A the weighted least-squares linear map."""
    m = np.ones(s.n_agents) if s.weights is None else np.asarray(s.weights)
    c0, c1 = m @ s.start / m.sum(), m @ s.goal / m.sum()
    d0, d1 = s.start - c0, s.goal - c1
    D = np.einsum("n,na,nb->ab", m, d0, d0)
    dA = np.einsum("n,na,nb->ab", m, d1, d0) @ np.linalg.inv(D) - np.eye(2)
    return (m.sum() * float((c1 - c0) @ (c1 - c0)) + float(np.trace(dA @ D @ dA.T))) / (
        2.0 * s.duration)


def error_of(text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="case.toml")
    return info.value


def test_library_has_the_promised_scenarios():
    names = {p.stem for p in SHIPPED}
    assert {"paper_example1_pipe", "paper_example2_three_agents", "paper_example3_four_agents",
            "table_speed_zone", "drone_grid_25_turn", "drone_show_1000", "unequal_weights",
            "waypoints", "infeasible_speed_limit"} <= names
    loaded = [load_scenario(p) for p in SHIPPED]
    # The name is the output folder: it must be unique, and matches the file here.
    assert [s.name for s in loaded] == [p.stem for p in SHIPPED]
    counts = {s.name: (s.n_agents, s.duration) for s in loaded}
    assert counts["paper_example2_three_agents"] == (3, 1.0)
    assert counts["paper_example3_four_agents"] == (4, 10.0)
    assert counts["drone_grid_25_turn"][0] == 25
    assert counts["drone_show_1000"][0] == 1000
    assert all(s.expect is not None for s in loaded)


def test_paper_example_1_is_exact():
    s = load_scenario(SCENARIOS / "paper_example1_pipe.toml")
    np.testing.assert_array_equal(s.start, [[0, 0], [0, 1]])
    np.testing.assert_allclose(s.goal, [[0.5, 0], [1, math.sqrt(3) / 2]], atol=1e-15)
    r = run_scenario(s)
    assert r.ok and r.check == "pass"
    assert r.cost == pytest.approx(0.635526, abs=1e-6)
    assert r.closed_form_cost == pytest.approx(r.cost, abs=1e-12)


@pytest.mark.parametrize("path", [p for p in SHIPPED if p.stem != "drone_show_1000"],
                         ids=lambda p: p.stem)
def test_expected_costs_are_the_closed_form_where_nothing_binds(path):
    s = load_scenario(path)
    r = run_scenario(s)
    assert r.ok, r.error
    if r.plan is not None and not r.constraints_bind and s.transform != "rigid":
        # The unconstrained optimum of a shape that scales: c and A linear in time.
        exact = deformable_closed_form(s)
        assert abs(exact - s.expect.cost) <= s.expect.tolerance
    elif r.plan is not None and r.constraints_bind is False:
        cf = formqp.closed_form(s.start, s.goal, s.duration, s.steps, s.weights, s.winding,
                                dynamics=s.dynamics)
        assert abs(cf.cost - s.expect.cost) <= s.expect.tolerance
    if r.plan is not None and r.constraints_bind is None:
        assert s.terrain  # only across terrain is the closed form no optimum at all
    if r.plan is not None and r.constraints_bind:
        # A binding constraint can only raise the cost above the unconstrained optimum.
        assert r.cost > r.unconstrained_cost + 1e-6
        assert r.closed_form_cost is None


def test_infeasible_scenario_passes_by_failing():
    r = run_scenario(load_scenario(SCENARIOS / "infeasible_speed_limit.toml"))
    assert r.status == "infeasible" and r.plan is None
    assert "CentroidSpeed" in r.error
    assert r.ok and r.check == "pass"


def test_shape_and_poses_equal_explicit_positions():
    posed = parse_scenario("""
name = "posed"
duration = 2.0
shape = [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]]
start_pose = { x = 1.0, y = -1.0, heading_deg = 30.0 }
goal_pose = { x = 4.0, y = 2.0, heading_deg = -60.0 }
""")
    c30, s30 = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(posed.start[1], [1 + 2 * c30, -1 + 2 * s30])
    np.testing.assert_allclose(posed.goal[2], [4 + math.sin(math.radians(60)),
                                               2 + math.cos(math.radians(60))])
    r = run_scenario(posed)
    assert r.plan.heading[-1] == pytest.approx(math.radians(-90))


def test_overrides_and_unmet_expectation():
    s = parse_scenario(PIPE + "[expect]\ncost = 0.7\n")
    r = run_scenario(s, solver="osqp", steps=10)
    assert r.plan.steps == 10 and r.plan.solution.solver == "osqp"
    assert r.check == "fail" and not r.ok
    assert r.row()["expected_cost"] == 0.7


BAD_INPUTS = [
    (PIPE + "durration = 2\n", "durration", ["unknown key", "did you mean 'duration'"]),
    (PIPE.replace("duration = 1.0", 'duration = "1"'), "duration", ["expected a number"]),
    (PIPE.replace("duration = 1.0", "duration = -1.0"), "duration", ["must be > 0"]),
    (PIPE.replace('name = "pipe"', 'name = 3'), "name", ["expected a string"]),
    (PIPE.replace('name = "pipe"', 'name = "../pipe"'), "name", ["folder"]),
    (PIPE + "steps = 0\n", "steps", [">= 1"]),
    (PIPE + "steps = 1.5\n", "steps", ["expected an integer"]),
    (PIPE + 'solver = "gurobi"\n', "solver", ["unknown solver 'gurobi'; installed: "]),
    (TRIANGLE, "goal", ["missing field"]),
    (TRIANGLE + "goal = [[0.0, 0.0], [2.0, 0.0, 1.0], [0.0, 1.0]]\n", "goal[1]",
     ["agent 1", "pair"]),
    (TRIANGLE + 'goal = [[0.0, 0.0], [2.0, "a"], [0.0, 1.0]]\n', "goal[1][1]",
     ["expected a number"]),
    (TRIANGLE + "goal = [[0.0, 0.0], [2.0, 0.0]]\n", "goal", ["2 agents", "start has 3"]),
    # The mirror image keeps every distance: only orientation tells it apart.
    (TRIANGLE + "goal = [[0.0, 0.0], [2.0, 0.0], [0.0, -1.0]]\n", "goal",
     ["mirror image", "agents 0"]),
    (TRIANGLE + "goal = [[0.0, 0.0], [3.0, 0.0], [0.0, 1.0]]\n", "goal",
     ["agents 0 and 1", "apart"]),
    (PIPE + "weights = [1.0]\n", "weights", ["one per agent"]),
    (PIPE + "weights = [1.0, -2.0]\n", "weights[1]", ["> 0"]),
    (PIPE + 'shape = [[0.0, 0.0]]\n', "shape", ["either start and goal"]),
    (PIPE.replace("start", "#").replace("goal", "#")
     + "shape = [[0, 0], [1, 0]]\nstart_pose = { x = 0, y = 0 }\ngoal_pose = { x = 1, y = 0, "
       "heading_deg = 0 }\n", "start_pose", ["missing heading_deg"]),
    (PIPE + "[[constraints]]\nmax = 1.0\n", "constraints[0].type", ["missing field"]),
    (PIPE + '[[constraints]]\ntype = "CentroidSped"\nmax = 1.0\n', "constraints[0].type",
     ["unknown constraint type", "did you mean 'CentroidSpeed'"]),
    (PIPE + '[[constraints]]\ntype = "CentroidSpeed"\nmaximum = 1.0\n',
     "constraints[0].maximum", ["unknown key", "did you mean 'max'"]),
    (PIPE + '[[constraints]]\ntype = "CentroidSpeed"\nmax = -1.0\n',
     "constraints[0] (CentroidSpeed)", ["must be > 0"]),
    (PIPE + '[[constraints]]\ntype = "Waypoint"\ntime = 0.5\n', "constraints[0] (Waypoint)",
     ["centroid, a heading or both"]),
    (PIPE + '[expect]\nstatus = "good"\n', "expect.status", ["optimal, infeasible"]),
    (PIPE + '[expect]\nstatus = "infeasible"\ncost = 1.0\n', "expect.cost", ["no cost"]),
    (PIPE + '[expect]\ncost = 1.0\ntol = 1.0\n', "expect.tol", ["did you mean 'tolerance'"]),
]


@pytest.mark.parametrize(("text", "field", "words"), BAD_INPUTS, ids=[c[1] for c in BAD_INPUTS])
def test_each_bad_input_names_file_field_and_reason(text, field, words):
    err = error_of(text)
    assert err.source == "case.toml"
    assert err.field == field
    message = str(err)
    assert message.startswith(f"case.toml: {field}: ")
    for word in words:
        assert word in message


def test_broken_toml_and_unreadable_file(tmp_path):
    err = error_of(PIPE + "steps = \n")
    assert "invalid TOML" in str(err) and "line" in str(err)
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match=r"nope\.toml: cannot read"):
        load_scenario(missing)


def test_scenario_errors_are_formqp_errors():
    assert issubclass(ScenarioError, formqp.FormqpError)
    assert formqp.load_scenario is load_scenario and formqp.run_scenario is run_scenario


def test_registry_maps_type_names_to_classes():
    for name, cls in CONSTRAINT_TYPES.items():
        assert name == cls.__name__ and issubclass(cls, formqp.Constraint)
    s = parse_scenario(PIPE + '[[constraints]]\ntype = "CentroidBox"\nlower = [-1.0, -inf]\n'
                              'upper = [2.0, inf]\nend = 0.5\n')
    (box,) = s.constraints
    assert box == formqp.CentroidBox(lower=(-1.0, -math.inf), upper=(2.0, math.inf), end=0.5)


def test_a_new_constraint_type_needs_one_registry_line(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class SlowCentroid(formqp.CentroidSpeed):
        """A CentroidSpeed under another name, with a field of its own."""

        note: str = ""

    monkeypatch.setitem(CONSTRAINT_TYPES, "SlowCentroid", SlowCentroid)
    s = parse_scenario(PIPE + '[[constraints]]\ntype = "SlowCentroid"\nmax = 3.0\n'
                              'note = "hall"\n')
    assert s.constraints == (SlowCentroid(max=3.0, note="hall"),)


def test_trajectory_csv_gives_the_positions_back_exactly():
    r = run_scenario(parse_scenario(TRIANGLE + "goal = [[3.0, 1.0], [3.0, 3.0], [2.0, 1.0]]\n"))
    p = r.plan
    rows = list(csv.DictReader(io.StringIO(trajectory_csv(p).decode())))
    assert len(rows) == (p.steps + 1) * 3
    xy = np.array([[float(row["x"]), float(row["y"])] for row in rows]).reshape(-1, 3, 2)
    np.testing.assert_array_equal(xy, p.positions)
    assert [int(row["agent"]) for row in rows[:6]] == [0, 1, 2, 0, 1, 2]
    np.testing.assert_array_equal([float(row["heading_rad"]) for row in rows[::3]], p.heading)


def test_files_of_a_failed_run_still_say_why():
    s = load_scenario(SCENARIOS / "infeasible_speed_limit.toml")
    files = run_scenario(s).files(plot=True)
    assert list(files) == ["plan.json"]
    assert b"infeasible" in files["plan.json"] and b"CentroidSpeed" in files["plan.json"]


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    target = tmp_path / "plan.json"
    target.write_bytes(b"old")

    def boom(self, other):
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]
    monkeypatch.undo()
    write_files(tmp_path / "sub", {"a.txt": b"1", "plan.json": b"2"})
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["a.txt", "plan.json"]
