"""``formqp compare``: the report's numbers against values computed here independently."""

from __future__ import annotations

import csv
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import formqp
from formqp.bench import (
    cases,
    cli,
    config,
    global_cases,
    methods,
    obstacle_compare,
    residuals,
    runner,
)
from formqp.bench.baselines.nonconvex import solve_nonconvex
from formqp.model.problem import reduced_problem
from formqp.qp.assembly import POLYGON_SIDES, assemble
from formqp.qp.residuals import primal_residual
from formqp.solvers import auto_choices, get_solver
from formqp.solvers.cvxpy_backend import qp_solvers as cvxpy_qp_solvers

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

# Example 1 of the paper by hand: M = 2, centroid (0, 0.5) -> (0.75, √3/4),
# I = 2 · 0.5² = 0.5, Δθ = −π/6, t_f = 1.
_DC2 = 0.75**2 + (math.sqrt(3.0) / 4.0 - 0.5) ** 2
EXAMPLE1_COST = (2.0 * _DC2 + 0.5 * (math.pi / 6.0) ** 2) / 2.0


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    """One ``formqp compare --quick`` run in a fresh interpreter, as a user runs it."""
    out = tmp_path_factory.mktemp("compare")
    res = subprocess.run([sys.executable, "-m", "formqp.cli", "compare", "--quick", "--out",
                          str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return out, rows


def _f(text: str) -> float:
    return float(text) if text else math.nan


@pytest.mark.subprocess
def test_example1_closed_form_cost(quick):
    assert EXAMPLE1_COST == pytest.approx(0.635526, abs=5e-7)
    _, rows = quick
    for name in ("paper-example-1", "paper_example1_pipe"):
        mine = [r for r in rows if r["scenario"] == name]
        assert mine, name
        for r in mine:
            assert r["reference_source"] == "closed form"
            assert _f(r["reference_cost"]) == pytest.approx(EXAMPLE1_COST, abs=1e-12)
            if r["success"] == "True" and r["solver"] != "ipopt":
                assert _f(r["cost"]) == pytest.approx(EXAMPLE1_COST, abs=1e-6)
        # IPOPT's agents move on chords: its cost is below the arc cost, by O(h²).
        ipopt = [r for r in mine if r["solver"] == "ipopt"]
        assert ipopt and all(r["success"] == "True" for r in ipopt)
        for r in ipopt:
            gap = EXAMPLE1_COST - _f(r["cost"])
            assert 0.0 < gap < (math.pi / 6.0 / 100) ** 2


@pytest.mark.subprocess
def test_every_case_solver_and_tier_has_a_row(quick):
    _, rows = quick
    keys = {(r["scenario"], r["solver"], r["tier"]) for r in rows}
    assert len(keys) == len(rows)  # one repeat with --quick
    cases = {r["scenario"] for r in rows}
    qp_solvers = ["piqp", "clarabel", "osqp"] + [f"cvxpy/{s}" for s in cvxpy_qp_solvers()]
    for case in cases:
        for solver in qp_solvers:
            for tier in ("default", "high"):
                assert (case, solver, tier) in keys, (case, solver, tier)
    # The closed form and IPOPT take every unconstrained case with 2 <= N <= 100.
    for case in ("paper-example-1", "paper_example2_three_agents", "unequal_weights",
                 "rigid-N2", "rigid-N10"):
        assert (case, "closed-form", "default") in keys
        assert (case, "ipopt", "high") in keys
    assert not any(r["solver"] == "ipopt" and int(r["N"]) > 100 for r in rows)


@pytest.mark.subprocess
def test_csv_numbers_read_back_as_floats(quick):
    _, rows = quick
    for r in rows:
        for key in ("rel_cost_error", "primal_residual", "dual_residual", "duality_gap",
                    "cost", "total_time", "max_violation"):
            _f(r[key])  # a numpy repr such as np.float64(...) would raise here


@pytest.mark.subprocess
def test_failures_are_charged_the_time_limit(quick):
    _, rows = quick
    for r in rows:
        if r["success"] == "True":
            assert _f(r["charged_time"]) == _f(r["total_time"]) <= _f(r["time_limit"])
            assert not r["failure"]
        else:
            assert _f(r["charged_time"]) == _f(r["time_limit"])
            assert r["failure"]


def _quick_cases() -> dict[str, cases.Case]:
    """The cases of ``--quick`` by name: the shipped scenarios and the generated ones."""
    by_name = {c.name: c for c in cases.generated_cases(quick=True)}
    lib, _, broken = cases.library_cases([SCENARIOS])
    assert not broken
    by_name.update({c.name: c for c in lib})
    return by_name


def _case_qp(case: cases.Case):
    return assemble(reduced_problem(formqp.make_formation(case.start, case.goal, case.weights),
                                    case.duration, case.steps, case.winding, case.constraints))


@pytest.mark.subprocess
def test_successes_really_are_within_their_tier(quick):
    """Re-solve every successful QP row and judge the answer here: the primal residual
    from the QP, the cost against the reference of the problem the solver solved."""
    _, rows = quick
    by_name = _quick_cases()
    checked = 0
    for name in ("table_speed_zone", "waypoints", "crossing-K100", "drone_grid_25_turn"):
        qp = _case_qp(by_name[name])
        tight = dict(config.REFERENCE_SETTINGS)
        cone_ref = get_solver("clarabel")(qp, **tight).objective
        # The problem without cones (inscribed polygons), posed again for Clarabel.
        poly = _polygon_qp(qp)
        poly_ref = get_solver("clarabel")(poly, **tight).objective
        for r in rows:
            if r["scenario"] != name or r["success"] != "True":
                continue
            method = next(m for m in methods.available_methods() if m.name == r["solver"])
            if method.backend is None:  # the closed form, the full problem
                continue
            sol = get_solver(method.backend)(qp, **method.options(r["tier"]))
            tol = _f(r["residual_tol"])
            assert tol == config.TIER_TOLERANCE[r["tier"]]
            assert primal_residual(qp, sol.x) <= tol
            assert sol.objective == pytest.approx(_f(r["cost"]), rel=1e-7)
            ref = poly_ref if sol.approximation else cone_ref
            # Optimal within tol: the cost is off by no more than about tol (relative).
            assert abs(_f(r["cost"]) - ref) <= 10 * tol * max(1.0, abs(ref)), r
            checked += 1
    assert checked >= 12


@pytest.mark.subprocess
def test_native_piqp_rows_pass_the_success_rules(quick):
    """Native PIQP takes every QP case in both tiers and solves each one: its answers,
    solved again here, meet the tier in formqp's residuals (not PIQP's own), cones as
    the inscribed polygon, with the cost of that polygon problem as Clarabel finds it."""
    _, rows = quick
    mine = [r for r in rows if r["solver"] == "piqp"]
    qp_cases = {r["scenario"] for r in rows if r["solver"] == "clarabel"}
    assert {(r["scenario"], r["tier"]) for r in mine} == {
        (c, t) for c in qp_cases for t in config.TIERS}
    assert all(r["success"] == "True" for r in mine), [r for r in mine if not r["success"]]
    piqp = next(m for m in methods.available_methods() if m.name == "piqp")
    assert piqp.time_limit is None and not piqp.partial
    by_name = _quick_cases()
    cones = 0
    refs: dict[str, float] = {}
    for r in mine:
        qp = _case_qp(by_name[r["scenario"]])
        assert int(r["n_cones"]) == qp.n_cones
        sol = get_solver("piqp")(qp, **piqp.options(r["tier"]))
        if r["status"] == "primal_infeasible":
            assert r["scenario"] == "infeasible_speed_limit" and sol.x is None
            continue
        tol = config.TIER_TOLERANCE[r["tier"]]
        solved = qp
        if qp.n_cones:
            cones += 1
            assert r["approximation"] == f"inscribed {POLYGON_SIDES}-gon per norm cone"
            solved = _polygon_qp(qp)
            assert int(r["n_constraints"]) == solved.A.shape[0]
        else:
            assert not r["approximation"]
        assert primal_residual(solved, sol.x) <= tol
        mine_res = residuals.qp_residuals(qp, sol.x, polygon=True)
        assert max(mine_res) <= tol
        for got, want in zip((r["primal_residual"], r["dual_residual"], r["duality_gap"]),
                             mine_res, strict=True):
            assert _f(got) == pytest.approx(want, rel=1e-3, abs=1e-3 * tol)
        if r["scenario"] not in refs:
            refs[r["scenario"]] = get_solver("clarabel")(
                solved, **config.REFERENCE_SETTINGS).objective
        ref = refs[r["scenario"]]
        assert _f(r["cost"]) == pytest.approx(sol.objective, rel=1e-7)
        assert abs(_f(r["cost"]) - ref) <= 10 * tol * max(1.0, abs(ref)), r
    assert cones >= 8  # the speed zones, the turning grid and the crossing families


@pytest.mark.subprocess
def test_report_says_what_auto_picks_and_marks_polygon_errors(quick):
    out, rows = quick
    md = (out / "report.md").read_text()
    block = md.split("## What `auto` picks\n", 1)[1].split("\n## ", 1)[0]
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")]
             for ln in block.splitlines() if ln.startswith("| ") and "cases" not in ln}
    for kind, chosen in auto_choices().items():
        assert cells[kind][2] == f"`{chosen}`"
        cones = "cones" in kind
        assert cells[kind][1] == str(len({r["scenario"] for r in rows
                                          if (int(r["n_cones"]) > 0) == cones}))
    assert auto_choices() == {"linear rows only": "piqp",
                                             "with norm cones": "clarabel"}
    # PIQP's largest cost error is that of a case with cones: the 64-gon, and said so.
    for title in ("Default settings", "High accuracy (1e-8)"):
        table = _table(md, title)
        assert table["piqp"][8].endswith(f"({POLYGON_SIDES}-gon)")
        assert "(" not in table["clarabel"][8]  # Clarabel solves the cones themselves


def _polygon_qp(qp):
    A, lower, upper, owner = qp.polyhedral()
    empty = type(qp.G)((0, qp.n))
    return type(qp)(P=qp.P, q=qp.q, A=A, l=lower, u=upper, G=empty, g=np.zeros(0), H=empty,
                    eta=np.zeros(0), row_owner=owner, cone_owner=np.zeros(0, int),
                    labels=qp.labels, index=qp.index, problem=qp.problem)


@pytest.mark.subprocess
def test_infeasible_scenario_counts_detection_as_success(quick):
    _, rows = quick
    mine = [r for r in rows if r["scenario"] == "infeasible_speed_limit"]
    assert mine
    for r in mine:
        assert r["success"] == str(r["status"] == "primal_infeasible"), r
    assert any(r["solver"] == "clarabel" and r["success"] == "True" for r in mine)


def _shifted_gm(values: list[float], shift: float) -> float:
    return math.exp(sum(math.log(v + shift) for v in values) / len(values)) - shift


def _table(md: str, title: str) -> dict[str, list[str]]:
    block = md.split(f"### {title}\n", 1)[1].lstrip("\n").split("\n\n", 1)[0]
    lines = [ln for ln in block.splitlines() if ln.startswith("|")][2:]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    return {c[0].rstrip(" †"): c for c in cells}


@pytest.mark.subprocess
def test_report_tables_match_the_csv(quick):
    out, rows = quick
    md = (out / "report.md").read_text()
    for tier, title in (("default", "Default settings"), ("high", "High accuracy (1e-8)")):
        table = _table(md, title)
        for solver in {r["solver"] for r in rows}:
            mine = [r for r in rows if r["solver"] == solver and r["tier"] == tier]
            rate = sum(r["success"] == "True" for r in mine) / len(mine)
            cells = table[solver]
            assert cells[1] == str(len({r["scenario"] for r in mine}))
            assert cells[2] == f"{100 * rate:.0f} %"
            sgm_ms = 1e3 * _shifted_gm([_f(r["charged_time"]) for r in mine], 1e-3)
            assert cells[4] == f"{sgm_ms:.3g}"
    # The best full-coverage solver has ratio 1 in time.
    table = _table(md, "Default settings")
    ratios = [float(c[3]) for s, c in table.items() if s not in ("closed-form", "ipopt")]
    assert min(ratios) == 1.0
    # The closed-form cost of example 1 is printed in the full-problem table.
    line = next(ln for ln in md.splitlines() if ln.startswith("| paper-example-1 |")
                and "0.6355" in ln)
    assert f"{EXAMPLE1_COST:.8g}" in line


@pytest.mark.subprocess
def test_report_files(quick):
    out, _ = quick
    html = (out / "report.html").read_text()
    assert "<img" in html and 'src="figures/' not in html  # self-contained
    assert len(re.findall(r"data:image/png;base64,", html)) == 5
    for header in ("CPU", "Cores", "Python", "clarabel", "Known limitations", "time_limit"):
        assert header in html
    for name in ("performance_profile", "scaling_K", "scaling_N", "full_problem",
                 "global_profile"):
        with Image.open(out / "figures" / f"{name}.png") as im:
            assert im.format == "PNG" and im.size[0] >= 500


def test_optimality_residuals_flag_a_perturbed_point():
    start = np.array([[0.0, 0.0], [0.0, 1.0]])
    goal = np.array([[0.5, 0.0], [1.0, math.sqrt(3.0) / 2.0]])
    qp = assemble(reduced_problem(formqp.make_formation(start, goal), 1.0, 20, 0,
                                  (formqp.CentroidSpeed(0.8),)))
    sol = get_solver("clarabel")(qp)
    p, d, g = residuals.qp_residuals(qp, sol.x, polygon=False)
    assert max(p, d, g) < 1e-7
    # A feasible but suboptimal point: shrink the path towards the straight line.
    z = sol.x.copy()
    z[qp.index.heading[5]] += 1e-3
    p, d, g = residuals.qp_residuals(qp, z, polygon=False)
    assert p < 1e-12 and d > 1e-4


def test_time_limit_failures_never_disappear():
    case = cases.generated_cases(quick=True)[0]
    specs = methods.available_methods()
    rows = list(runner.run_comparison([case], specs, repeats=2, time_limit=1e-9))
    assert {(r["solver"], r["tier"]) for r in rows} == {
        (s.name, t) for s in specs for t in ("default", "high")}
    assert len(rows) == 2 * 2 * len(specs)
    assert not any(r["success"] for r in rows)
    assert all(r["charged_time"] == 1e-9 and r["failure"].startswith(("time limit", "status"))
               for r in rows)


@pytest.mark.subprocess
def test_usage_errors():
    assert cli.main(["--solvers", "nonesuch", "--quick"]) == 2
    res = subprocess.run([sys.executable, "-m", "formqp.cli", "compare", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "--quick" in res.stdout


def test_a_broken_file_is_reported_and_the_rest_still_runs(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration = "soon"\n')
    out = tmp_path / "out"
    code = cli.main([str(bad), str(SCENARIOS / "paper_example1_pipe.toml"), "--quick",
                         "--solvers", "clarabel", "--out", str(out)])
    assert code == 1
    assert "bad.toml" in capsys.readouterr().err
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["solver"] for r in rows} == {"clarabel"}
    assert any(r["scenario"] == "paper_example1_pipe" and r["success"] == "True" for r in rows)
    assert "bad.toml" in (out / "report.md").read_text()


GEOMETRIC_SCENARIOS = ("between_obstacles", "door_opens", "door_pipe", "table_corridor_bend",
                       "warehouse_map")
#: Smooth and 3-D plans among obstacles: the global mode and IPOPT on their full problem.
OTHER_KINDS = ("drone_window_3d", "table_door_smooth")
#: A door that opens mid-way: the local exact mode and IPOPT from the straight line stop
#: without a plan; the global mode (the default) finds it.
GLOBAL_ONLY = ("door_opens",)


def _obstacle_cells(md: str) -> list[list[str]]:
    block = md.split("## Obstacles, regions and corridors\n", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in block.split("### ", 1)[0].splitlines() if ln.startswith("|")][2:]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]


@pytest.mark.subprocess
def test_obstacle_section_against_plans_made_here(quick):
    """Every obstacle scenario planned again here, exact, conservative and global with
    Clarabel and by IPOPT: the rows of obstacles.csv and the report's table must say the
    same."""
    out, _ = quick
    with (out / "obstacles.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted({r["scenario"] for r in rows}) == sorted(GEOMETRIC_SCENARIOS + OTHER_KINDS)
    cells = {(c[0], c[3]): c for c in _obstacle_cells((out / "report.md").read_text())}
    assert len(cells) == len(rows) == 4 * len(GEOMETRIC_SCENARIOS) + 2 * len(OTHER_KINDS)
    for name in OTHER_KINDS:
        s = formqp.load_scenario(SCENARIOS / f"{name}.toml")
        mine = {r["method"]: r for r in rows if r["scenario"] == name}
        assert set(mine) == {"global", "ipopt"}
        g = formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps, solver="clarabel",
                        constraints=s.constraints, dynamics=s.dynamics)
        assert max(g.violations.values()) <= 1e-6  # clear by the dense check, here
        assert mine["global"]["success"] == "True"
        assert _f(mine["global"]["cost"]) == pytest.approx(g.cost, rel=1e-9)
        ref = _f(mine["ipopt"]["cost"])
        assert mine["ipopt"]["success"] == "True" and math.isfinite(ref)
        assert _f(mine["global"]["cost_ratio_ipopt"]) == pytest.approx(g.cost / ref, rel=1e-9)
        # Within 5 % of IPOPT (the polished smooth plan at its cost, the smooth route
        # plan alone 2.8 % above; the 3-D plan within 0.1 %).
        assert g.cost <= ref * 1.05
        assert cells[(name, "global / clarabel")][7] == f"{g.cost:.6f}"
    feasible_conservative = 0
    for name in GEOMETRIC_SCENARIOS:
        s = formqp.load_scenario(SCENARIOS / f"{name}.toml")
        # --quick: the scenario's own K, the exact mode on Clarabel only.
        mine = {(r["method"], r["solver"]): r for r in rows if r["scenario"] == name}
        assert set(mine) == {("exact", "clarabel"), ("conservative", "clarabel"),
                             ("global", "clarabel"), ("ipopt", "ipopt")}
        exact, cons, glob, ipopt = (mine[k] for k in (
            ("exact", "clarabel"), ("conservative", "clarabel"), ("global", "clarabel"),
            ("ipopt", "ipopt")))
        assert all(int(r["K"]) == s.steps for r in mine.values())
        kw = dict(duration=s.duration, steps=s.steps, constraints=s.constraints, body=s.body)
        g = formqp.plan(s.start, s.goal, solver="clarabel", **kw)  # the default mode
        assert glob["success"] == "True" and _f(glob["cost"]) == pytest.approx(g.cost, rel=1e-9)
        assert cells[(name, "global / clarabel")][7] == f"{g.cost:.6f}"
        if name in GLOBAL_ONLY:
            assert exact["status"] != "converged" or _f(exact["cost"]) >= g.cost * (1 - 1e-6)
            continue
        # The rows name their backend (auto would pick one per convex step).
        p = formqp.plan(s.start, s.goal, mode="exact", solver="clarabel", **kw)
        assert exact["success"] == "True" and exact["status"] == "converged"
        assert _f(exact["cost"]) == pytest.approx(p.cost, rel=1e-9)
        assert int(exact["iterations"]) == p.scp.iterations
        try:
            q = formqp.plan(s.start, s.goal, mode="conservative", solver="clarabel", **kw)
        except formqp.InfeasibleError:
            q = None
        row = cells[(name, "exact / clarabel")]
        if q is None:
            assert cons["status"] == "infeasible" and not cons["cost"]
            assert row[10] == "infeasible"
        else:
            feasible_conservative += 1
            assert _f(cons["cost"]) == pytest.approx(q.cost, rel=1e-9)
            # The disc round the formation is a restriction of the exact problem.
            assert q.cost >= p.cost
            saving = 1.0 - p.cost / q.cost
            assert _f(exact["saving_vs_conservative"]) == pytest.approx(saving, rel=1e-6)
            assert row[10] == f"{100 * saving:.2f} %"
        r = solve_nonconvex(s.start, s.goal, switch_nodes=p.scp.switch_nodes or None, **kw)
        assert ipopt["status"] == r.status and ipopt["success"] == str(r.success)
        assert r.success and _f(ipopt["cost"]) == pytest.approx(r.cost, rel=1e-8)
        assert _f(exact["cost_ratio_ipopt"]) == pytest.approx(p.cost / r.cost, rel=1e-8)
        assert _f(glob["cost_ratio_ipopt"]) == pytest.approx(g.cost / r.cost, rel=1e-8)
        assert row[7] == f"{p.cost:.6f}" and row[9] == f"{p.cost / r.cost:.6f}"
        assert cells[(name, "ipopt")][4] == r.status
    assert feasible_conservative == 1  # the corridor bend; the others need the exact mode
    md = (out / "report.md").read_text()
    assert not any(f"Left out: `{name}`" in md for name in GEOMETRIC_SCENARIOS)


def _global_block(md: str) -> str:
    block = md.split("## Obstacles, regions and corridors\n", 1)[1].split("\n## ", 1)[0]
    return block.split("### Global benchmark\n", 1)[1]


def _tables(block: str) -> list[list[list[str]]]:
    """The Markdown tables of a block, their header and rule lines left out."""
    out: list[list[list[str]]] = []
    run: list[str] = []
    for ln in [*block.splitlines(), ""]:
        if ln.startswith("|"):
            run.append(ln)
        elif run:
            out.append([[c.strip() for c in r.strip("|").split("|")] for r in run[2:]])
            run = []
    return out


@pytest.mark.subprocess
def test_global_section_comes_from_the_rows(quick):
    """The global benchmark's rows: best known and ratios recomputed here from the
    costs, the report's tables recounted from the rows, one plan made again here."""
    out, _ = quick
    with (out / "global.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    names, steps, _ = obstacle_compare.GLOBAL_QUICK
    methods = ["global", "exact", "conservative", "ipopt", "ipopt_best"]
    assert [r["case"] for r in rows] == [n for n in names for _ in methods]
    assert all(int(r["K"]) == steps for r in rows)
    for name in names:
        mine = {r["method"]: r for r in rows if r["case"] == name}
        assert list(mine) == methods
        costs = [_f(r["cost"]) for r in mine.values() if r["status"] == "ok"]
        best = min(costs, default=math.nan)
        for r in mine.values():
            assert _f(r["best_known"]) == pytest.approx(best, rel=1e-12, nan_ok=True)
            if r["status"] == "ok":
                ratio = _f(r["cost"]) / best
                assert _f(r["cost_vs_best"]) == pytest.approx(ratio, rel=1e-12)
                assert r["near_best"] == str(ratio <= 1.0 + obstacle_compare.NEAR_BEST)
    # One plan again: the door's global-mode cost is the row's.
    case = next(c for c in global_cases.cases(64, 0) if c.name == names[0])
    p = formqp.plan(case.start, case.goal, case.duration, steps, constraints=case.constraints,
                    mode="global")
    row = next(r for r in rows if r["case"] == names[0] and r["method"] == "global")
    assert _f(row["cost"]) == pytest.approx(p.cost, rel=1e-7)
    # The infeasible door: the global mode says there is no route.
    bad = next(r for r in rows if r["feasible"] == "False" and r["method"] == "global")
    assert bad["status"] == "infeasible" and bad["no_route"] == "True"

    block = _global_block((out / "report.md").read_text())
    summary, per_case = _tables(block)
    feasible = {r["case"] for r in rows if r["feasible"] == "True"}
    assert [c[0] for c in summary] == methods
    for cells in summary:
        mine = [r for r in rows if r["method"] == cells[0]]
        ok = sum(r["success"] == "True" for r in mine if r["case"] in feasible)
        right = sum(r["success"] == "True" for r in mine if r["case"] not in feasible)
        near = sum(r["near_best"] == "True" for r in mine)
        assert cells[1] == f"{ok}/{len(feasible)}"
        assert cells[2] == f"{right}/{len(names) - len(feasible)}"
        assert cells[3] == f"{near}/{len(feasible)}"
        wall = float(np.median([_f(r["wall_time"]) for r in mine]))
        assert cells[6] == f"{wall:.3g}"
    assert [c[0] for c in per_case] == list(names)
    for cells in per_case:
        for m, cell in zip(methods, cells[3:], strict=True):
            r = next(r for r in rows if r["case"] == cells[0] and r["method"] == m)
            what = (f"{_f(r['cost_vs_best']):.6f}" if r["feasible"] == "True"
                    and r["success"] == "True" else r["status"])
            assert cell == f"{what} ({_f(r['wall_time']):.3g} s)"
    assert "![Global benchmark" in block and "figures/global_profile.png" in block


def test_obstacle_timeouts_are_rows_charged_the_limit():
    s = formqp.load_scenario(SCENARIOS / "between_obstacles.toml")
    rows = list(obstacle_compare.run_obstacles([s], ["clarabel", "osqp"], ipopt=True,
                                               quick=False, time_limit=1e-6))
    assert [(r["method"], r["solver"]) for r in rows] == [
        ("exact", "clarabel"), ("exact", "osqp"), ("conservative", "clarabel"),
        ("global", "clarabel"), ("ipopt", "ipopt")]
    for r in rows:
        assert r["K"] == obstacle_compare.FULL_STEPS
        assert not r["success"] and r["failure"] == "time limit", r
        assert r["charged_time"] == 1e-6 and math.isnan(r["cost_ratio_ipopt"])


def test_without_the_shipped_scenarios_the_run_says_so(tmp_path, monkeypatch, capsys):
    from formqp.io.discovery import shipped_scenarios

    assert shipped_scenarios() == SCENARIOS  # run from the source tree
    monkeypatch.setattr(cli, "shipped_scenarios", lambda: None)
    code = cli.main(["--quick", "--solvers", "closed-form", "--out", str(tmp_path)])
    assert code == 0
    err = capsys.readouterr().err
    # At the start and again after the progress lines.
    assert err.count("formqp compare: warning: the shipped scenarios were not found") == 2
    md = (tmp_path / "report.md").read_text()
    assert "**Warning:** the shipped scenarios were not found" in md
    assert "| Scenario files | none |" in md
    with (tmp_path / "results.csv").open() as fh:
        assert {r["family"] for r in csv.DictReader(fh)} <= {"reference", "full-problem"}


def test_folders_are_searched_as_batch_searches_them(tmp_path):
    """A scenario in a subfolder is found, and a file given twice is read once."""
    sub = tmp_path / "more" / "deeper"
    sub.mkdir(parents=True)
    shutil.copy(SCENARIOS / "paper_example1_pipe.toml", sub)
    lib, _, broken = cases.library_cases([tmp_path, sub / "paper_example1_pipe.toml"])
    assert [c.name for c in lib] == ["paper_example1_pipe"] and not broken
    assert cli.main([str(tmp_path / "nowhere"), "--quick"]) == 2


def _closed_form_by_hand(start: np.ndarray, goal: np.ndarray, T: float) -> float:
    """(M|Δc|² + tr(ΔA D ΔAᵀ))/(2T) with unit masses, A fitted by least squares here."""
    c0, c1 = start.mean(axis=0), goal.mean(axis=0)
    d, moved = start - c0, goal - c1
    A = np.linalg.lstsq(d, moved, rcond=None)[0].T
    dA = A - np.eye(2)
    D = d.T @ d
    return (len(start) * float((c1 - c0) @ (c1 - c0)) + float(np.trace(dA @ D @ dA.T))) / (2 * T)


@pytest.mark.subprocess
def test_nonrigid_section_against_hand_closed_forms_and_ipopt(quick):
    """The section on formations that scale and shear: closed forms recomputed here, the
    window's similarity plan within 0.1 % of IPOPT's best start and at least 0.4 of its
    start distances, rigid refused, and the report's table as many rows as the CSV."""
    out, _ = quick
    with (out / "nonrigid.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    closed = [r for r in rows if r["reference_kind"] == "closed form"]
    assert {r["case"] for r in closed} == {"similarity_turn_grow", "affine_stretch_shear"}
    assert {r["method"] for r in closed} >= {"piqp", "clarabel", "osqp"}
    tri = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 1.5]])
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    by_hand = {
        "similarity_turn_grow": _closed_form_by_hand(
            tri, tri @ np.array([[0.0, -1.5], [1.5, 0.0]]).T + [5.0, 2.0], 2.0),
        "affine_stretch_shear": _closed_form_by_hand(
            square, square @ np.array([[1.4, 0.3], [0.0, 0.9]]).T + [3.0, -4.0], 2.0)}
    for r in closed:
        assert r["status"] == "optimal"
        assert _f(r["reference"]) == pytest.approx(by_hand[r["case"]], rel=1e-12)
        assert _f(r["cost"]) == pytest.approx(by_hand[r["case"]], rel=1e-9)
    window = {r["transform"] + " " + r["method"]: r for r in rows if r["case"] == "window"}
    assert window["rigid formqp (clarabel)"]["status"] == "InfeasibleError"
    ours = window["similarity formqp (clarabel)"]
    ipopt = [_f(r["cost"]) for k, r in window.items() if "ipopt" in k]
    assert ipopt and all(math.isfinite(c) for c in ipopt)
    assert _f(ours["reference"]) == pytest.approx(min(ipopt), rel=1e-12)
    assert _f(ours["cost"]) <= min(ipopt) * 1.001
    assert _f(ours["min_distance_ratio"]) >= 0.4 - 1e-9
    report = (out / "report.md").read_text()
    block = report.split("## Formations that scale and shear", 1)[1].split("\n## ", 1)[0]
    table = [line for line in block.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + len(rows)  # header and one line per row


def test_terrain_section_against_the_formula_by_hand_and_ipopt(quick):
    """The section on terrain: the perpendicular crossing's formula recomputed here
    (M = 2, 1 m of ground ×1 then 1 m of ×4 in 1 s: J = M (1 + √4)² / 2), formqp at or
    above it and within 0.1 %; the door's plan no dearer than IPOPT started from it by
    more than 5 %; the report's table as many rows as the CSV."""
    out, _ = quick
    with (out / "terrain.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    by = {(r["case"], r["method"]): r for r in rows}
    formula = 2.0 * (1.0 * 1.0 + math.sqrt(4.0) * 1.0) ** 2 / 2.0
    crossing = by[("perpendicular 1 | 4", "formqp")]
    assert crossing["status"] == "optimal" and crossing["reference_kind"] == "formula"
    assert _f(crossing["reference"]) == pytest.approx(formula, rel=1e-12)
    assert formula * (1 - 1e-9) <= _f(crossing["cost"]) <= formula * 1.001
    door = by[("door, grass | mud ×4", "formqp")]
    ipopt = [_f(r["cost"]) for r in rows if r["case"] == door["case"] and "ipopt" in r["method"]]
    assert door["status"] == "optimal" and ipopt and all(math.isfinite(c) for c in ipopt)
    assert _f(door["reference"]) == pytest.approx(min(ipopt), rel=1e-12)
    assert _f(door["cost"]) <= min(ipopt) * 1.05
    report = (out / "report.md").read_text()
    block = report.split("## Heterogeneous terrain", 1)[1].split("\n## ", 1)[0]
    table = [line for line in block.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + len(rows)  # header and one line per row
