"""A cvxpy model of the reduced problem, built from the constraint objects.

This backend does not read formqp's matrices: it writes the problem again in
cvxpy's modelling language, so it cross-checks the QP assembly as well as the
solvers. ``settings={"solver": "CLARABEL" | "OSQP" | ...}`` picks cvxpy's solver;
any other key is passed to that solver. With a solver that has no second-order
cones, norm limits use the same inscribed polygon as the OSQP backend.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import cvxpy as cp
import numpy as np
from cvxpy.reductions.solvers import defines

from ..errors import SolverError
from ..model.constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..qp.acceleration import AccelerationQP
from ..qp.assembly import POLYGON_SIDES, QP
from .base import Solution, Status, check_settings, finish
from .cvxpy_acceleration import build_acceleration

NAME = "cvxpy"
#: Models the plan again from its constraint objects, not from the matrices: no
#: obstacle-mode steps. Cones with a conic solver (else the inscribed polygon).
ACCEPTS = frozenset({"cones"})
DEFAULT_SOLVER = "CLARABEL"
#: ``solver="cvxpy/OSQP"`` means ``solver="cvxpy", settings={"solver": "OSQP"}``.
SUBSOLVER_SETTING = "solver"

_STATUS = {
    cp.OPTIMAL: Status.OPTIMAL,
    cp.OPTIMAL_INACCURATE: Status.INACCURATE,
    cp.INFEASIBLE: Status.PRIMAL_INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: Status.PRIMAL_INFEASIBLE,
    cp.UNBOUNDED: Status.DUAL_INFEASIBLE,
    cp.UNBOUNDED_INACCURATE: Status.DUAL_INFEASIBLE,
    cp.USER_LIMIT: Status.MAX_ITERATIONS,
    cp.SOLVER_ERROR: Status.NUMERICAL_ERROR,
}


def qp_solvers() -> list[str]:
    """cvxpy solvers installed here that can take this QP (with or without cones)."""
    capable = set(defines.QP_SOLVERS) | {
        name for name, cls in defines.SOLVER_MAP_CONIC.items()
        if cp.constraints.SOC in cls.SUPPORTED_CONSTRAINTS}
    # HiGHS's QP path (highspy 1.16 via cvxpy 1.9) loops printing "error" on these QPs
    # at K = 1000 instead of returning; it is left out rather than hang a run.
    return [s for s in cp.installed_solvers() if s in capable and s != "HIGHS"]


def _has_cones(solver: str) -> bool:
    cls = defines.SOLVER_MAP_CONIC.get(solver)
    return cls is not None and cp.constraints.SOC in cls.SUPPORTED_CONSTRAINTS


def _norm_le(v: cp.Expression, bound: Any, cones: bool) -> list[cp.Constraint]:
    """``|v_k| <= bound_k`` row-wise for v of shape (s, 2) or (s, 3): a cone, or the
    inscribed polygon (in 3-D, nested: ``|(v_x, v_y)| <= a``, ``|(a, v_z)| <= bound``)."""
    if cones:
        return [cp.norm(v, 2, axis=1) <= bound]
    if v.shape[1] == 3:
        inner = cp.Variable(v.shape[0])
        return (_norm_le(v[:, :2], inner, cones)
                + _norm_le(cp.hstack([cp.reshape(inner, (-1, 1), order="C"), v[:, 2:]]),
                           bound, cones))
    ang = 2.0 * np.pi * np.arange(POLYGON_SIDES) / POLYGON_SIDES
    dirs = np.stack([np.cos(ang), np.sin(ang)])  # (2, sides)
    return [v @ dirs <= np.cos(np.pi / POLYGON_SIDES) * cp.reshape(bound, (-1, 1), order="C")]


@dataclass(frozen=True)
class _Model:
    """The model's expressions and the time grid, for the constraint functions."""

    c: cp.Expression
    th: cp.Expression
    times: np.ndarray
    h: float
    radius: float
    cones: bool

    @property
    def dc(self) -> cp.Expression:
        return self.c[1:] - self.c[:-1]

    @property
    def dth(self) -> cp.Expression:
        return self.th[1:] - self.th[:-1]


def _bounds(expr: cp.Expression, lower: float, upper: float) -> list[cp.Constraint]:
    return ([expr >= lower] if np.isfinite(lower) else []) + (
        [expr <= upper] if np.isfinite(upper) else [])


def _box(con: Any, m: _Model) -> list[cp.Constraint]:
    # c is linear between nodes: the nodes of every interval the window overlaps.
    nodes = np.flatnonzero(con.bound_nodes(m.times))
    return [r for axis, (lo, hi) in enumerate(zip(con.lower, con.upper, strict=True))
            for r in _bounds(m.c[nodes, axis], lo, hi)]


def _heading(con: Any, m: _Model) -> list[cp.Constraint]:
    return _bounds(m.th[np.flatnonzero(con.bound_nodes(m.times))], con.lower, con.upper)


def _turn_rate(con: Any, m: _Model) -> list[cp.Constraint]:
    return [cp.abs(m.dth[np.flatnonzero(con.interval_mask(m.times))]) <= con.max * m.h]


def _waypoint(con: Any, m: _Model) -> list[cp.Constraint]:
    # c and θ are linear in time between nodes.
    k, a = con.bracket(m.times)
    out = []
    if con.centroid is not None:
        out.append((1 - a) * m.c[k] + a * m.c[k + 1] == np.asarray(con.centroid))
    if con.heading is not None:
        out.append((1 - a) * m.th[k] + a * m.th[k + 1] == con.heading)
    return out


