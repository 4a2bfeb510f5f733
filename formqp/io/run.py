"""Running a scenario: plan it, check its ``[expect]`` table and return a
:class:`ScenarioResult`, which renders the run's output files (``trajectory.csv``,
``plan.json``, the figure and optionally a GIF) with :mod:`formqp.io.outputs`."""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import (
    FormqpError,
    InaccurateSolutionWarning,
    InfeasibleError,
    LargeOutputWarning,
    SolverError,
)
from ..model.transform import make_deformable_formation, unconstrained_cost
from ..planner import closed_form, plan
from ..recovery.affine import DeformablePlan
from ..recovery.plan import Plan
from ..solvers import get_solver
from .outputs import (
    TRAJECTORY_WARN_BYTES,
    deformable_trajectory_csv,
    finite_json,
    json_default,
    trajectory_csv,
    trajectory_csv_size,
    versions,
)
from .schema import Expect, Scenario, load_scenario

__all__ = ["ScenarioResult", "run_scenario"]

# Constraints bind when they raise the cost by more than this, relative.
_BIND_RTOL = 1e-6


@dataclass(frozen=True, eq=False)
class ScenarioResult:
    """The outcome of :func:`run_scenario`.

    Attributes
    ----------
    scenario : Scenario
    plan : Plan, DeformablePlan or None
        None when the run failed; a DeformablePlan for ``transform`` "similarity" or
        "affine".
    status : str
        ``"optimal"``, ``"inaccurate"``, ``"infeasible"`` or ``"solver_error"``.
    error : str or None
        The failure's message.
    solver : str
        The backend asked for.
    steps : int
        K actually used.
    unconstrained_cost : float
        The closed-form optimum without constraints: a lower bound, and the cost
        itself when no constraint binds (for ``dynamics = "acceleration"``, the solved
        optimum without constraints).
    constraints_bind : bool or None
        Whether the constraints raise the cost above the closed form (None without
        a plan).
    wall_time : float
        Seconds spent in the planner.
    """

    scenario: Scenario
    plan: Plan | DeformablePlan | None
    status: str
    error: str | None
    solver: str
    steps: int
    unconstrained_cost: float
    constraints_bind: bool | None
    wall_time: float

    @property
    def cost(self) -> float | None:
        return None if self.plan is None else self.plan.cost

    @property
    def closed_form_cost(self) -> float | None:
        """The analytic cost, when the plan shows no constraint binds (else None)."""
        return self.unconstrained_cost if self.constraints_bind is False else None

    @property
    def check(self) -> str:
        """``"pass"`` or ``"fail"`` against ``[expect]``, ``""`` without one."""
        exp = self.scenario.expect
        if exp is None:
            return ""
        return "pass" if exp.check(self.status, self.cost, self.approximation) else "fail"

    @property
    def approximation(self) -> str | None:
        """How the solver replaced cones it does not have (None: solved as stated)."""
        return None if self.plan is None else self.plan.solution.approximation

    @property
    def ok(self) -> bool:
        """The run did what the scenario expects (an optimal plan when it has no ``[expect]``)."""
        exp = self.scenario.expect or Expect()
        return exp.check(self.status, self.cost, self.approximation)

    def row(self) -> dict[str, Any]:
        """One line of a batch summary, as plain values."""
        p = self.plan
        exp = self.scenario.expect
        rigid = p if isinstance(p, Plan) else None
        return {
            "name": self.scenario.name, "file": self.scenario.source, "status": self.status,
            "ok": self.ok, "agents": self.scenario.n_agents, "steps": self.steps,
            "solver": p.solution.solver if p is not None else self.solver,
            "approximation": self.approximation or "",
            "cost": self.cost,
            "expected_cost": None if exp is None else exp.applying(self.approximation).cost,
            "check": self.check, "closed_form_cost": self.closed_form_cost,
            "distance_error": None if rigid is None else rigid.distance_error,
            "goal_error": None if p is None else p.goal_error,
            # With obstacles a plan is many QPs: their total (setup and solve), not the last.
            "solve_time": None if p is None else (
                rigid.scp.qp_time if rigid is not None and rigid.scp is not None
                else p.solution.solve_time),
            "setup_time": (None if p is None or (rigid is not None and rigid.scp is not None)
                           else p.solution.setup_time),
            "wall_time": self.wall_time, "error": self.error or "",
        }

    def report(self) -> str:
        """A short human-readable summary, as ``formqp plan`` prints it."""
        s = self.scenario
        lines = [f"{s.name}: {s.n_agents} agents, {self.steps} steps, t_f = {s.duration:g} s, "
                 f"{len(s.constraints)} constraint(s)"]
        p = self.plan
        if isinstance(p, DeformablePlan):
            lines.extend(self._deformable_lines(p))
        elif p is not None:
            sol = p.solution
            lines.append(f"  cost            {p.cost:.6f}")
            label = "closed form" if s.dynamics == "velocity" else "unconstrained"
            if s.terrain:
                lines.append(f"  {label:<16}n/a, across terrain (on uniform ground "
                             f"{self.unconstrained_cost:.6f})")
            elif self.constraints_bind:
                lines.append(f"  {label:<16}n/a, constraints bind (unconstrained optimum "
                             f"{self.unconstrained_cost:.6f})")
            else:
                lines.append(f"  {label:<16}{self.unconstrained_cost:.6f}")
            bound = " (upper bound)" if p.distance_error_is_bound else ""
            lines.append(f"  distance error  {p.distance_error:.3g}{bound}")
            lines.append(f"  goal error      {p.goal_error:.3g}")
            # An interior-point solver on a QP with no inequality (no constraint, or only
            # equalities) stops at its first linear solve: that is no failure.
            its = ("0 iterations (no inequality rows: solved by one linear system)"
                   if sol.iterations == 0 and sol.ok else f"{sol.iterations} iterations")
            last = " (the last convex step)" if p.scp is not None else ""
            lines.append(f"  solver          {sol.solver}, status {sol.status.value}, {its}"
                         f"{last}")
            if sol.status.value == "inaccurate":
                what = ("the last convex step's QP" if p.scp is not None else "the QP")
                held = ("; the plan itself meets the constraints on the dense check between "
                        "nodes" if p.scp is not None and p.scp.converged else "")
                other = "" if sol.solver.lower().endswith("clarabel") else ", or clarabel"
                lines.append(f"  inaccurate      the solver stopped, but formqp's check of "
                             f"its answer to {what} (residuals, relative 1e-6) failed{held}; "
                             f"try tighter tolerances in settings{other}")
            if sol.approximation:
                lines.append(f"  approximation   {sol.approximation}: the cost is that of an "
                             f"inner approximation (up to 0.12 % above the cone's)")
            if p.scp is not None:
                lines.append(f"  {p.scp.mode:<15} {p.scp.iterations} convex steps, "
                             f"converged {p.scp.converged}, QP time "
                             f"{p.scp.qp_time * 1e3:.1f} ms in all")
                if p.route is not None:
                    r = p.route
                    lines.append(f"  global route    {len(r.route)} of {r.cells} cells, "
                                 f"{r.routes_tried} routes, cost {r.route_cost:.6f} before "
                                 f"the polish ({_kept(r)}); "
                                 f"cells {r.cells_time * 1e3:.0f} ms, graph "
                                 f"{r.graph_time * 1e3:.0f} ms, route QPs "
                                 f"{r.route_time * 1e3:.0f} ms, polish "
                                 f"{r.polish_time * 1e3:.0f} ms")
                lines.append(f"  times           total {self.wall_time * 1e3:.1f} ms")
            else:
                lines.append(f"  times           setup {sol.setup_time * 1e3:.2f} ms, solve "
                             f"{sol.solve_time * 1e3:.2f} ms, total "
                             f"{self.wall_time * 1e3:.1f} ms")
        else:
            lines.append(f"  status          {self.status}")
            lines.append(f"  error           {self.error}")
        if s.expect is not None:
            exp = s.expect.applying(self.approximation)
            which = " ([expect.polygon], for the inscribed polygon)" if exp is not s.expect else ""
            want = (f"cost {exp.cost!r} ± {exp.tolerance:g}{which}" if exp.cost is not None
                    else f"status {exp.status}")
            lines.append(f"  expect          {want}: {self.check}")
        return "\n".join(lines)

    def _deformable_lines(self, p: DeformablePlan) -> list[str]:
        """The report's lines for a plan that scales and shears."""
        sol = p.solution
        lo, hi = p.formation.scale
        sv = p.singular_values
        label = "closed form" if not self.constraints_bind else "unconstrained"
        bind = ", constraints or scale bind" if self.constraints_bind else ""
        what = "scale" if p.transform == "similarity" else "singular values"
        steps = [] if p.scp is None else [
            f"  obstacles       {p.scp.iterations} convex steps from the {p.scp.initial}, "
            f"converged {p.scp.converged}, QP time {p.scp.qp_time * 1e3:.1f} ms in all"]
        return [*steps,
            f"  cost            {p.cost:.6f}",
            f"  {label:<16}{self.unconstrained_cost:.6f}{bind}",
            f"  transform       {p.transform}, scale bounds [{lo:g}, {hi:g}], {what} "
            f"{sv[:, 1].min():.4g} to {sv[:, 0].max():.4g}",
            f"  min distance    {p.min_distance:.4g} ({p.min_distance_ratio:.4g} × the "
            f"pair's start distance)",
            f"  goal error      {p.goal_error:.3g}",
            f"  solver          {sol.solver}, status {sol.status.value}, "
            f"{sol.iterations} iterations",
            f"  times           setup {sol.setup_time * 1e3:.2f} ms, solve "
            f"{sol.solve_time * 1e3:.2f} ms, total {self.wall_time * 1e3:.1f} ms",
        ]

    def files(self, *, plot: bool = True, animate: bool = False,
              options: Mapping[str, Any] | None = None, progress: bool = False,
              html: bool = False, stage: Callable[[str], None] | None = None
              ) -> dict[str, bytes]:
        """The run's output files, name -> content: ``trajectory.csv`` and the figure
        ``plan.png`` (and ``plan.gif`` with ``animate``, the interactive ``plan.html``
        with ``html``) when there is a plan, and always ``plan.json`` (last, so its
        presence marks a complete set).

        ``options`` are recorded in ``plan.json`` (how the run was asked for). A
        trajectory above :data:`TRAJECTORY_WARN_BYTES` warns
        (:class:`~formqp.LargeOutputWarning`), and ``progress`` shows its writing;
        ``stage`` is called with ``"writing NAME"`` before each file is made.
        """
        def making(name: str) -> None:
            if stage is not None:
                stage(f"writing {name}")

        out: dict[str, bytes] = {}
        if isinstance(self.plan, DeformablePlan):
            # The trajectory and the figure (no GIF or HTML view yet for a shape that
            # changes).
            making("trajectory.csv")
            out["trajectory.csv"] = deformable_trajectory_csv(self.plan)
            if plot:
                from . import figures

                making("plan.png")
                out["plan.png"] = figures.to_png(figures.deformable_figure(
                    self.plan, title=self.scenario.name))
        elif self.plan is not None:
            size = trajectory_csv_size(self.plan)
            big = size > TRAJECTORY_WARN_BYTES
            if big:
                p = self.plan
                warnings.warn(
                    f"trajectory.csv: about {size / 2**30:.3g} GiB ({p.steps + 1} nodes × "
                    f"{p.formation.n_agents} agents); writing it takes a while, fewer steps "
                    f"give a smaller file", LargeOutputWarning, stacklevel=2)
            making("trajectory.csv")
            out["trajectory.csv"] = trajectory_csv(self.plan, progress=progress and big)
            title = self.scenario.name
            if plot or animate:
                from . import figures  # matplotlib is only loaded for figures

                flat = self.plan.formation.offsets.shape[1] == 2
                if plot:
                    making("plan.png")
                    draw = figures.render_figure if flat else figures.render_figure_3d
                    out["plan.png"] = draw(self.plan, title=title)
                if animate:
                    making("plan.gif")
                    out["plan.gif"] = figures.render_animation(self.plan, title=title)
            if html:
                from .view import render_html

                making("plan.html")
                out["plan.html"] = render_html(self.plan, title=title).encode()
        making("plan.json")
        meta = self.metadata(options)
        meta["files"] = sorted(out)
        out["plan.json"] = (json.dumps(meta, indent=2, allow_nan=False, default=json_default)
                            + "\n").encode()
        return out

    def metadata(self, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """What ``plan.json`` holds: the summary row, the plan's summary, the scenario
        and the versions of the software that computed it."""
        s = self.scenario
        p = self.plan
        meta: dict[str, Any] = {
            "format": 1,
            "result": finite_json(self.row()),
            "scenario": {
                "name": s.name, "description": s.description, "file": s.source,
                "sha256": s.source_hash, "duration": s.duration, "steps": self.steps,
                "agents": s.n_agents, "winding": s.winding, "dynamics": s.dynamics,
                "weights": None if s.weights is None else s.weights.tolist(),
                "constraints": [c.label() for c in s.constraints],
                "terrain": [t.label() for t in s.terrain],
                "expect": None if s.expect is None else dataclasses.asdict(s.expect),
                "start": s.start.tolist(), "goal": s.goal.tolist(),
                "body": None if s.body is None else s.body.tolist(),
                "transform": s.transform,
                "scale": None if s.scale is None else list(s.scale),
            },
            "options": dict(options or {}),
            "unconstrained_cost": (self.unconstrained_cost
                                   if math.isfinite(self.unconstrained_cost) else None),
            "constraints_bind": self.constraints_bind,
            "plan": None,
            # The backend that ran ("auto" names none; cvxpy's is "cvxpy/SOLVER").
            "versions": versions(self.solver if p is None
                                 else p.solution.solver.split("/")[0]),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        if p is not None:
            meta["plan"] = finite_json({
                **p.summary(),
                "heading_units": "radians, relative to the start heading",
                "settings": dict(p.solution.settings),
                "violations": p.violations,
            })
            if (isinstance(p, Plan) and p.centroid_rate is not None
                    and p.heading_rate is not None):
                # What the nodes of trajectory.csv do not say: a smooth plan's node rates
                # (formqp.io.export.load_plan reads them back), in full precision.
                meta["plan"]["node_rates"] = {"centroid": p.centroid_rate.tolist(),
                                              "heading": p.heading_rate.tolist()}
        return meta


def _kept(route: Any) -> str:
    """Which of the global mode's two plans the result is, for the report."""
    if route.polished:
        return "the polished plan kept"
    if route.polish_error:
        return f"the route plan kept: the polish failed ({route.polish_error})"
    return "the route plan kept: the polish was not cheaper"


def _unconstrained(scenario: Scenario, k: int, smooth: dict[str, Any]) -> float:
    """The optimum without constraints: the closed form, or for a turning
    minimum-acceleration plan or one with end rates (no closed form) a Clarabel solve."""
    if scenario.transform != "rigid":
        f = make_deformable_formation(scenario.start, scenario.goal, scenario.weights,
                                      scenario.transform, scenario.scale)
        return unconstrained_cost(f, scenario.duration)
    try:
        if scenario.start_velocity is not None or scenario.goal_velocity is not None:
            raise FormqpError("end rates: no closed form")
        return closed_form(scenario.start, scenario.goal, duration=scenario.duration, steps=k,
                           weights=scenario.weights, winding=scenario.winding,
                           dynamics=scenario.dynamics).cost
    except FormqpError:
        return plan(scenario.start, scenario.goal, duration=scenario.duration, steps=k,
                    weights=scenario.weights, winding=scenario.winding, **smooth).cost


def run_scenario(scenario: Scenario | str | Path, *, solver: str | None = None,
                 steps: int | None = None) -> ScenarioResult:
    """Plan a scenario and check it against its ``[expect]`` table.

    Failures the scenario may meet on purpose (infeasible constraints, a solver
    that fails or is missing) are reported in the result, not raised.

    Parameters
    ----------
    scenario : Scenario, or str or Path
        A loaded scenario, or a file to load with :func:`load_scenario` (whose
        :class:`ScenarioError` is raised).
    solver : str, optional
        Override the scenario's backend (default: its own, else ``"auto"``).
    steps : int, optional
        Override the scenario's number of intervals K.

    Returns
    -------
    ScenarioResult
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    backend = solver or scenario.solver or "auto"
    k = scenario.steps if steps is None else steps
    smooth: dict[str, Any] = {"dynamics": scenario.dynamics,
                              "start_velocity": scenario.start_velocity,
                              "goal_velocity": scenario.goal_velocity}
    unconstrained = math.nan
    result: Plan | DeformablePlan | None = None
    error: str | None = None
    began = time.perf_counter()
    try:
        unconstrained = _unconstrained(scenario, k, smooth)
        # The first use imports the backend: keep that out of the planning time.
        get_solver(backend)
        began = time.perf_counter()
        with warnings.catch_warnings():
            # An inaccurate answer is reported through the status, not as a warning.
            warnings.simplefilter("ignore", InaccurateSolutionWarning)
            result = plan(scenario.start, scenario.goal, duration=scenario.duration, steps=k,
                          solver=backend, constraints=scenario.constraints,
                          weights=scenario.weights, winding=scenario.winding,
                          settings=scenario.settings, body=scenario.body, mode=scenario.mode,
                          terrain=scenario.terrain, transform=scenario.transform,
                          scale=scenario.scale, **smooth)
        status = result.solution.status.value
        f = result.formation
        if result.goal_error > f.tolerance + f.fit_error:
            # A plan that does not reach the goal is no answer, whatever the solver said.
            status = "goal_missed"
            error = (f"the plan misses the goal by {result.goal_error:.3g}, more than the "
                     f"tolerance {f.tolerance + f.fit_error:.3g}")
    except InfeasibleError as exc:
        status, error = "infeasible", str(exc)
    except SolverError as exc:
        status, error = "solver_error", str(exc)
    except FormqpError as exc:
        # Found only when planning (a plan too large for the memory, say).
        status, error = "invalid", str(exc)
    wall = time.perf_counter() - began
    # The optimum is unique (the energy is strictly convex in the free nodes), so the
    # constraints bind exactly when they keep the plan from the closed-form cost; across
    # terrain the closed form is not the optimum, and that question has no answer.
    bind = None if result is None or scenario.terrain else (
        (bool(scenario.constraints) or scenario.scale is not None)
        and result.cost > unconstrained + _BIND_RTOL * max(1.0, unconstrained))
    return ScenarioResult(scenario=scenario, plan=result, status=status, error=error,
                          solver=backend, steps=k, unconstrained_cost=unconstrained,
                          constraints_bind=bind, wall_time=wall)

