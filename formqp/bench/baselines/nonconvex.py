r"""The non-convex problem with obstacles, regions and corridors, solved directly by
CasADi Opti + IPOPT in the reduced coordinates: an independent baseline for
:mod:`formqp.obstacles`.

The unknowns are the node poses ``(c_k, θ_k)`` and, for every obstacle and every
interval, a separating line with unit normal ``a = (cos ψ, sin ψ)`` and offset
``β``. The constraints are written as the non-linear inequalities they are, with
no linearisation, trust region or fixed line:

* obstacle: ``a·o + clearance <= β`` for every obstacle vertex ``o``, and
  ``a·(c_k + R(θ_k) b_j) − |b_j| (1 − cos(φ_i/2)) >= β`` at both ends ``k`` of
  the interval for every vertex ``b_j`` of the protected shape (the hull of agents
  and body), ``φ_i = θ_{i+1} − θ_i``; a moving obstacle (``velocity``) is held
  still and ``c_k`` moved back by its displacement at ``t_k``, as if it moved on its
  line through the whole of each interval that overlaps the window (exact between
  nodes: the relative motion is linear);
* region (and each interval's corridor region): ``n_e·(c_k + R(θ_k) b_j)
  + |b_j| (1 − cos(φ_i/2)) <= β_e`` for every edge ``e``;
* the standard constraints as in formqp (the AgentSpeed bound
  ``|Δc| + ρ |Δθ| <= v h`` included), with speeds squared.

The sagitta term makes each condition hold between nodes as well, so this is the
problem formqp's exact mode solves. IPOPT cannot choose the discrete corridor
assignment, so it is an input (``switch_nodes``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import FormqpError
from ...geometry import body_hull, halfplanes
from ...model.constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ...model.formation import make_formation
from ...model.problem import reduced_problem
from ...model.regions import Corridor, Obstacle, Region, validate_body
from ._ipopt import import_casadi, run_ipopt

__all__ = ["NonconvexSolution", "constraint_rows", "solve_nonconvex"]


@dataclass(frozen=True, eq=False)
class NonconvexSolution:
    """IPOPT's answer to the non-convex problem.

    Attributes
    ----------
    cost : float
        ``Σ_k (M |Δc_k|² + I Δθ_k²) / (2h)`` of the returned nodes (the same energy
        as :attr:`formqp.Plan.cost`).
    times : ndarray, shape (K+1,)
    centroid : ndarray, shape (K+1, 2)
    heading : ndarray, shape (K+1,)
    status : str
        IPOPT's return status.
    success : bool
    iterations : int
    setup_time, solve_time : float
        Seconds to build the Opti model and to solve it.
    n_variables, n_constraints : int
    """

    cost: float
    times: NDArray[np.float64]
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float
    n_variables: int
    n_constraints: int

    @property
    def total_time(self) -> float:
        return self.setup_time + self.solve_time


def _intervals(con: Constraint, times: NDArray) -> NDArray[np.int64]:
    """Intervals overlapping the constraint's window."""
    return np.flatnonzero(con.overlap_mask(times))


