"""Bad, extreme and misleading inputs: each is one clear error, never a silent wrong answer.

Reproducers use the worked example ``S = [(0,0),(0,1)]; G = [(.5,0),(1,√3/2)]``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from solved_problems import EXAMPLE_COST, EXAMPLE_GOAL, EXAMPLE_START, rotate

import formqp
from formqp.cli import main
from formqp.geometry import separation
from formqp.io.scenario import parse_scenario, run_scenario
from formqp.model.problem import MAX_HEADING_CHANGE

S = [(0.0, 0.0), (0.0, 1.0)]
G = [(0.5, 0.0), (1.0, 3**0.5 / 2)]
TRIANGLE = np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 0.7]])
INF = math.inf
ROOT = Path(__file__).resolve().parents[1]
PIPE = ROOT / "scenarios" / "paper_example1_pipe.toml"


# 1. Bounds that can never hold --------------------------------------------------------

@pytest.mark.parametrize("make, field", [
    (lambda: formqp.CentroidBox(lower=(INF, 0.0), upper=(INF, 10.0)), "CentroidBox.lower"),
    (lambda: formqp.CentroidBox(upper=(-INF, 1.0)), "CentroidBox.upper"),
    (lambda: formqp.HeadingRange(INF, INF), "HeadingRange.lower"),
    (lambda: formqp.HeadingRange(-INF, -INF), "HeadingRange.upper"),
])
def test_impossible_infinite_bounds_are_errors(make, field):
    with pytest.raises(formqp.FormqpError, match=f"^{field}: .*can never hold"):
        make()


# 2. Congruence tolerance relative to the formation's size -------------------------------

@pytest.mark.parametrize("size", [1e-8, 1e-4, 1.0, 1e3])
def test_tiny_formations_are_judged_at_their_own_size(size):
    tri = TRIANGLE * size
    moved = rotate(tri, 0.4) + size
    for wrong in (tri * [1.0, -1.0], 20.0 * tri, tri * [1.0 + 1e-3, 1.0]):
        with pytest.raises(formqp.FormationError, match="not congruent"):
            formqp.plan(tri, wrong, steps=4)
    # The true rigid image still passes, at every size.
    p = formqp.plan(tri, moved, steps=4)
    assert p.goal_error <= p.formation.tolerance <= 3e-6 * size


def test_usual_inputs_with_rounded_coordinates_still_pass():
    # Six significant digits, as a user types them.
    assert formqp.plan(S, [(0.5, 0.0), (1.0, 0.866025)], steps=4).cost == pytest.approx(
        EXAMPLE_COST, rel=1e-5)
    far = np.array(S) + 1e7
    assert formqp.plan(far, np.array(G) + 1e7, steps=4).cost == pytest.approx(
        EXAMPLE_COST, rel=1e-6)


# 3. Windings and the goal -----------------------------------------------------------

@pytest.mark.parametrize("winding", [10**12, 2**62, -(10**9)])
def test_unrepresentable_windings_are_refused(winding):
    with pytest.raises(formqp.FormqpError, match=r"^winding: .*represented"):
        formqp.plan(S, G, winding=winding)


def test_the_largest_winding_allowed_still_reaches_the_goal():
    turns = int(MAX_HEADING_CHANGE / (2 * math.pi)) - 1
    p = formqp.plan(S, G, winding=turns, steps=10)
    assert p.goal_error <= p.formation.tolerance


def test_a_plan_that_misses_the_goal_fails_its_scenario(monkeypatch):
    # A planner that comes back 1e-3 off the goal: the run must not pass.
    real = formqp.io.run.plan

    def off(*args, **kwargs):
        p = real(*args, **kwargs)
        p.centroid[-1] += 1e-3
        return p

    monkeypatch.setattr(formqp.io.run, "plan", off)
    r = run_scenario(formqp.load_scenario(PIPE))
    assert r.status == "goal_missed" and not r.ok
    assert "misses the goal by 0.001" in r.error


# 4 and 5. Time windows ------------------------------------------------------------------

def test_rate_limit_holds_on_every_interval_that_overlaps_its_window(backend):
    solver, settings, _ = backend
    # steps=1: the only interval overlaps [0, 0.5], so the limit holds on it; the
    # motion needs 0.75, so there is no plan.
    with pytest.raises(formqp.InfeasibleError):
        formqp.plan(S, G, steps=1, constraints=[formqp.CentroidSpeed(0.3, end=0.5)],
                    solver=solver, settings=settings)
    p = formqp.plan(S, G, steps=7, constraints=[formqp.CentroidSpeed(0.3, end=0.5)],
                    solver=solver, settings=settings)
    speed = np.linalg.norm(p.centroid_velocity, axis=1)
    assert speed[:4].max() <= 0.3 * (1 + 1e-6)      # [3/7, 4/7] overlaps the window
    assert p.max_violation <= 1e-6


def test_position_bound_holds_up_to_the_window_end(backend):
    solver, settings, _ = backend
    box = formqp.CentroidBox(upper=(0.1, INF), end=0.55)
    p = formqp.plan(S, G, steps=4, constraints=[box], solver=solver, settings=settings)
    t = np.linspace(0.0, 0.55, 56)
    assert p.pose(t)[0][:, 0].max() <= 0.1 + 1e-6
    assert p.max_violation <= 1e-6


def test_violations_are_measured_on_the_window_itself():
    # A path that obeys the old reading (nodes inside the window only) but not the
    # window: the closed form passes 0.5 s at x = 0.25 + ..., beyond a bound of 0.3.
    p = formqp.closed_form(S, G, steps=1)
    path = formqp.Plan(formation=p.formation, times=p.times, centroid=p.centroid,
                       heading=p.heading, solution=p.solution,
                       constraints=(formqp.CentroidSpeed(0.3, end=0.5),
                                    formqp.CentroidBox(upper=(0.2, INF), end=0.5)))
    v = list(path.violations.values())
    assert v[0] == pytest.approx(np.linalg.norm(path.centroid_velocity[0]) - 0.3, rel=1e-6)
    x_mid = path.pose(0.5)[0][0]
    assert v[1] == pytest.approx(x_mid - 0.2, rel=1e-6)


@pytest.mark.parametrize("con", [formqp.TurnRate(1.0, start=2.0),
                                 formqp.CentroidBox(upper=(1, 1), start=1.5, end=3.0),
                                 formqp.HeadingRange(-1.0, 1.0, end=-0.1)])
def test_window_outside_the_plan_is_an_error(con):
    with pytest.raises(formqp.FormqpError, match="lies outside the plan's"):
        formqp.plan(S, G, duration=1.0, constraints=[con])


def test_window_outside_the_plan_in_a_scenario_names_the_constraint():
    text = (PIPE.read_text()
            + '\n[[constraints]]\ntype = "TurnRate"\nmax_deg_per_s = 90\nstart = 5.0\n')
    with pytest.raises(formqp.ScenarioError, match=r"constraints\[0\].*outside"):
        parse_scenario(text)


# 7. Costs from differences ----------------------------------------------------------

@pytest.mark.parametrize("x", [1e8, 1e10])
def test_closed_form_is_exact_far_from_the_origin(x):
    s, g = np.array(S) + [x, 0.0], np.array(G) + [x, 0.0]
    dc = (g - s).mean(axis=0)
    for steps in (1, 100, 10_000):
        p = formqp.closed_form(s, g, steps=steps)
        exact = (2 * float(dc @ dc) + 0.5 * p.heading[-1] ** 2) / 2.0
        assert p.cost == pytest.approx(exact, rel=1e-12)
        assert p.solution.objective == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("solver", ["clarabel", "osqp", "piqp"])
def test_a_plan_far_from_the_origin_costs_what_it_costs_at_the_origin(solver):
    # The offset is exact in floating point, so the problem is the same one; the cost
    # comes from the motion the backend solved (scaled, relative to the start), not
    # from differences of map-sized nodes.
    s, g = np.array(S) + [1e10, 0.0], np.array(G) + [1e10, 0.0]
    p = formqp.plan(s, g, steps=100, solver=solver)
    near = formqp.plan(S, G, steps=100, solver=solver)
    assert p.cost == pytest.approx(near.cost, rel=1e-9)
    assert p.solution.objective == pytest.approx(p.cost, rel=1e-7)


# 8-10, 21. The command line ----------------------------------------------------------

def _scenario(folder: Path, name: str, extra: str = "") -> Path:
    path = folder / f"{name[:20]}.toml"
    path.write_text(PIPE.read_text().replace('name = "paper_example1_pipe"', f'name = "{name}"')
                    + extra)
    return path


def test_batch_survives_a_name_too_long_for_a_folder(tmp_path, capsys):
    _scenario(tmp_path, "a" * 300)
    _scenario(tmp_path, "fine")
    code = main(["batch", str(tmp_path), "--out", str(tmp_path / "out"), "--no-plot",
                 "--no-progress", "--workers", "1"])
    out = capsys.readouterr().out
    assert code == 1
    assert "1 ok, 1 failed" in out and "at most 100" in out
    assert (tmp_path / "out" / "fine" / "plan.json").is_file()


@pytest.mark.parametrize("command", ["plan", "batch"])
def test_unusable_out_folders_are_usage_errors(tmp_path, capsys, command):
    afile = tmp_path / "afile"
    afile.write_text("")
    for out in (afile, afile / "below", Path("/proc/formqp-test")):
        code = main([command, str(PIPE), "--out", str(out), "--no-plot"]
                    + (["--no-progress"] if command == "batch" else []))
        err = capsys.readouterr().err
        assert code == 2
        assert err.count("\n") == 1 and "--out: cannot write to" in err


@pytest.mark.parametrize("address", ["not-an-address", "foo://bar:1", "tcp://host-without-port"])
def test_bad_scheduler_addresses_are_usage_errors(tmp_path, capsys, address):
    code = main(["batch", str(PIPE), "--out", str(tmp_path), "--scheduler", address,
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("formqp: error: --scheduler") and err.count("\n") == 1


@pytest.mark.subprocess
def test_plan_into_a_closed_pipe_has_no_traceback(tmp_path):
    # Python's own stdout, closed by the reader after the first line.
    cmd = [sys.executable, "-m", "formqp.cli", "plan", str(PIPE), "--out", str(tmp_path),
           "--no-plot"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipeError" not in err


def test_rerun_that_fails_removes_stale_outputs(tmp_path, capsys):
    path = _scenario(tmp_path, "rerun")
    out = tmp_path / "out"
    assert main(["batch", str(path), "--out", str(out), "--no-progress"]) == 0
    assert (out / "rerun" / "trajectory.csv").is_file()
    path.write_text(path.read_text() + '\n[[constraints]]\ntype = "CentroidSpeed"\nmax = 0.01\n')
    assert main(["batch", str(path), "--out", str(out), "--no-progress"]) == 1
    assert sorted(p.name for p in (out / "rerun").iterdir()) == ["plan.json"]
    assert json.loads((out / "rerun" / "plan.json").read_text())["files"] == []
    # formqp plan too.
    assert main(["plan", str(path), "--out", str(out / "rerun")]) == 1
    assert sorted(p.name for p in (out / "rerun").iterdir()) == ["plan.json"]
    capsys.readouterr()


# 11. Solver settings ---------------------------------------------------------------

@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
@pytest.mark.parametrize("settings, message", [
    ({"max_iter": "abc"}, "setting 'max_iter': expected an integer"),
    ({"max_iter": -1}, "setting 'max_iter': expected an integer"),
    ({"max_iter": 2**40}, "setting 'max_iter': expected an integer"),
    ({"verbose": "yes"}, "setting 'verbose': expected true or false"),
    ("abc", "settings: expected a mapping"),
    (5, "settings: expected a mapping"),
    ({"max_iters": 3}, "unknown setting 'max_iters'; did you mean 'max_iter'"),
])
def test_bad_settings_are_solver_errors_before_solving(solver, settings, message, capfd):
    with pytest.raises(formqp.SolverError, match=message) as err:
        formqp.plan(S, G, solver=solver, settings=settings)
    assert str(err.value).count("max_iters") <= 1
    assert capfd.readouterr().out == ""


def test_osqp_complaints_are_the_message_not_stdout(capfd):
    with pytest.raises(formqp.SolverError, match="eps_abs must be nonnegative"):
        formqp.plan(S, G, solver="osqp", settings={"eps_abs": -1.0})
    assert capfd.readouterr().out == ""
    assert formqp.plan(S, G, solver="osqp", settings={"max_iter": 4000}).solution.ok


# 12. One constraint, or something that is none ------------------------------------

def test_a_single_constraint_is_accepted():
    one = formqp.plan(S, G, constraints=formqp.TurnRate(1.0))
    listed = formqp.plan(S, G, constraints=[formqp.TurnRate(1.0)])
    assert one.cost == pytest.approx(listed.cost, rel=1e-12)


@pytest.mark.parametrize("junk", [None, 3, "TurnRate", {"max": 1}, [formqp.TurnRate(1.0), 2]])
def test_junk_constraints_say_what_to_pass(junk):
    with pytest.raises(formqp.FormqpError, match=r"^constraints.*pass a constraint or a list"):
        formqp.plan(S, G, constraints=junk)


# 13. Memory ---------------------------------------------------------------------------

def test_explaining_a_large_non_congruent_goal_is_cheap():
    rng = np.random.default_rng(3)
    start = rng.normal(size=(3000, 2)) * 50.0
    goal = start.copy()
    goal[1234] += 0.5
    with pytest.raises(formqp.FormationError, match=r"agents .*1234|1234 and"):
        formqp.plan(start, goal)
    reordered = start[::-1].copy()
    with pytest.raises(formqp.FormationError, match="reordered"):
        formqp.plan(start, reordered)


def test_obstacle_check_of_many_vertices_is_bounded():
    # 2000 vertices: the separating-axis test must not build (T, q, q) arrays.
    ang = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1) + [5.0, 0.0]
    shapes = np.broadcast_to(np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]), (900, 3, 2))
    _, gap = separation(shapes, circle)
    assert gap == pytest.approx(np.full(900, 3.0), abs=1e-5)


def test_a_plan_too_large_for_the_memory_is_refused_before_allocating():
    with pytest.raises(formqp.FormqpError, match=r"^steps: .*needs about .* GiB of memory"):
        formqp.plan(S, G, steps=10**9)


# 14. Agents too close to tell apart -----------------------------------------------------

def test_agents_1e_160_apart_are_a_point():
    p = formqp.plan([(0.0, 0.0), (0.0, 1e-160)], [(1.0, 0.0), (1.0, 1e-160)])
    assert p.solution.ok and p.cost == pytest.approx(1.0, rel=1e-9)
    with pytest.raises(formqp.FormationError, match="not congruent"):
        formqp.plan([(0.0, 0.0), (0.0, 1e-160)], [(1.0, 0.0), (1.0, 1.0)])


# 15-18. Numbers are numbers -------------------------------------------------------------

@pytest.mark.parametrize("make, field", [
    (lambda: formqp.CentroidSpeed("2.0"), "CentroidSpeed.max"),
    (lambda: formqp.TurnRate(1.0, start="0.1"), "TurnRate.start"),
    (lambda: formqp.Obstacle([(0, 0), (1, 0), (0, 1)], clearance="0.5"), "Obstacle.clearance"),
    (lambda: formqp.CentroidBox(lower=("0", 0)), "CentroidBox.lower"),
    (lambda: formqp.CentroidBox(lower="00"), "CentroidBox.lower"),
    (lambda: formqp.Waypoint(0.5, heading=1j), "Waypoint.heading"),
    (lambda: formqp.Region([("0", "0"), (1, 0), (0, 1)]), "Region.vertices"),
])
def test_strings_and_complex_numbers_are_not_numbers(make, field):
    with pytest.raises(formqp.FormqpError, match=f"^{field}: expected"):
        make()


def test_strings_in_toml_are_not_numbers():
    for extra, field in (('start = "0.1"\nmax = 1.0\n', r"constraints\[0\]"),
                         ('max = "2.0"\n', r"constraints\[0\]")):
        text = PIPE.read_text() + '\n[[constraints]]\ntype = "CentroidSpeed"\n' + extra
        with pytest.raises(formqp.ScenarioError, match=f"{field}.*expected a number"):
            parse_scenario(text)
    text = (PIPE.read_text() + '\n[[constraints]]\ntype = "Obstacle"\nvertices = [[5, 5], '
            '[6, 5], [5, 6]]\nclearance = "0.5"\n')
    with pytest.raises(formqp.ScenarioError, match="clearance: expected a number"):
        parse_scenario(text)


@pytest.mark.parametrize("vertices", [
    [(np.cos(a), np.sin(a)) for a in np.pi / 2 + np.arange(5) * 4 * np.pi / 5],  # pentagram
    [(0, 0), (1, 0), (1, 1), (0, 1)] * 2,                                      # wound twice
])
def test_self_intersecting_polygons_are_refused(vertices):
    with pytest.raises(formqp.FormqpError, match="crosses itself"):
        formqp.Obstacle(vertices)


def test_complex_positions_are_refused():
    with pytest.raises(formqp.FormationError, match=r"^start: .*complex"):
        formqp.plan(np.array(S) + 1j, G)
    with pytest.raises(formqp.FormationError, match=r"^weights: .*complex"):
        formqp.plan(S, G, weights=[1 + 0j, 1])


@pytest.mark.parametrize("cls", [formqp.CentroidSpeed, formqp.TurnRate, formqp.AgentSpeed])
def test_a_limit_without_its_value_says_it_is_required(cls):
    with pytest.raises(formqp.FormqpError, match=f"^{cls.__name__}.max is required$"):
        cls()


# 19. Messages with enough digits ----------------------------------------------------------

def test_changed_distance_has_enough_digits_and_names_the_worst_pair():
    goal = rotate(TRIANGLE, 0.3)
    goal[2] += [2e-5, 0.0]
    with pytest.raises(formqp.FormationError) as err:
        formqp.plan(TRIANGLE, goal)
    text = str(err.value)
    first = text.split("; ")[0]
    a, b = first.split(" are ")[1].split(" apart at the start but ")
    assert a != b.split(" at the goal")[0]
    assert "agents 1 and 2" in first or "agents 0 and 2" in first


# 20. Units --------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [lambda: formqp.HeadingRange(-45.0, 0.0),
                                  lambda: formqp.Waypoint(0.5, heading=90.0)])
def test_heading_of_many_turns_warns_about_radians(make):
    with pytest.warns(formqp.UnitsWarning, match="radians"):
        make()


def test_reasonable_headings_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        formqp.HeadingRange(-math.pi, 2 * math.pi)


def test_scenario_angles_are_degrees_with_the_unit_in_the_key():
    base = PIPE.read_text()
    text = base + ('\n[[constraints]]\ntype = "HeadingRange"\nlower_deg = -10\nupper_deg = 90\n'
                   '\n[[constraints]]\ntype = "TurnRate"\nmax_deg_per_s = 180\n')
    cons = parse_scenario(text).constraints
    assert cons[0].lower == pytest.approx(math.radians(-10))
    assert cons[0].upper == pytest.approx(math.pi / 2)
    assert cons[1].max == pytest.approx(math.pi)
    for key, hint in (("lower = -0.1", "lower_deg"), ("upper = 1", "upper_deg")):
        with pytest.raises(formqp.ScenarioError, match=f"say the unit in the key: {hint}"):
            parse_scenario(base + f'\n[[constraints]]\ntype = "HeadingRange"\n{key}\n')
    posed = ('name = "p"\nduration = 1.0\nshape = [[0, 0], [0, 1]]\n'
             'start_pose = { x = 0, y = 0, heading = 0 }\n'
             'goal_pose = { x = 1, y = 0, heading_deg = 90 }\n')
    with pytest.raises(formqp.ScenarioError, match=r"start_pose.heading: say the unit"):
        parse_scenario(posed)


def test_closed_form_keeps_the_worked_example():
    assert formqp.closed_form(EXAMPLE_START, EXAMPLE_GOAL).cost == pytest.approx(EXAMPLE_COST,
                                                                                   abs=1e-6)
