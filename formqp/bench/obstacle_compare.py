"""Obstacles, regions and corridors in the comparison report.

A scenario with :class:`~formqp.Region`, :class:`~formqp.Corridor` or
:class:`~formqp.Obstacle` constraints is not one QP: formqp solves it by sequential
convex programming (:mod:`formqp.obstacles`). Each such scenario is planned here in the
exact mode on every QP backend that runs it, in the conservative mode, in the global
mode (the default: cells, routes, then the exact polish), and by
CasADi/IPOPT on the same non-convex problem
(:func:`formqp.bench.baselines.nonconvex.solve_nonconvex`).
Every attempt is one row of :data:`OBSTACLE_COLUMNS`, a failure or a timeout
included (charged the time limit); ``formqp compare`` writes them to
``obstacles.csv`` and :mod:`formqp.bench.report` to the section "Obstacles, regions and
corridors". ``scripts/bench_obstacles.py`` uses the same functions.

The same section holds the global benchmark (:mod:`formqp.bench.global_cases`, run by
:func:`run_global`): generated doors, passages, clutter and infeasible doors, each
planned by the global, exact and conservative modes and by IPOPT (from the straight
line, and the best of random starts); its rows (:data:`GLOBAL_COLUMNS`, in
``global.csv``) give each method's success, cost against the best known and wall time.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import InfeasibleError, ScenarioError, SolverError
from ..io.discovery import scenario_files
from ..io.schema import Scenario, load_scenario
from ..model.regions import Corridor, Obstacle
from ..obstacles import GEOMETRIC, STEP_SETTINGS
from ..planner import plan
from ..recovery.plan import Plan
from .baselines.nonconvex import NonconvexSolution, solve_nonconvex
from .methods import SETTINGS

__all__ = [
    "EXACT_BACKENDS",
    "FULL_STEPS",
    "GLOBAL_COLUMNS",
    "GLOBAL_FULL",
    "GLOBAL_QUICK",
    "NEAR_BEST",
    "OBSTACLE_COLUMNS",
    "OBSTACLE_TIME_LIMIT",
    "OSQP_EXACT_SETTINGS",
    "QUICK_OBSTACLE_TIME_LIMIT",
    "compare_scenario",
    "obstacle_scenarios",
    "run_global",
    "run_ipopt",
    "run_obstacles",
    "run_plan",
]

#: QP backends that run the exact mode, in report order.
EXACT_BACKENDS = ("clarabel", "piqp", "osqp")
#: OSQP's settings for the convex steps (the exact mode's own default).
OSQP_EXACT_SETTINGS: dict[str, Any] = dict(STEP_SETTINGS["osqp"])
#: K of a full run (at least the scenario's own K); ``--quick`` keeps the scenario's K.
FULL_STEPS = 100
#: Seconds allowed for one whole plan (every convex step) or one IPOPT solve.
OBSTACLE_TIME_LIMIT = 300.0
QUICK_OBSTACLE_TIME_LIMIT = 20.0

OBSTACLE_COLUMNS = (
    "scenario", "N", "K", "method", "solver", "status", "native_status", "success",
    "failure", "time_limit", "wall_time", "qp_time", "charged_time", "iterations",
    "converged", "cost", "max_violation", "cost_ratio_ipopt", "saving_vs_conservative",
)


#: A plan within this relative cost of the best known counts as solved in the profile.
NEAR_BEST = 1e-3
#: The global benchmark's full run: cases, K, IPOPT's random starts.
GLOBAL_FULL = (64, 50, 20)
#: The quick run: a door, a box on the straight line, an infeasible door (names among
#: the 64 cases), at a small K with two random starts.
GLOBAL_QUICK = (("door_pipe_0", "box_on_line_1", "door_table_infeasible_0"), 12, 2)

GLOBAL_COLUMNS = (
    "case", "feasible", "K", "method", "status", "success", "no_route", "cost",
    "best_known", "cost_vs_best", "near_best", "wall_time",
)


def obstacle_scenarios(paths: Sequence[Path]) -> list[Scenario]:
    """The scenarios of rigid formations among the files under ``paths`` with a Region,
    Corridor or Obstacle constraint; files that cannot be read are skipped (``formqp
    compare`` reports them with the QP cases), and formations that scale or shear have
    their own section.

    Raises
    ------
    ScenarioPathError
        A path does not exist, or there is no scenario file under them.
    """
    found = []
    for path in scenario_files(paths):
        try:
            s = load_scenario(path)
        except ScenarioError:
            continue
        if s.transform == "rigid" and any(isinstance(c, GEOMETRIC) for c in s.constraints):
            found.append(s)
    return found


def run_plan(s: Scenario, steps: int, solver: str, mode: str,
             settings: Mapping[str, Any] | None = None) -> tuple[Plan | None, float, str, str]:
    """Plan ``s`` at K = ``steps``.

    Returns
    -------
    plan : Plan or None
        None when planning raised.
    wall : float
        Seconds of the whole call.
    status : str
        ``"converged"``, ``"infeasible"``, ``"failed"`` (a solver or convergence
        error) or ``"error"`` (anything else).
    message : str
        The exception's message, empty on success.
    """
    began = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            p = plan(s.start, s.goal, duration=s.duration, steps=steps, solver=solver,
                     constraints=s.constraints, weights=s.weights, winding=s.winding,
                     body=s.body, mode=mode, settings=dict(settings or {}),
                     dynamics=s.dynamics, start_velocity=s.start_velocity,
                     goal_velocity=s.goal_velocity)
    except InfeasibleError as exc:
        return None, time.perf_counter() - began, "infeasible", str(exc)
    except Exception as exc:  # a failed plan is a result of the comparison, never a crash
        status = "failed" if isinstance(exc, SolverError) else "error"
        return None, time.perf_counter() - began, status, f"{type(exc).__name__}: {exc}"
    return p, time.perf_counter() - began, "converged", ""


def run_ipopt(s: Scenario, steps: int, switch_nodes: Sequence[Sequence[int]] | None,
              time_limit: float | None = None) -> tuple[NonconvexSolution, float]:
    """IPOPT on the non-convex problem of ``s`` at K = ``steps`` and its wall time;
    ``switch_nodes`` (from an exact plan) are needed when there is a corridor."""
    began = time.perf_counter()
    options = {} if time_limit is None else {"max_wall_time": time_limit}
    r = solve_nonconvex(s.start, s.goal, duration=s.duration, steps=steps,
                        constraints=s.constraints, body=s.body, weights=s.weights,
                        winding=s.winding, switch_nodes=switch_nodes or None,
                        ipopt_options=options)
    return r, time.perf_counter() - began


def _row(s: Scenario, steps: int, method: str, solver: str, time_limit: float
         ) -> dict[str, Any]:
    return {"scenario": s.name, "N": s.n_agents, "K": steps, "method": method,
            "solver": solver, "status": "", "native_status": "", "success": False,
            "failure": "", "time_limit": time_limit, "wall_time": math.nan,
            "qp_time": math.nan, "charged_time": time_limit, "iterations": 0,
            "converged": False, "cost": math.nan, "max_violation": math.nan,
            "cost_ratio_ipopt": math.nan, "saving_vs_conservative": math.nan}


def _judge(row: dict[str, Any], ok: bool) -> None:
    """Success, failure and charged time, as :func:`formqp.bench.rows.judge` does."""
    if row["wall_time"] > row["time_limit"]:
        row["failure"] = "time limit"
    elif not ok:
        row["failure"] = f"status {row['status']}"
    row["success"] = not row["failure"]
    row["charged_time"] = row["wall_time"] if row["success"] else row["time_limit"]


def _formqp_row(s: Scenario, steps: int, method: str, solver: str, time_limit: float,
                settings: Mapping[str, Any]) -> tuple[dict[str, Any], Plan | None]:
    row = _row(s, steps, method, solver, time_limit)
    # The native limit, where the backend has one (PIQP has none), bounds each convex
    # step; the whole plan is judged on its wall time.
    native = SETTINGS.get(solver, {}).get("time_limit")
    limit = {native: time_limit} if native else {}
    p, wall, status, message = run_plan(s, steps, solver, method, {**settings, **limit})
    row.update(status=status, native_status=message[:200], wall_time=wall)
    if p is not None and p.scp is not None:
        info = p.scp
        row.update(qp_time=info.qp_time, iterations=info.iterations,
                   converged=info.converged, cost=p.cost, max_violation=info.max_violation)
        if not info.converged:
            row["status"] = "not converged"
    elif p is not None and p.route is not None:
        # A route plan that no polish replaced (smooth or 3-D plans): its QPs are the
        # steps, there is nothing to converge, and the dense check is the plan's own.
        row.update(iterations=p.route.route_qps + p.route.polish_qps, converged=True,
                   cost=p.cost, max_violation=max(p.violations.values(), default=0.0))
    # The conservative disc that does not fit is a correct answer, not a failure.
    ok = row["status"] == "converged" or (method == "conservative" and status == "infeasible")
    _judge(row, ok)
    return row, p


def compare_scenario(s: Scenario, steps: int, backends: Sequence[str], ipopt: bool,
                     time_limit: float) -> list[dict[str, Any]]:
    """The rows of one scenario, with the exact rows' cost ratio to IPOPT and saving
    ``1 − exact / conservative``.

    Parameters
    ----------
    s : Scenario
    steps : int
        K of every run.
    backends : sequence of str
        QP backends of the exact mode; the conservative mode runs on the first.
    ipopt : bool
        Whether to solve the non-convex problem by IPOPT too (with a corridor, from
        the switch nodes of the first successful exact plan).
    time_limit : float
        Seconds per plan or IPOPT solve; a run over it is a failure charged the limit.

    Returns
    -------
    list of dict
        Rows of :data:`OBSTACLE_COLUMNS`: exact per backend, conservative and global on
        the first backend, IPOPT.
    """
    if kind_of(s) != "planar":
        return _other_kind_rows(s, steps, backends[0], ipopt, time_limit)
    rows: list[dict[str, Any]] = []
    switch_nodes = None
    for name in backends:
        settings = STEP_SETTINGS.get(name, {})  # the exact mode's own, said in the report
        row, p = _formqp_row(s, steps, "exact", name, time_limit, settings)
        rows.append(row)
        if switch_nodes is None and p is not None and p.scp is not None and row["success"]:
            switch_nodes = p.scp.switch_nodes
    conservative, _ = _formqp_row(s, steps, "conservative", backends[0], time_limit, {})
    rows.append(conservative)
    rows.append(_formqp_row(s, steps, "global", backends[0], time_limit, {})[0])
    if ipopt:
        rows.append(_ipopt_row(s, steps, switch_nodes, time_limit))
    reference = rows[-1] if ipopt and rows[-1]["success"] else None
    for row in rows:
        if row["method"] not in ("exact", "global") or not row["success"]:
            continue
        if reference is not None:
            row["cost_ratio_ipopt"] = row["cost"] / reference["cost"]
        if conservative["success"] and math.isfinite(conservative["cost"]):
            row["saving_vs_conservative"] = 1.0 - row["cost"] / conservative["cost"]
    return rows


def kind_of(s: Scenario) -> str:
    """``"3-D"``, ``"smooth"`` or ``"planar"`` (velocity): which plans the scenario makes."""
    if s.start.shape[1] == 3:
        return "3-D"
    return "smooth" if s.dynamics == "acceleration" else "planar"


def _other_kind_rows(s: Scenario, steps: int, solver: str, ipopt: bool, time_limit: float
                     ) -> list[dict[str, Any]]:
    """A smooth or 3-D scenario: the global mode (the only one such plans take among
    obstacles) and IPOPT on the full problem of that kind from formqp's plan (IPOPT is
    local: that start picks the same way round)."""
    row, p = _formqp_row(s, steps, "global", solver, time_limit, {})
    rows = [row]
    if not ipopt:
        return rows
    ref = _row(s, steps, "ipopt", "ipopt", time_limit)
    began = time.perf_counter()
    try:
        r = _full_ipopt(s, steps, None if p is None else p.positions, time_limit)
    except Exception as exc:  # a crash of the baseline is a failed row
        ref.update(status="error", native_status=f"{type(exc).__name__}: {exc}"[:200],
                   wall_time=time.perf_counter() - began)
        _judge(ref, ok=False)
        return rows + [ref]
    ref.update(status=r.status, native_status=r.status, wall_time=time.perf_counter() - began,
               iterations=r.iterations, converged=r.success,
               cost=r.cost if r.success else math.nan)
    _judge(ref, ok=r.success)
    if row["success"] and ref["success"]:
        row["cost_ratio_ipopt"] = row["cost"] / ref["cost"]
    return rows + [ref]


def _full_ipopt(s: Scenario, steps: int, initial: Any, time_limit: float) -> Any:
    """IPOPT on the full problem of a smooth or 3-D scenario, the same obstacles."""
    options = {"max_wall_time": time_limit}
    if s.start.shape[1] == 3:
        from .baselines.full_spatial import solve_full_spatial

        obstacles = tuple(c for c in s.constraints if isinstance(c, Obstacle))
        return solve_full_spatial(s.start, s.goal, s.duration, steps, weights=s.weights,
                                  ipopt_options=options, obstacles=obstacles,
                                  initial=initial, level=True)
    from .baselines.full_acceleration import solve_full_acceleration

    return solve_full_acceleration(s.start, s.goal, s.duration, steps, weights=s.weights,
                                   ipopt_options=options, constraints=s.constraints,
                                   initial=initial)


def _ipopt_row(s: Scenario, steps: int, switch_nodes: Sequence[Sequence[int]] | None,
               time_limit: float) -> dict[str, Any]:
    row = _row(s, steps, "ipopt", "ipopt", time_limit)
    if switch_nodes is None and any(isinstance(c, Corridor) for c in s.constraints):
        row.update(status="not run", native_status="a corridor needs the switch nodes "
                                                    "of a successful exact plan")
        row["wall_time"] = 0.0
        _judge(row, ok=False)
        return row
    try:
        r, wall = run_ipopt(s, steps, switch_nodes, time_limit)
    except Exception as exc:  # a crash of the baseline is a failed row
        row.update(status="error", native_status=f"{type(exc).__name__}: {exc}"[:200],
                   wall_time=0.0)
        _judge(row, ok=False)
        return row
    row.update(status=r.status, native_status=r.status, wall_time=wall,
               qp_time=r.solve_time, iterations=r.iterations, converged=r.success,
               cost=r.cost)
    _judge(row, ok=r.success)
    return row


def run_obstacles(scenarios: Sequence[Scenario], backends: Sequence[str], ipopt: bool,
                  quick: bool, time_limit: float | None = None,
                  progress: Callable[[str], None] | None = None) -> Iterator[dict[str, Any]]:
    """Yield the rows of every scenario (see :data:`OBSTACLE_COLUMNS`).

    Parameters
    ----------
    scenarios : sequence of Scenario
    backends : sequence of str
        QP backends of the exact mode (see :func:`compare_scenario`); none: no rows.
    ipopt : bool
        Whether IPOPT takes part.
    quick : bool
        Each scenario at its own K on the first backend only, with
        :data:`QUICK_OBSTACLE_TIME_LIMIT`; else at K = max(own K, :data:`FULL_STEPS`)
        on every backend, with :data:`OBSTACLE_TIME_LIMIT`.
    time_limit : float, optional
        Seconds per plan, in place of those defaults.
    progress : callable, optional
        Called with a line per scenario.
    """
    if not backends:
        return
    limit = time_limit or (QUICK_OBSTACLE_TIME_LIMIT if quick else OBSTACLE_TIME_LIMIT)
    chosen = list(backends[:1]) if quick else list(backends)
    # One small plan first, and CasADi imported, so that imports and first-call
    # set-up are not charged to the first scenario.
    if scenarios:
        run_plan(scenarios[0], 4, chosen[0], "conservative")
    if ipopt:
        import casadi  # noqa: F401
    for i, s in enumerate(scenarios):
        steps = s.steps if quick else max(s.steps, FULL_STEPS)
        if progress:
            progress(f"[obstacles {i + 1}/{len(scenarios)}] {s.name} (N={s.n_agents}, "
                     f"K={steps})")
        yield from compare_scenario(s, steps, chosen, ipopt, limit)


def _global_rows(case: Any, steps: int, methods: Sequence[str]) -> list[dict[str, Any]]:
    """One row per method of a case run by :func:`formqp.bench.global_cases.run`."""
    ok = {m: case.results[m]["status"] == "ok" for m in methods}
    best = min((case.results[m]["cost"] for m in methods if ok[m]), default=math.nan)
    rows = []
    for m in methods:
        r = case.results[m]
        cost = r["cost"] if ok[m] else math.nan
        # On an infeasible case the right answer is to say so (IPOPT only fails).
        right = ok[m] if case.feasible else (r["status"] == "infeasible"
                                              or (m.startswith("ipopt") and not ok[m]))
        ratio = cost / best if ok[m] else math.nan
        rows.append({"case": case.name, "feasible": case.feasible, "K": steps, "method": m,
                     "status": r["status"], "success": bool(right),
                     "no_route": bool(r.get("no_route", False)), "cost": cost,
                     "best_known": best, "cost_vs_best": ratio,
                     "near_best": bool(ok[m] and ratio <= 1.0 + NEAR_BEST),
                     "wall_time": r["time"]})
    return rows


def run_global(quick: bool, ipopt: bool, progress: Callable[[str], None] | None = None,
               seed: int = 0) -> Iterator[dict[str, Any]]:
    """Yield the global benchmark's rows (see :data:`GLOBAL_COLUMNS`).

    Parameters
    ----------
    quick : bool
        :data:`GLOBAL_QUICK` (three of the cases, small K, two random IPOPT
        starts), else :data:`GLOBAL_FULL`.
    ipopt : bool
        Whether IPOPT takes part (from the straight line and the best of random
        starts); without it the best known is formqp's own best.
    progress : callable, optional
        Called with a line per case.
    seed : int
        Seed of the generated cases and of IPOPT's random starts.
    """
    from .global_cases import METHODS, cases, run, run_formqp

    methods = tuple(m for m in METHODS if ipopt or not m.startswith("ipopt"))
    n, steps, starts = GLOBAL_FULL
    chosen = cases(n, seed)
    if quick:
        names, steps, starts = GLOBAL_QUICK
        chosen = [c for c in chosen if c.name in names]
    run_formqp(chosen[0], 4, "global")  # first-call set-up, untimed
    for i, case in enumerate(chosen):
        if progress:
            progress(f"[global {i + 1}/{len(chosen)}] {case.name} (K={steps})")
        run(case, steps, starts, seed + i, methods)
        yield from _global_rows(case, steps, methods)