def _centroid_speed(con: Any, m: _Model) -> list[cp.Constraint]:
    steps = np.flatnonzero(con.interval_mask(m.times))
    return _norm_le(m.dc[steps], np.full(steps.size, con.max * m.h), m.cones)


def _agent_speed(con: Any, m: _Model) -> list[cp.Constraint]:
    steps = np.flatnonzero(con.interval_mask(m.times))
    return _norm_le(m.dc[steps], con.max * m.h - m.radius * cp.abs(m.dth[steps]), m.cones)


#: This model's own reading of each constraint class (a cross-check of
#: :data:`formqp.qp.canon.CANON_METHODS`, written independently of it).
MODELS: dict[type, Callable[[Any, _Model], list[cp.Constraint]]] = {
    CentroidBox: _box, HeadingRange: _heading, TurnRate: _turn_rate, Waypoint: _waypoint,
    CentroidSpeed: _centroid_speed, AgentSpeed: _agent_speed,
}


def build(qp: QP, cones: bool = True) -> tuple[cp.Problem, cp.Expression, cp.Expression]:
    """The cvxpy model ``(problem, centroid (K+1, 2), heading (K+1,))`` of ``qp.problem``."""
    prob = qp.problem
    f, times, K, h = prob.formation, prob.times, prob.steps, prob.step
    # The centroid relative to its start: map coordinates are large numbers, and an
    # absolute variable would make every equality row lose digits.
    dim = int(f.start_centroid.size)  # 3 for a formation that yaws in 3-D
    rel = cp.Variable((K + 1, dim), name="centroid_offset")
    c = rel + np.broadcast_to(f.start_centroid, (K + 1, dim))
    # The heading in length units (times the radius of gyration), so that it weighs
    # like the centroid in the cost and keeps as many digits.
    gyration = float(np.sqrt(f.inertia / f.mass)) or 1.0
    arc = cp.Variable(K + 1, name="heading_arc")
    th = arc / gyration
    model = _Model(c=c, th=th, times=times, h=h, radius=f.radius, cones=cones)
    cost = (f.mass * cp.sum_squares(model.dc) + f.inertia * cp.sum_squares(model.dth)) / (2.0 * h)
    cons: list[cp.Constraint] = [
        rel[0] == 0.0, arc[0] == 0.0,
        c[K] == f.goal_centroid, th[K] == prob.heading_change,
    ]
    if prob.pins_heading:
        cons.append(th == np.linspace(0.0, prob.heading_change, K + 1))
    for con in prob.constraints:
        write = MODELS.get(type(con))
        if write is None:
            raise SolverError(f"cvxpy backend: no model for {type(con).__name__}")
        cons += write(con, model)
    return cp.Problem(cp.Minimize(cost), cons), c, th


def _point(qp: QP, c: cp.Expression, th: cp.Expression) -> np.ndarray | None:
    """The QP vector of the model's solution (None without one)."""
    if c.value is None or th.value is None:
        return None
    x = np.zeros(qp.n)
    x[qp.index.centroid] = c.value
    x[qp.index.heading] = th.value
    qp.complete(x)
    return x


def solve(qp: QP, **settings: Any) -> Solution:
    """Solve ``qp.problem`` through cvxpy; ``solver`` picks cvxpy's solver, the rest is
    passed to it (checked against its native names for CLARABEL and OSQP)."""
    solver = str(settings.pop("solver", DEFAULT_SOLVER)).upper()
    installed = qp_solvers()
    if solver not in installed:
        raise SolverError(f"cvxpy: solver {solver!r} is not installed or cannot take this QP; "
                          f"installed: {', '.join(installed)}")
    from . import clarabel_backend, osqp_backend

    native = {"CLARABEL": clarabel_backend, "OSQP": osqp_backend}.get(solver)
    if native is not None:
        options = check_settings(f"cvxpy/{solver}", settings, native.DEFAULTS, native.VALID)
        options.pop("verbose", None)
    else:
        options = dict(settings)
    cones = _has_cones(solver)
    t0 = time.perf_counter()
    if isinstance(qp, AccelerationQP):
        problem, point = build_acceleration(qp, cones)
    else:
        problem, c, th = build(qp, cones)
        point = partial(_point, qp, c, th)
    t1 = time.perf_counter()
    try:
        problem.solve(solver=solver, verbose=False, **options)
    except cp.error.SolverError as exc:
        raise SolverError(f"cvxpy/{solver} failed: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise SolverError(f"cvxpy/{solver} rejected the settings {options}: {exc}") from exc
    t2 = time.perf_counter()
    status = _STATUS.get(problem.status, Status.UNSOLVED)
    x = point()
    compile_time = float(getattr(problem, "compilation_time", 0.0) or 0.0)
    stats = problem.solver_stats
    # cvxpy's multipliers are of its own reformulation: only the primal residual is
    # judged here (the comparison report estimates the rest).
    return finish(Solution(
        solver=f"{NAME}/{solver}", status=status, native_status=str(problem.status),
        x=x, objective=float("nan"), iterations=int(getattr(stats, "num_iters", 0) or 0),
        setup_time=(t1 - t0) + compile_time, solve_time=(t2 - t1) - compile_time, qp=qp,
        approximation=None if cones or not qp.n_cones
        else f"inscribed {POLYGON_SIDES}-gon per norm cone",
        settings={"solver": solver, **options}), status is Status.OPTIMAL)
