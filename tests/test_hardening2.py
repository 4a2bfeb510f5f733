"""Second round of careless and unlucky inputs: each reproduces a reported case first."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from solved_problems import rotate

import formqp
import formqp.solvers.piqp_backend as piqp_backend
from formqp.solvers import Status

TRIANGLE = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]])


def _moved(points: np.ndarray, angle: float, shift: tuple[float, float]) -> np.ndarray:
    centre = points.mean(axis=0)
    return rotate(points - centre, angle) + centre + np.asarray(shift)


# 1. Tiny formations plan ---------------------------------------------------------------

@pytest.mark.parametrize("solver", ["auto", *formqp.available_solvers()])
def test_a_formation_of_1e_8_plans_at_its_closed_form_cost(solver):
    start = 1e-8 * TRIANGLE
    goal = _moved(start, 2.0, (3e-8, 0.0))
    p = formqp.plan(start, goal, solver=solver)
    exact = formqp.closed_form(start, goal)
    assert p.solution.status is Status.OPTIMAL
    assert p.cost == pytest.approx(exact.cost, rel=1e-6)
    assert p.goal_error <= p.formation.tolerance


def test_auto_hands_a_qp_its_first_pick_gives_up_on_to_the_next(monkeypatch):
    solve = piqp_backend.solve
    monkeypatch.setattr(piqp_backend, "solve", lambda qp, **s: solve(qp, max_iter=1))
    p = formqp.plan(TRIANGLE, _moved(TRIANGLE, 1.0, (2.0, 0.0)))
    assert p.solution.solver != "piqp"
    assert p.solution.fallback is not None and p.solution.fallback.startswith("piqp: ")
    assert "fallback" in repr(p.solution)
    assert p.cost == pytest.approx(formqp.closed_form(TRIANGLE, p.formation.goal).cost,
                                   rel=1e-7)


# 2. Far from the origin: the cost is the paths' cost, or a clear refusal ----------------

def _path_energy(p: formqp.Plan, per_step: int = 16) -> float:
    t = np.linspace(0.0, p.duration, p.steps * per_step + 1)
    pos = p.at(t)
    dt = np.diff(t)
    v = np.diff(pos, axis=0) / dt[:, None, None]
    return float(0.5 * np.sum(p.formation.weights[None, :, None] * v**2 * dt[:, None, None]))


@pytest.mark.parametrize("x", [0.0, 1e8, 1e10])
def test_far_plans_cost_what_their_paths_cost(x):
    start = TRIANGLE + x
    goal = _moved(TRIANGLE, 2.0, (3.0, 0.0)) + x
    p = formqp.plan(start, goal)
    assert p.cost == pytest.approx(formqp.closed_form(start, goal).cost, rel=1e-9)
    assert _path_energy(p) == pytest.approx(p.cost, rel=1e-5)


@pytest.mark.parametrize("x", [1e12, 1e15])
def test_coordinates_too_coarse_for_the_motion_are_refused(x):
    start = TRIANGLE + x
    goal = _moved(TRIANGLE, 2.0, (3.0, 0.0)) + x
    for run in (formqp.plan, formqp.closed_form):
        with pytest.raises(formqp.FormationError, match=r"start, goal: coordinates of "
                           r"magnitude .* steps of .*relative to a point near"):
            run(start, goal)


def test_3d_coordinates_too_coarse_are_refused():
    start = np.c_[TRIANGLE, np.zeros(3)] + 1e15
    with pytest.raises(formqp.FormationError, match="coordinates of magnitude"):
        formqp.plan(start, start + [3.0, 0.0, 0.0])


# 3. One memory rule for the closed form and plan ------------------------------------------

S = [(0.0, 0.0), (0.0, 1.0)]
G = [(0.5, 0.0), (1.0, 3**0.5 / 2)]


def test_closed_form_and_plan_refuse_by_the_same_rule_on_their_own_needs(monkeypatch):
    import formqp.model.problem as problem

    steps = 10**6
    closed = problem.memory_estimate(steps, 0, 2, solved=False)
    solved = problem.memory_estimate(steps, 0, 2)
    assert closed < solved
    # Room for the closed form but not for a QP: the closed form plans, plan refuses.
    monkeypatch.setattr(problem, "_available_memory", lambda: 0.5 * (closed + solved))
    assert formqp.closed_form(S, G, steps=steps).steps == steps
    with pytest.raises(formqp.FormqpError, match=r"^steps: a plan with 1000000 steps needs"):
        formqp.plan(S, G, steps=steps)
    # Room for neither: both refuse, each naming what it would build.
    monkeypatch.setattr(problem, "_available_memory", lambda: 0.5 * closed)
    with pytest.raises(formqp.FormqpError, match=r"^steps: the closed form with 1000000 "):
        formqp.closed_form(S, G, steps=steps)


def test_the_closed_forms_estimate_bounds_what_it_allocates():
    import tracemalloc

    from formqp.model.problem import memory_estimate

    steps = 10**5
    tracemalloc.start()
    try:
        p = formqp.closed_form(S, G, steps=steps)
        p.summary(), p.violations, p.positions
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= memory_estimate(steps, 0, 2, solved=False)


# 4. A first-order backend at its limit on an infeasible problem ------------------------------

#: A two-agent formation 0.1 m wide, far from the origin, whose turn needs 1 % more than
#: the turn-rate limit: OSQP ran its 50 000 iterations and raised SolverError.
NEAR_INFEASIBLE = (
    np.array([[-18526.69081329529, -106499.5941087133],
              [-18526.76165432154, -106499.51005821339]]),
    np.array([[-18515.000563392467, -106427.1012554641],
              [-18515.100742921066, -106427.05601168459]]),
    0.18753694136533108, 200, 2.3558324161907747)


@pytest.mark.parametrize("solver", formqp.available_solvers())
def test_a_turn_rate_just_too_low_is_infeasible_on_every_backend(solver):
    start, goal, duration, steps, rate = NEAR_INFEASIBLE
    with pytest.raises(formqp.InfeasibleError, match=r"TurnRate\(max=2.355.*\) cannot hold"):
        formqp.plan(start, goal, duration=duration, steps=steps, solver=solver,
                    constraints=[formqp.TurnRate(rate)])


@pytest.mark.parametrize("solver", ["osqp", "piqp"])
def test_a_backend_stopped_at_its_limit_gets_an_infeasibility_certificate(solver):
    from formqp.model.problem import reduced_problem
    from formqp.model.spatial import any_formation
    from formqp.qp.assembly import assemble
    from formqp.solvers import get_solver

    S2 = [(0.0, 0.0), (0.0, 1.0)]
    G2 = [(0.5, 0.0), (1.0, 3**0.5 / 2)]
    qp = assemble(reduced_problem(any_formation(S2, G2), 1.0, 100, 0,
                                  [formqp.TurnRate(0.5)]))
    sol = get_solver(solver)(qp, max_iter=2)
    assert sol.status is Status.PRIMAL_INFEASIBLE
    assert "certified by clarabel" in sol.native_status
    assert "TurnRate(max=0.5)" in sol.infeasible
    # A feasible problem stopped at its limit stays what it is.
    qp = assemble(reduced_problem(any_formation(S2, G2), 1.0, 100, 0,
                                  [formqp.TurnRate(0.6)]))
    assert get_solver(solver)(qp, max_iter=2).status is Status.MAX_ITERATIONS


# 5. Units ----------------------------------------------------------------------------------

POSED = """
name = "posed"
duration = 2.0
steps = 20
shape = [[0.0, 0.0], [1.0, 0.0]]
start_pose = {{ x = 0.0, y = 0.0, heading_deg = 0 }}
goal_pose = {{ x = 3.0, y = 0.0, heading_deg = {goal} }}
"""


@pytest.mark.parametrize("value", [1.5708, 0.5236, 0.7854, 1.0472, 3.1416, 6.2832, -1.5708])
def test_radians_under_a_degree_key_warn(value):
    from formqp.io.scenario import parse_scenario

    with pytest.warns(formqp.UnitsWarning, match=r"<string>: goal_pose.heading_deg = .* looks "
                                                  r"like radians"):
        parse_scenario(POSED.format(goal=value))


@pytest.mark.parametrize("key, value", [("max_deg_per_s", 0.7854), ("upper_deg", 1.5708),
                                        ("lower_deg", -0.5236)])
def test_radians_under_a_constraints_degree_key_warn(key, value):
    from formqp.io.scenario import parse_scenario

    kind = "TurnRate" if key == "max_deg_per_s" else "HeadingRange"
    text = POSED.format(goal=90) + f'\n[[constraints]]\ntype = "{kind}"\n{key} = {value}\n'
    with pytest.warns(formqp.UnitsWarning, match=rf"constraints\[0\].{key} = .* radians"):
        parse_scenario(text)


@pytest.mark.parametrize("goal", [90, 45, 30.5, 1.5, 720, 1.57])
def test_degrees_that_are_degrees_do_not_warn(goal):
    import warnings

    from formqp.io.scenario import parse_scenario

    text = POSED.format(goal=goal) + ('\n[[constraints]]\ntype = "TurnRate"\n'
                                      'max_deg_per_s = 720\n'
                                      '\n[[constraints]]\ntype = "HeadingRange"\n'
                                      'lower_deg = -1000\nupper_deg = 1000\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse_scenario(text)


@pytest.mark.parametrize("make, match", [
    (lambda: formqp.TurnRate(45), r"TurnRate.max = 45 rad/s .*radians per second"),
    (lambda: formqp.HeadingRange(-10, 10), r"HeadingRange.lower = -10 rad is -573°"),
    (lambda: formqp.HeadingRange(0, 4), r"HeadingRange.upper = 4 rad"),
])
def test_degrees_passed_to_the_api_warn(make, match):
    with pytest.warns(formqp.UnitsWarning, match=match):
        make()


@pytest.mark.parametrize("make", [lambda: formqp.TurnRate(2 * np.pi),
                                  lambda: formqp.TurnRate(3.0),
                                  lambda: formqp.HeadingRange(-3, 3),
                                  lambda: formqp.HeadingRange(-np.pi, 3.5)])
def test_radians_passed_to_the_api_do_not_warn(make):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make()


# 6. Names: one case rule, and an unknown solver is not a missing one -----------------------

OBSTACLE = [formqp.Obstacle([(1.4, -0.3), (1.6, -0.3), (1.6, 0.3), (1.4, 0.3)])]


def test_solver_mode_and_dynamics_names_take_any_case():
    start, goal = TRIANGLE, _moved(TRIANGLE, 0.3, (3.0, 0.0))
    lower = formqp.plan(start, goal, steps=20, solver="clarabel", mode="global",
                        dynamics="velocity", constraints=OBSTACLE)
    upper = formqp.plan(start, goal, steps=20, solver="Clarabel", mode="Global",
                        dynamics="VELOCITY", constraints=OBSTACLE)
    assert upper.mode == lower.mode == "global"
    assert upper.cost == pytest.approx(lower.cost, rel=1e-9)
    smooth = formqp.closed_form(start, start + 1.0, dynamics="Acceleration")
    assert smooth.cost == pytest.approx(
        formqp.closed_form(start, start + 1.0, dynamics="acceleration").cost)


def test_scenario_names_take_any_case():
    from formqp.io.scenario import parse_scenario

    s = parse_scenario(POSED.format(goal=90) + 'mode = "Exact"\ndynamics = "Velocity"\n'
                       'solver = "PIQP"\n')
    assert (s.mode, s.dynamics) == ("exact", "velocity")


@pytest.mark.parametrize("name", ["gurobi", "Gurobi", "mosek/x"])
def test_an_unknown_solver_names_the_installed_ones(name):
    installed = ", ".join(formqp.available_solvers())
    with pytest.raises(formqp.SolverError,
                       match=f"^solver: unknown solver '{name}'; installed: {installed}") as info:
        formqp.plan(TRIANGLE, TRIANGLE + 1.0, solver=name)
    assert not isinstance(info.value, formqp.SolverUnavailableError)


def test_the_cli_and_files_say_the_same_of_an_unknown_solver(tmp_path, capsys):
    from formqp.cli import main
    from formqp.io.scenario import parse_scenario

    with pytest.raises(formqp.ScenarioError, match="solver: unknown solver 'gurobi'; installed"):
        parse_scenario(POSED.format(goal=90) + 'solver = "gurobi"\n')
    path = tmp_path / "posed.toml"
    path.write_text(POSED.format(goal=90))
    assert main(["plan", str(path), "--solver", "gurobi", "--out", str(tmp_path / "out")]) == 2
    assert "unknown solver 'gurobi'; installed: " in capsys.readouterr().err


# 7. A large trajectory.csv warns, shows its progress and is counted ---------------------------

PIPE = Path(__file__).resolve().parents[1] / "scenarios" / "paper_example1_pipe.toml"


def test_the_trajectory_size_estimate_is_close():
    from formqp.io.scenario import trajectory_csv, trajectory_csv_size

    for steps in (10, 20_000):
        p = formqp.plan(TRIANGLE, _moved(TRIANGLE, 1.0, (2.0, 0.0)), steps=steps)
        assert trajectory_csv_size(p) == pytest.approx(len(trajectory_csv(p)), rel=0.05)


def test_a_large_trajectory_warns_shows_progress_and_is_counted(tmp_path, capsys, monkeypatch):
    import formqp.io.run as run
    from formqp.cli import main

    # The threshold as the run's files() reads it.
    monkeypatch.setattr(run, "TRAJECTORY_WARN_BYTES", 100_000)
    assert main(["plan", str(PIPE), "--steps", "2000", "--out", str(tmp_path), "--no-plot"]) == 0
    out, err = capsys.readouterr()
    size = (tmp_path / "trajectory.csv").stat().st_size
    assert size > 100_000
    assert "formqp plan: warning: trajectory.csv: about " in err
    assert "trajectory.csv:" in err and "node" in err  # the progress bar
    assert re.search(r"  files +\S+ KiB in [0-9.]+ s; total with the files [0-9.]+ s", out)
    # Python callers get the warning as a warning.
    result = run.run_scenario(PIPE, steps=2000)
    with pytest.warns(formqp.LargeOutputWarning, match="fewer steps give a smaller file"):
        result.files(plot=False)


def test_a_small_trajectory_neither_warns_nor_shows_progress(tmp_path, capsys):
    from formqp.cli import main

    assert main(["plan", str(PIPE), "--out", str(tmp_path), "--no-plot"]) == 0
    out, err = capsys.readouterr()
    assert "warning" not in err and "node/s" not in err
    assert "total with the files" in out


# 8. A scenario file without a name is called after itself -----------------------------------

def test_a_scenario_without_a_name_takes_the_files_stem(tmp_path):
    from formqp.io.scenario import load_scenario, parse_scenario

    text = POSED.format(goal=90).replace('name = "posed"\n', "")
    path = tmp_path / "door-left.v2.toml"
    path.write_text(text)
    assert load_scenario(path).name == "door-left.v2"
    # Text without a file has no stem: the name is required there.
    with pytest.raises(formqp.ScenarioError, match="<string>: name: missing field"):
        parse_scenario(text)
    # A stem that cannot name a folder is said to be the stem.
    odd = tmp_path / "my door.toml"
    odd.write_text(text)
    with pytest.raises(formqp.ScenarioError, match=r"'my door' \(the file's stem"):
        load_scenario(odd)


# 9. The OSQP re-planning session uses OSQP's public API ---------------------------------------

def test_the_osqp_session_reads_no_private_attribute_of_osqp():
    import ast
    import inspect

    import formqp.solvers.osqp_backend as backend

    tree = ast.parse(inspect.getsource(backend))
    private = {node.attr for node in ast.walk(tree)
               if isinstance(node, ast.Attribute) and node.attr.startswith("_")
               and not node.attr.startswith("__")
               and not (isinstance(node.value, ast.Name) and node.value.id == "self")}
    assert private == set()


def test_the_osqp_session_still_plans_what_a_cold_plan_does():
    shape = TRIANGLE
    rp = formqp.Replanner(shape, duration=2.0, steps=30, solver="osqp",
                          constraints=[formqp.TurnRate(0.8), formqp.CentroidSpeed(2.0)])
    start = shape
    for angle in (0.5, 1.0, -0.7):
        goal = _moved(shape, angle, (2.0, 1.0))
        warm = rp.plan(start, goal)
        cold = formqp.plan(start, goal, 2.0, 30, solver="osqp",
                           constraints=[formqp.TurnRate(0.8), formqp.CentroidSpeed(2.0)])
        assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
        start = warm.at(warm.times[3])


# 10. The checks fit the agents' poses once ------------------------------------------------

def _checked_constraints() -> list[formqp.Constraint]:
    """Constraints the straight plan below breaks, windows starting inside intervals."""
    return [formqp.CentroidBox(upper=(1.0, np.inf), start=0.33), formqp.CentroidSpeed(0.5),
            formqp.TurnRate(0.5, start=0.21, end=0.77), formqp.HeadingRange(upper=0.5),
            formqp.Waypoint(time=0.5, centroid=(0.0, 3.0), heading=0.1),
            formqp.AgentSpeed(0.5),
            formqp.Region(vertices=((-1.0, -1.0), (1.5, -1.0), (1.5, 2.0), (-1.0, 2.0))),
            formqp.Obstacle(vertices=((1.6, 0.1), (1.9, 0.1), (1.75, 0.4)), clearance=0.5)]


def _straight(n: int, steps: int = 12) -> formqp.Plan:
    rng = np.random.default_rng(3)
    start = rng.normal(size=(n, 2))
    weights = rng.uniform(0.5, 2.0, size=n)
    p = formqp.closed_form(start, _moved(start, 1.3, (2.5, 1.0)), 1.0, steps, weights=weights)
    return formqp.Plan(formation=p.formation, times=p.times, centroid=p.centroid,
                       heading=p.heading, solution=p.solution,
                       constraints=tuple(_checked_constraints()))


def _old_violations(path: formqp.Plan, samples: int = 8) -> dict[str, float]:
    """The former computation: a rigid fit of every agent at every dense time, and the
    hull placed by a fit of the agents for each geometric constraint."""
    from formqp.recovery import checks

    times, h = path.times, float(path.times[1] - path.times[0])
    frac = (np.arange(samples) + 0.5) / samples
    edges = [t for c in path.constraints if not isinstance(c, formqp.Waypoint)
             for t in c.window(path.duration)]
    dense = np.unique(np.concatenate([times, (times[:-1, None] + h * frac).ravel(),
                                      np.clip(edges, 0.0, path.duration)]))
    centroid, heading = checks._poses(path, dense)
    node_c, node_th = checks._poses(path, times)
    at = checks._Samples(path, dense, centroid, heading, node_c, node_th, h)
    out = {}
    for con in path.constraints:
        if isinstance(con, formqp.Region | formqp.Obstacle):
            out[con.label()] = checks._geometric(con, dense, checks.shape_at(path, dense))
        else:
            out[con.label()] = checks.CHECKS[type(con)][0](con, at)
    return out


@pytest.mark.parametrize("n", [5, 80])
def test_the_violations_are_those_of_the_fit_at_every_sample(n):
    path = _straight(n)
    new, old = path.violations, _old_violations(path)
    assert new.keys() == old.keys()
    assert all(v > 1e-3 for v in old.values()), old  # every constraint is broken
    for key in old:
        assert new[key] == pytest.approx(old[key], rel=1e-9, abs=1e-12), key


def test_the_agents_are_fitted_once_for_the_distance_the_violations_and_the_summary(
        monkeypatch):
    from formqp.recovery import checks
    from formqp.recovery import plan as plan_module

    calls = {"fit": 0, "poses": 0, "nodes": 0}

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(checks, "_fit_centred", counted("fit", checks._fit_centred))
    monkeypatch.setattr(checks, "_poses", counted("poses", checks._poses))
    monkeypatch.setattr(plan_module, "node_fit", counted("nodes", plan_module.node_fit))
    # The agent-speed check differentiates the positions themselves: left out here.
    path = _straight(80, steps=40)
    path = formqp.Plan(formation=path.formation, times=path.times, centroid=path.centroid,
                       heading=path.heading, solution=path.solution,
                       constraints=tuple(c for c in path.constraints
                                         if not isinstance(c, formqp.AgentSpeed)))
    path.summary()
    assert len(path.violations) == len(path.constraints)
    # One fit per block of nodes (one block here), no fit at the samples: the
    # waypoint's own two times are its only other fit.
    blocks = -(-path.times.size // max(1, checks.BLOCK_POINTS // 80))
    assert calls["nodes"] == 1
    assert calls["fit"] == blocks + 1
    assert calls["poses"] == 1


def test_a_broken_plan_is_still_caught_by_the_node_fit():
    good = _straight(80)
    box = formqp.CentroidBox(lower=(-10.0, -10.0), upper=(10.0, 10.0))
    rate = formqp.TurnRate(3.0)

    def with_(centroid, heading):
        return formqp.Plan(formation=good.formation, times=good.times, centroid=centroid,
                           heading=heading, solution=good.solution, constraints=(box, rate))

    assert with_(good.centroid, good.heading).max_violation == 0.0
    centroid = good.centroid.copy()
    centroid[5, 0] = 12.5  # one node outside the box by 2.5
    broken = with_(centroid, good.heading)
    assert broken.violations[box.label()] == pytest.approx(2.5, rel=1e-9)
    heading = good.heading.copy()
    heading[7] += 0.5  # a turn of 0.5 rad more in one interval of 1/12 s, and back
    h = float(good.times[1])
    rates = np.abs(np.diff(heading)) / h
    assert with_(good.centroid, heading).violations[rate.label()] == pytest.approx(
        rates.max() - 3.0, rel=1e-9)
    # Agents off their rigid places are seen by the distance check from the same fit.
    bent = with_(good.centroid, good.heading)
    positions = bent.positions.copy()
    positions[4, 10] += (0.0, 0.3)
    object.__setattr__(bent, "positions", positions)
    assert 0.3 <= bent.distance_error <= 0.6


def test_one_fit_serves_the_checks_of_each_constraint_alone():
    """The planner checks standard constraints one at a time on one plan: the shared fit
    gives what each check's own fit gives."""
    import dataclasses

    from formqp.recovery.checks import constraint_violations

    path = _straight(80)
    for con in path.constraints:
        alone = dataclasses.replace(path, constraints=(con,))
        assert constraint_violations(alone, fit=path.node_fit) == pytest.approx(
            constraint_violations(dataclasses.replace(alone)), rel=1e-12, abs=1e-15)