def solve_nonconvex(start: ArrayLike, goal: ArrayLike, duration: float = 1.0, steps: int = 100,
                    constraints: Iterable[Constraint] = (), body: ArrayLike | None = None,
                    weights: ArrayLike | None = None, winding: int = 0,
                    switch_nodes: Sequence[Sequence[int]] | None = None,
                    initial: tuple[ArrayLike, ArrayLike] | None = None,
                    ipopt_options: dict[str, Any] | None = None) -> NonconvexSolution:
    """Solve the non-convex problem with CasADi Opti + IPOPT.

    Parameters
    ----------
    start, goal, duration, steps, constraints, body, weights, winding
        As for :func:`formqp.plan`.
    switch_nodes : sequence of sequence of int, optional
        Per Corridor, the first node of each region after the first (as in
        :attr:`formqp.SCPInfo.switch_nodes`); required when there is a corridor.
    initial : (centroid (K+1, 2), heading (K+1,)), optional
        Initial guess; default the unconstrained optimum (straight line, constant
        turn rate). Each separating line starts normal to the direction from the
        obstacle's centroid to the initial centroid at the interval's middle.
    ipopt_options : dict, optional
        Extra IPOPT options.

    Returns
    -------
    NonconvexSolution
    """
    casadi = import_casadi("non-convex")
    formation = make_formation(start, goal, weights)
    problem = reduced_problem(formation, duration, steps, winding, constraints)
    f, times, K, h = formation, problem.times, problem.steps, problem.step
    shape = body_hull(f.offsets, None if body is None else validate_body(body),
                      f.start_centroid)
    corridors = [c for c in problem.constraints if isinstance(c, Corridor)]
    if corridors and (switch_nodes is None or len(switch_nodes) != len(corridors)):
        raise FormqpError("switch_nodes: give the switch nodes of each corridor")

    t0 = time.perf_counter()
    opti = casadi.Opti()
    C = opti.variable(2, K + 1)
    TH = opti.variable(1, K + 1)
    dC = C[:, 1:] - C[:, :-1]
    dTH = TH[1:] - TH[:-1]
    opti.minimize((f.mass * casadi.sumsqr(dC) + f.inertia * casadi.sumsqr(dTH)) / (2.0 * h))
    opti.subject_to(C[:, 0] == f.start_centroid)
    opti.subject_to(C[:, K] == f.goal_centroid)
    opti.subject_to(TH[0] == 0.0)
    opti.subject_to(TH[K] == problem.heading_change)
    if problem.pins_heading:
        opti.subject_to(TH.T == np.linspace(0.0, problem.heading_change, K + 1))

    if initial is None:
        s = (times / problem.duration)[:, None]
        c0 = (1.0 - s) * f.start_centroid + s * f.goal_centroid
        th0 = s[:, 0] * problem.heading_change
    else:
        c0, th0 = (np.asarray(a, dtype=float) for a in initial)
    constraint_rows(opti, casadi, problem, shape, (C, TH, dC, dTH), c0, switch_nodes)
    opti.set_initial(C, c0.T)
    opti.set_initial(TH, th0[None, :])
    run = run_ipopt(opti, t0, ipopt_options, tol=1e-9, max_iter=3000)
    centroid = np.asarray(run.sol.value(C)).reshape(2, K + 1).T
    heading = np.asarray(run.sol.value(TH)).reshape(K + 1)
    dc = np.diff(centroid, axis=0)
    cost = float((f.mass * np.sum(dc * dc) + f.inertia * np.sum(np.diff(heading) ** 2))
                 / (2.0 * h))
    return NonconvexSolution(
        cost=cost, times=times, centroid=centroid, heading=heading, status=run.status,
        success=run.success, iterations=run.iterations, setup_time=run.setup_time,
        solve_time=run.solve_time, n_variables=int(opti.nx), n_constraints=int(opti.ng))


def constraint_rows(opti: Any, casadi: Any, problem: Any, shape: NDArray, variables: tuple,
                 c0: NDArray, switch_nodes: Sequence[Sequence[int]] | None) -> None:
    """Every constraint of ``problem`` on the Opti variables ``(C, TH, dC, dTH)``; the
    separating lines of the obstacles start from the initial centroid ``c0``."""
    C, TH, dC, dTH = variables
    times, K = problem.times, problem.steps
    radii = np.linalg.norm(shape, axis=1)
    cos, sin = casadi.cos(TH), casadi.sin(TH)
    # Vertex j at every node: c + R(θ) b_j, rows x and y, shape (1, K+1) each.
    px = [C[0, :] + cos * b[0] - sin * b[1] for b in shape]
    py = [C[1, :] + sin * b[0] + cos * b[1] for b in shape]
    sag = 1.0 - casadi.cos(0.5 * dTH)                                   # (1, K)

    def halfplane(ids: NDArray, nx: Any, ny: Any, beta: Any, inside: bool,
                  moved: Obstacle | None = None) -> None:
        """``n·p_j ± |b_j| sag <= β`` (inside) or ``>= β`` (outside) at both interval ends;
        for a ``moved`` obstacle, ``p_j`` less its displacement at the node, on its
        line through the whole interval (the relative motion is then linear too)."""
        if not ids.size:
            return
        lo = moved.window(float(times[-1]))[0] if moved is not None else 0.0
        for j in range(len(shape)):
            margin = radii[j] * sag[ids.tolist()]
            for end in (0, 1):
                nodes = (ids + end).tolist()
                value = nx * px[j][nodes] + ny * py[j][nodes]
                if moved is not None and moved.velocity is not None:
                    late = (times[ids + end] - lo)[None, :]
                    value = value - (nx * (moved.velocity[0] * late)
                                     + ny * (moved.velocity[1] * late))
                if inside:
                    opti.subject_to(value + margin <= beta)
                else:
                    opti.subject_to(value - margin >= beta)

    corridor_no = 0
    for con in problem.constraints:
        n: NDArray[np.float64]
        if isinstance(con, Region):
            n, beta = halfplanes(con.array)
            ids = _intervals(con, times)
            for e in range(len(beta)):
                halfplane(ids, n[e, 0], n[e, 1], beta[e], inside=True)
        elif isinstance(con, Corridor):
            edges = [0, *switch_nodes[corridor_no], K]  # type: ignore[index]
            corridor_no += 1
            for r, region in enumerate(con.regions):
                ids = np.arange(edges[r], edges[r + 1])
                n, beta = halfplanes(region.array)
                for e in range(len(beta)):
                    halfplane(ids, n[e, 0], n[e, 1], beta[e], inside=True)
        elif isinstance(con, Obstacle):
            ids = _intervals(con, times)
            if not ids.size:
                continue
            obst = con.array
            psi = opti.variable(1, ids.size)
            offset = opti.variable(1, ids.size)
            ax, ay = casadi.cos(psi), casadi.sin(psi)
            for o in obst:
                opti.subject_to(ax * o[0] + ay * o[1] + con.clearance <= offset)
            halfplane(ids, ax, ay, offset, inside=False, moved=con if con.moving else None)
            mid = 0.5 * (c0[ids] + c0[ids + 1]) - obst.mean(axis=0)
            if con.moving:
                mid -= con.displacement(0.5 * (times[ids] + times[ids + 1]), float(times[-1]))
            psi0 = np.arctan2(mid[:, 1], mid[:, 0])
            opti.set_initial(psi, psi0)
            opti.set_initial(offset, (np.stack([np.cos(psi0), np.sin(psi0)], 1) @ obst.T).max(1)
                             + con.clearance)
        else:
            _standard(opti, con, problem, C, TH, dC, dTH)


