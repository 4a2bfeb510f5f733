"""What a first-time user meets: names the API takes, messages the command prints."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from solved_problems import EXAMPLE_COST, EXAMPLE_GOAL, EXAMPLE_START

import formqp
from formqp.bench import methods
from formqp.io import batch
from formqp.io.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "formqp.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_run_scenario_takes_a_path():
    for path in (SCENARIOS / "paper_example1_pipe.toml", "scenarios/paper_example1_pipe.toml"):
        result = formqp.run_scenario(ROOT / path)
        assert result.ok and abs(result.cost - EXAMPLE_COST) < 1e-6
    with pytest.raises(formqp.ScenarioError, match="cannot read"):
        formqp.run_scenario(SCENARIOS / "no_such_file.toml")


@pytest.mark.skipif("cvxpy" not in formqp.available_solvers(), reason="needs cvxpy")
def test_cvxpy_solver_names_with_a_slash():
    cons = [formqp.CentroidSpeed(0.9)]
    direct = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, constraints=cons)
    named = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="cvxpy/CLARABEL", constraints=cons)
    assert named.solution.solver == "cvxpy/CLARABEL"
    assert named.cost == pytest.approx(direct.cost, rel=1e-7)
    # The name's solver is the one used, also against the settings.
    osqp = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="cvxpy/osqp", constraints=cons,
                       settings={"solver": "CLARABEL"})
    assert osqp.solution.solver == "cvxpy/OSQP" and osqp.solution.approximation
    with pytest.raises(formqp.SolverUnavailableError, match="takes no solver after '/'"):
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="osqp/OSQP")
    s = parse_scenario('name = "a"\nduration = 1.0\nsolver = "cvxpy/OSQP"\n'
                       'start = [[0, 0], [0, 1]]\ngoal = [[1, 0], [1, 1]]\n')
    assert formqp.run_scenario(s).plan.solution.solver == "cvxpy/OSQP"


def test_solution_repr_is_short():
    p = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, steps=1000)
    text = repr(p.solution)
    assert len(text) < 300 and "status=optimal" in text and "3003 values" in text
    assert str(p.solution) == text


def test_expect_polygon_applies_to_solvers_without_cones():
    s = formqp.load_scenario(SCENARIOS / "table_speed_zone.toml")
    assert s.expect is not None and s.expect.polygon is not None
    cone = formqp.run_scenario(s)
    polygon = formqp.run_scenario(s, solver="osqp")
    assert cone.approximation is None and polygon.approximation
    assert cone.ok and polygon.ok
    assert polygon.row()["expected_cost"] == s.expect.polygon.cost
    assert polygon.row()["approximation"] and not cone.row()["approximation"]
    # The polygon's cost is not the cone's: without the table OSQP would fail.
    assert abs(polygon.cost - s.expect.cost) > s.expect.tolerance
    report = polygon.report()
    assert "approximation   inscribed 64-gon" in report and "[expect.polygon]" in report


def test_expect_polygon_is_validated():
    base = ('name = "a"\nduration = 1.0\nstart = [[0, 0], [0, 1]]\ngoal = [[1, 0], [1, 1]]\n'
            '[expect]\ncost = 1.0\n')
    with pytest.raises(formqp.ScenarioError, match=r"expect\.polygon\.cost: missing"):
        parse_scenario(base + "[expect.polygon]\ntolerance = 1e-3\n")
    with pytest.raises(formqp.ScenarioError, match=r"expect\.polygon\.cots: unknown key"):
        parse_scenario(base + "[expect.polygon]\ncots = 1.0\n")


def test_report_explains_zero_iterations():
    result = formqp.run_scenario(SCENARIOS / "paper_example1_pipe.toml")
    if result.plan.solution.iterations == 0:
        assert "solved by one linear system" in result.report()
    constrained = formqp.run_scenario(SCENARIOS / "table_speed_zone.toml")
    assert constrained.plan.solution.iterations > 0
    assert "linear system" not in constrained.report()


def test_obstacle_plan_reports_the_total_qp_time(tmp_path):
    room = formqp.Region([[-3, -3], [3, -3], [3, 3], [-3, 3]])
    wall = formqp.Obstacle([[2.0, -1.0], [2.5, -1.0], [2.5, 1.0], [2.0, 1.0]])
    s = parse_scenario('name = "room"\nduration = 2.0\nsteps = 10\n'
                       'start = [[-1, -1], [0, -1]]\ngoal = [[-1, 1], [0, 1]]\n'
                       f"[[constraints]]\ntype = \"Region\"\nvertices = {room.array.tolist()}\n"
                       f"[[constraints]]\ntype = \"Obstacle\"\nvertices = {wall.array.tolist()}\n")
    result = formqp.run_scenario(s)
    scp = result.plan.scp
    assert scp is not None and scp.iterations >= 1
    row = result.row()
    assert row["solve_time"] == scp.qp_time
    last = result.plan.solution
    assert scp.iterations == 1 or row["solve_time"] > last.setup_time + last.solve_time


@pytest.mark.subprocess
def test_plan_on_a_folder_suggests_batch():
    res = cli("plan", "scenarios")
    assert res.returncode == 2
    assert "is a folder" in res.stderr and "formqp batch scenarios" in res.stderr


@pytest.mark.subprocess
def test_help_texts_name_the_choices():
    res = cli("solvers", "--help")
    assert "CasADi/IPOPT" in res.stdout and "dask" in res.stdout
    res = cli("plan", "--help")
    assert all(name in res.stdout for name in formqp.solvers.REGISTRY)
    assert "cvxpy/NAME" in res.stdout


@pytest.mark.subprocess
def test_solvers_lists_the_optional_parts():
    res = cli("solvers")
    assert res.returncode == 0
    lines = {line.split()[0]: line for line in res.stdout.splitlines() if line.strip()
             and not line.startswith(" ")}
    assert {"casadi", "dask"} <= set(lines)
    for name, package in (("casadi", "casadi"), ("dask", "distributed")):
        try:
            import importlib.metadata as md
            md.version(package)
            assert "installed, version" in lines[name]
        except md.PackageNotFoundError:
            assert "pip install" in lines[name]


def test_compare_names_what_it_skips(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi now fails
    monkeypatch.setattr(methods, "available_solvers", lambda: ["clarabel", "osqp"])
    skipped = methods.skipped_parts()
    assert any('formqp[baseline]' in s and "IPOPT" in s for s in skipped)
    assert any('formqp[cvxpy]' in s for s in skipped)


@pytest.mark.subprocess
@pytest.mark.dask
def test_unreachable_scheduler_says_what_it_waits_for(tmp_path):
    pytest.importorskip("distributed")
    began = time.monotonic()
    res = cli("batch", "scenarios/paper_example1_pipe.toml", "--out", str(tmp_path / "out"),
              "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1", "--no-progress")
    assert res.returncode == 2
    assert "waiting up to 1 s" in res.stderr and "within 1 s" in res.stderr
    assert time.monotonic() - began < 60


def test_not_run_scenarios_are_not_failures(tmp_path):
    rows = [batch._failed_row("a", "a.toml", "error", "boom"),
            batch._failed_row("b", "b.toml", batch.NOT_RUN, "interrupted", run="not_run")]
    report = batch.BatchReport(rows=rows, out=tmp_path, elapsed=1.0, interrupted=True)
    report.counts = batch._counts(rows)
    assert report.counts["failed"] == 1 and report.counts["not_run"] == 1
    assert [r["name"] for r in report.failed] == ["a"]
    assert "1 failed, 1 not run" in batch.summary_markdown(report)


def test_serial_ctrl_c_lets_the_running_scenario_finish(monkeypatch):
    # One worker: scenarios run in the formqp process itself. Ctrl-C arrives while
    # the first one runs: it must finish and be reported, the next must not start.
    real = batch.run_job
    started: list[str] = []

    def interrupted_job(scenario, options):
        started.append(scenario.name)
        if len(started) == 1:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)  # the signal is delivered while the scenario still runs
        return real(scenario, options)

    monkeypatch.setattr(batch, "run_job", interrupted_job)
    # As a terminal runs it (a suite started in the background inherits Ctrl-C ignored).
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)
    s = formqp.load_scenario(SCENARIOS / "paper_example1_pipe.toml")
    finished: list[int] = []
    try:
        with pytest.raises(KeyboardInterrupt):
            batch._serial([(0, s), (1, s)], batch.RunOptions(plot=False),
                          lambda i, outcome, error, status: finished.append(i)
                          if outcome is not None and outcome.row["ok"] else None)
        # Ctrl-C behaves as before once the batch is over.
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, outer)
    assert finished == [0] and started == [s.name]


def test_infeasible_error_keeps_the_objects():
    speed = formqp.CentroidSpeed(0.1)
    turn = formqp.TurnRate(5.0)
    with pytest.raises(formqp.InfeasibleError) as info:
        formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, constraints=[speed, turn])
    assert len(info.value.constraints) == 1 and info.value.constraints[0] is speed
    assert info.value.labels == (speed.label(),)


@pytest.mark.subprocess
def test_compare_with_ipopt_alone_has_no_warning(tmp_path):
    pytest.importorskip("casadi")
    res = cli("compare", "--quick", "--solvers", "ipopt", "--out", str(tmp_path), timeout=300)
    assert res.returncode == 0, res.stderr
    assert "Warning" not in res.stderr