@dataclass(frozen=True)
class _Opti:
    """The Opti problem, its node expressions and the grid, for the functions of
    :data:`STANDARD` (windows read by :mod:`formqp.model.constraints`)."""

    opti: Any
    C: Any
    TH: Any
    dC: Any
    dTH: Any
    times: NDArray[np.float64]
    h: float
    radius: float

    def nodes(self, con: Constraint) -> list[int]:
        return np.flatnonzero(con.bound_nodes(self.times)).tolist()

    def steps(self, con: Constraint) -> list[int]:
        return np.flatnonzero(con.interval_mask(self.times)).tolist()

    def bounds(self, expr: Any, lower: float, upper: float) -> None:
        if np.isfinite(lower):
            self.opti.subject_to(expr >= lower)
        if np.isfinite(upper):
            self.opti.subject_to(expr <= upper)


def _box(con: Any, m: _Opti) -> None:
    for axis in range(2):
        m.bounds(m.C[axis, m.nodes(con)], con.lower[axis], con.upper[axis])


def _waypoint(con: Any, m: _Opti) -> None:
    k, a = con.bracket(m.times)
    if con.centroid is not None:
        m.opti.subject_to((1 - a) * m.C[:, k] + a * m.C[:, k + 1] == np.asarray(con.centroid))
    if con.heading is not None:
        m.opti.subject_to((1 - a) * m.TH[k] + a * m.TH[k + 1] == con.heading)


def _speed(con: Any, m: _Opti, signs: tuple[float, ...]) -> None:
    steps = m.steps(con)
    for sign in signs:
        room = con.max * m.h - sign * m.radius * m.dTH[steps]
        if sign:
            m.opti.subject_to(room >= 0)
        m.opti.subject_to(m.dC[0, steps] ** 2 + m.dC[1, steps] ** 2 <= room ** 2)


#: The constraints of :mod:`formqp.model.constraints`, written for IPOPT: this
#: baseline's own reading of each class.
STANDARD: dict[type, Callable[[Any, _Opti], None]] = {
    CentroidBox: _box,
    HeadingRange: lambda con, m: m.bounds(m.TH[m.nodes(con)], con.lower, con.upper),
    TurnRate: lambda con, m: m.opti.subject_to(m.dTH[m.steps(con)] ** 2 <= (con.max * m.h) ** 2),
    Waypoint: _waypoint,
    CentroidSpeed: lambda con, m: _speed(con, m, (0.0,)),
    AgentSpeed: lambda con, m: _speed(con, m, (1.0, -1.0)),
}


def _standard(opti: Any, con: Constraint, problem: Any, C: Any, TH: Any, dC: Any,
              dTH: Any) -> None:
    write = STANDARD.get(type(con))
    if write is None:
        raise FormqpError(f"{type(con).__name__}: the non-convex baseline has no model of it")
    write(con, _Opti(opti, C, TH, dC, dTH, problem.times, problem.step,
                     problem.formation.radius))
