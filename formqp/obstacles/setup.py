"""The problem with its geometry: the base QP without the geometric constraints, the
protected shape, the scales, the checks of the fixed ends, and the starting routes.

The protected shape
    Every agent and the carried body stay inside the convex hull ``B`` of the
    agents and of the body polygon, whose vertices in the body frame are ``b_j``.
    A vertex moves as ``p_j(t) = c(t) + R(θ(t)) b_j``. Keeping every vertex on one
    side of a line keeps all of ``B`` there.

Smooth plans
    A smooth plan's pose on interval k is the quadratic Bézier curve of the control
    points ``(c_k, θ_k)``, ``(c_k + h/2 v_k, θ_k + h/2 ω_k)``, ``(c_{k+1}, θ_{k+1})``
    (:class:`ControlPoses`). The rows apply to the control points, in the order
    ``a, m, b, a`` per interval and the goal node last: consecutive poses are the
    three edges of the control triangle. A line that keeps every edge clear (with the
    sagitta margin of :mod:`.rows`) keeps the whole triangle clear, since on it
    ``u·c`` is linear and ``u·R(θ)b`` a function of the one linear form θ, so the
    largest value on any line of constant θ lies on the boundary; and the curve stays
    in the triangle.

Starting routes
    Exact mode starts from the unconstrained optimum (the straight line at constant
    rate) or a given route; with a corridor, from the route through the overlaps of
    its regions, whose switch nodes are where it passes each overlap's centroid.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..errors import FormqpError, InfeasibleError, SolverError
from ..geometry import (
    body_hull,
    containment_violation,
    halfplanes,
    intersect_polygons,
    rotation_matrix,
    separation,
)
from ..model.constraints import Constraint
from ..model.problem import ReducedProblem
from ..model.regions import Corridor, Obstacle, Region, validate_body
from ..qp.acceleration import GAUSS_NODES, GAUSS_WEIGHTS
from ..qp.assembly import QP, assemble, charge_intervals, with_node_halfplanes
from ..recovery.checks import geometric_violations
from ..recovery.info import SCPInfo
from ..recovery.plan import Plan
from ..recovery.trajectory import Trajectory
from ..solvers import accepts, get_solver
from ..solvers.base import Solution

__all__ = ["GEOMETRIC", "STEP_SETTINGS", "ControlPoses", "Ground", "Setup", "check_ends",
           "check_setup_ends", "corridor_route", "dense_violation", "initial_route",
           "make_setup", "narrow_gaps", "path_cost", "protected_shape", "require_matrices",
           "setup_shape_at", "smallest_width", "straight_route"]

#: Constraint types handled here rather than by :func:`formqp.qp.assemble`.
GEOMETRIC = (Region, Corridor, Obstacle)

#: Backend settings of every convex step, under the user's own: OSQP's default
#: iteration limit stops it long before the tight steps near convergence are solved.
STEP_SETTINGS: dict[str, dict[str, Any]] = {"osqp": {"max_iter": 1_000_000}}

#: Logs one INFO line per convex step (``formqp plan`` shows them; ``--quiet`` hides them).
LOG = logging.getLogger("formqp.obstacles")


@dataclass(frozen=True)
class ControlPoses:
    """The poses a smooth plan's rows apply to: per interval k its control points
    ``a = (c_k, θ_k)``, ``m = (c_k + h/2 v_k, θ_k + h/2 ω_k)``, ``b = (c_{k+1},
    θ_{k+1})`` and ``a`` again (poses ``4k … 4k+3``), then the goal node (pose
    ``4K``); the edges of interval k's triangle are the segments ``4k``, ``4k+1``,
    ``4k+2`` (see the module's notes).

    Attributes
    ----------
    steps : int
        K.
    step : float
        h.
    goal_rate : ndarray, shape (3,)
        The goal's centroid velocity and turn rate (fixed).
    mass, inertia : float
        M and I, for :meth:`cost`.
    """

    steps: int
    step: float
    goal_rate: NDArray[np.float64]
    mass: float
    inertia: float

    @property
    def size(self) -> int:
        return 4 * self.steps + 1

    def segments(self, intervals: NDArray[np.int64]) -> NDArray[np.int64]:
        """The three edges (segment ids) of each interval's control triangle, (L, 3)."""
        return 4 * np.asarray(intervals, dtype=np.int64)[:, None] + np.arange(3)

    def node_pose(self, nodes: NDArray[np.int64]) -> NDArray[np.int64]:
        """The pose of each node (its interval's ``a``, the goal node last)."""
        nodes = np.asarray(nodes, dtype=np.int64)
        return np.where(nodes < self.steps, 4 * nodes, 4 * self.steps)

    def poses(self, centroid: NDArray, heading: NDArray, velocity: NDArray,
              rate: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Control poses ``(P, 2)``, ``(P,)`` of node poses and rates."""
        x = np.concatenate([centroid, heading[:, None]], axis=1)
        dx = np.concatenate([velocity, rate[:, None]], axis=1)
        a, b = x[:-1], x[1:]
        m = a + 0.5 * self.step * dx[:-1]
        out = np.concatenate([np.stack([a, m, b, a], axis=1).reshape(-1, 3), x[-1:]])
        return out[:, :2], out[:, 2]

    def nodes(self, centroid: NDArray, heading: NDArray) -> tuple[NDArray, NDArray, NDArray,
                                                                  NDArray]:
        """Node centroids, headings, velocities and turn rates of control poses."""
        x = np.concatenate([centroid, heading[:, None]], axis=1)
        a, m = x[:-1:4], x[1::4]
        nodes = np.concatenate([a, x[-1:]])
        rates = np.concatenate([2.0 * (m - a) / self.step, self.goal_rate[None, :]])
        return nodes[:, :2], nodes[:, 2], rates[:, :2], rates[:, 2]

    def cost(self, centroid: NDArray, heading: NDArray) -> float:
        """The smooth cost ``½ ∫ M|c̈|² + I(θ̈² + θ̇⁴) dt`` of control poses, as the
        acceleration QP counts it (its θ̇⁴ integral by the three-point Gauss rule,
        exact)."""
        _, _, v, w = self.nodes(centroid, heading)
        h = self.step
        dv, dw = np.diff(v, axis=0), np.diff(w)
        y = (1.0 - GAUSS_NODES) * w[:-1, None] + GAUSS_NODES * w[1:, None]
        return float((self.mass * np.sum(dv * dv) + self.inertia * np.sum(dw * dw)) / (2 * h)
                     + 0.5 * self.inertia * h * np.sum(GAUSS_WEIGHTS * y**4))


class HeadingBlock(NamedTuple):
    """The base cost's block on the headings: on the inner poses (the end poses are
    pinned) in LAPACK's upper band storage (``band``, for a Cholesky factorisation),
    and the places in ``P.data`` of its diagonal and its two off-diagonals
    (``diag``, ``up``: (k, k+1), ``lo``: (k+1, k)), where a step adds its
    curvature."""

    band: NDArray[np.float64]
    diag: NDArray[np.int64]
    up: NDArray[np.int64]
    lo: NDArray[np.int64]


@dataclass
class Setup:
    problem: ReducedProblem
    base: QP
    shape: NDArray[np.float64]          # body-frame vertices b_j of the protected shape
    body: NDArray[np.float64] | None
    labels: dict[int, int]              # id(constraint) -> label index in the QP
    solve: Callable[..., Solution]
    settings: dict[str, Any]
    cost_scale: float
    length_scale: float
    qp_time: float = 0.0
    steps: int = 0
    statuses: dict[str, int] = dataclasses.field(default_factory=dict)
    ground: NDArray[np.float64] | None = None   # each interval's energy factor (terrain)
    poses: ControlPoses | None = None   # a smooth plan's control poses (else the nodes)
    #: Row layouts by corridor assignment (:func:`.rows.build_rows`), built once each.
    layouts: dict[Any, Any] = dataclasses.field(default_factory=dict, repr=False)

    @property
    def geometric(self) -> list[Constraint]:
        return [c for c in self.problem.constraints if isinstance(c, GEOMETRIC)]

    @property
    def corridors(self) -> list[Corridor]:
        return [c for c in self.problem.constraints if isinstance(c, Corridor)]

    @property
    def radius(self) -> float:
        return float(np.linalg.norm(self.shape, axis=1).max())

    @functools.cached_property
    def heading_block(self) -> HeadingBlock | None:
        """The base cost's block on the headings (:class:`HeadingBlock`); None when the
        cost couples the headings with other unknowns or lacks an entry of the
        tridiagonal, so that the step's curvature (:class:`.step.HeadingCurvature`)
        would not be its own block."""
        P = sp.csc_matrix(self.base.P)
        idx = np.asarray(self.base.index.heading)
        K1 = idx.size
        where = np.full(P.shape[0], -1)
        where[idx] = np.arange(K1)
        if K1 < 3 or np.unique(idx).size < K1:
            return None
        # The entries of the heading columns: (row pose, column pose, place in P.data).
        lo_ptr, hi_ptr = P.indptr[idx], P.indptr[idx + 1]
        count = hi_ptr - lo_ptr
        col = np.repeat(np.arange(K1), count)
        place = lo_ptr[col] + np.arange(col.size) - np.repeat(np.cumsum(count) - count, count)
        row = where[P.indices[place]]
        if (row < 0).any():
            return None  # the cost couples a heading with another unknown
        slots = []
        for shift, size in ((0, K1), (-1, K1 - 1), (1, K1 - 1)):
            # diag (k, k), up (k, k+1) and lo (k+1, k), by their column's pose.
            out = np.full(size, -1)
            at = row - col == shift
            out[col[at] - (1 if shift < 0 else 0)] = place[at]
            slots.append(out)
        diag, up, lo = slots
        if min(diag.min(), up.min(), lo.min()) < 0:
            return None
        inner = (row >= 1) & (row <= K1 - 2) & (col >= 1) & (col <= K1 - 2)
        width = max(1, int(np.abs(row - col)[inner].max(initial=0)))
        band = np.zeros((width + 1, K1 - 2))
        upper = inner & (row <= col)
        # Upper band storage: a[i, j] at band[width + i − j, j] (inner poses from 0).
        band[width + row[upper] - col[upper], col[upper] - 1] = P.data[place[upper]]
        return HeadingBlock(band, diag, up, lo)

    def run_qp(self, qp: QP) -> Solution:
        solution = self.solve(qp, **self.settings)
        self.qp_time += solution.setup_time + solution.solve_time
        self.steps += 1
        self.statuses[solution.status.value] = self.statuses.get(solution.status.value, 0) + 1
        # One line per convex step: a long run (OSQP takes minutes) shows it is alive.
        LOG.info("convex step %d: %s %s, %d iterations, %.3g s (QP time so far %.3g s)",
                 self.steps, solution.solver, solution.status.value, solution.iterations,
                 solution.setup_time + solution.solve_time, self.qp_time)
        return solution

    def plan_of(self, centroid: NDArray, heading: NDArray, solution: Solution,
                mode: str, info: SCPInfo | None = None) -> Plan:
        p = self.problem
        return Plan(formation=p.formation, times=p.times, centroid=centroid, heading=heading,
                    solution=solution, constraints=p.constraints, body=self.body, mode=mode,
                    scp=info, ground=self.ground)

    def dense_violation(self, centroid: NDArray, heading: NDArray) -> tuple[float, str]:
        """Largest true violation of the geometric constraints on the recovered paths
        (of control poses for a smooth plan, its quadratic pieces)."""
        if self.poses is not None:
            c, th, v, w = self.poses.nodes(centroid, heading)
            return dense_violation(self.problem, self.body, c, th, (v, w))
        return dense_violation(self.problem, self.body, centroid, heading)


def require_matrices(solver: str) -> None:
    """Refuse a backend that cannot take the geometric rows (it reads no matrices)."""
    if "matrices" not in accepts(solver):
        raise SolverError(f"{solver}: this backend models the problem again from the "
                          "constraint objects and has no model of regions, corridors or "
                          "obstacles; use 'clarabel' or 'osqp'")


def protected_shape(problem: ReducedProblem, body: ArrayLike | None) -> tuple[
        NDArray[np.float64] | None, NDArray[np.float64], float]:
    """``(body, shape, length)``: the validated body, the body-frame vertices of the
    protected shape, and the length scale (the motion or the shape's radius)."""
    f = problem.formation
    body_arr = None if body is None else validate_body(body)
    shape = body_hull(f.offsets, body_arr, f.start_centroid)
    length = max(1e-3, float(np.linalg.norm(f.goal_centroid - f.start_centroid)),
                 float(np.linalg.norm(shape, axis=1).max()))
    return body_arr, shape, length


def dense_violation(problem: ReducedProblem, body: NDArray[np.float64] | None,
                    centroid: NDArray, heading: NDArray,
                    rates: tuple[NDArray, NDArray] | None = None) -> tuple[float, str]:
    """Largest true violation of the geometric constraints on the recovered paths, and
    the label of the constraint violated most ("" when none is); with node ``rates``
    (centroid velocity, turn rate) the paths are a smooth plan's quadratics."""
    velocity, turn = (None, None) if rates is None else rates
    viol = geometric_violations(Trajectory(problem.formation, problem.times, centroid,
                                           heading, problem.constraints, body,
                                           velocity, turn))
    if not viol:
        return 0.0, ""
    worst = max(viol, key=lambda k: viol[k])
    return viol[worst], worst


#: Across terrain, for :func:`make_setup`: each interval's factor and the half-planes
#: ``(normals, offsets)`` of the convex ground that holds both its nodes.
Ground = tuple[NDArray[np.float64], list[tuple[NDArray[np.float64], NDArray[np.float64]]]]


def make_setup(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
           body: ArrayLike | None, ground: Ground | None = None) -> Setup:
    f = problem.formation
    solve = get_solver(solver)
    require_matrices(solver)
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    base = assemble(ReducedProblem(formation=f, times=problem.times,
                                   heading_change=problem.heading_change,
                                   constraints=standard))
    body_arr, shape, length = protected_shape(problem, body)
    turn = problem.heading_change
    cost = (f.mass * length**2 + f.inertia * max(turn * turn, 1.0)) / (2.0 * problem.duration)
    labels = {}
    all_labels = list(base.labels)
    for con in problem.constraints:
        if isinstance(con, GEOMETRIC):
            labels[id(con)] = len(all_labels)
            all_labels.append(con.label())
    # Every field of the assembled QP is kept (its cost factor too); only the labels
    # and the problem gain the geometric constraints.
    base = dataclasses.replace(base, labels=tuple(all_labels), problem=problem)
    factor = None
    if ground is not None:
        # Each interval held on its ground and charged by it: the cost stays exact.
        factor, pieces = ground
        base = with_node_halfplanes(charge_intervals(base, factor),
                                    [np.array([k, k + 1]) for k in range(problem.steps)],
                                    [n for n, _ in pieces], [o for _, o in pieces], "ground")
    return Setup(problem=problem, base=base, shape=shape, body=body_arr, labels=labels,
                  solve=solve, settings={**STEP_SETTINGS.get(solver, {}), **(settings or {})},
                  cost_scale=cost, length_scale=length, ground=factor)


def setup_shape_at(setup: Setup, centroid: NDArray, heading: NDArray) -> NDArray[np.float64]:
    """World vertices of the protected shape at poses: (..., m, 2)."""
    return centroid[..., None, :] + np.einsum("...ab,mb->...ma", rotation_matrix(heading),
                                              setup.shape)


def path_cost(setup: Setup, centroid: NDArray, heading: NDArray) -> float:
    """The plan's cost at these poses (control poses for a smooth plan)."""
    if setup.poses is not None:
        return setup.poses.cost(centroid, heading)
    f, h = setup.problem.formation, setup.problem.step
    dc = np.diff(centroid, axis=0)
    if setup.ground is not None:
        return float(np.sum(setup.ground * (f.mass * np.sum(dc * dc, axis=1)
                                            + f.inertia * np.diff(heading) ** 2)) / (2.0 * h))
    return float((f.mass * np.sum(dc * dc) + f.inertia * np.sum(np.diff(heading) ** 2))
                 / (2.0 * h))


def check_setup_ends(setup: Setup) -> None:
    """:func:`check_ends` of the set-up problem."""
    check_ends(setup.problem, setup.shape, setup.length_scale, setup.body)


def check_ends(p: ReducedProblem, shape: NDArray[np.float64], length: float,
               body: NDArray[np.float64] | None = None) -> None:
    """The start and goal poses are fixed: a violation there is plain infeasibility
    (an :class:`InfeasibleError` naming the constraint, and the carried ``body`` when
    it is what does not fit, see :func:`end_pose_error`)."""
    f = p.formation
    poses = {"start": (0, f.start_centroid, 0.0),
             "goal": (p.steps, f.goal_centroid, p.heading_change)}
    geometric = [c for c in p.constraints if isinstance(c, GEOMETRIC)]
    for name, (node, c, th) in poses.items():
        pts = c + shape @ rotation_matrix(np.asarray(th)).T
        for con in geometric:
            if isinstance(con, Corridor):
                region = con.regions[0 if name == "start" else -1]
                bad = float(containment_violation(pts, region.array))
                what = f"inside the {'first' if name == 'start' else 'last'} corridor region"
            elif not con.node_mask(p.times)[node]:
                continue
            elif isinstance(con, Region):
                bad = float(containment_violation(pts, con.array))
                what = "inside the region"
            else:
                assert isinstance(con, Obstacle)
                bad = max(0.0, con.clearance - float(separation(pts, con.array)[1]))
                what = "clear of the obstacle"
            if bad > 1e-9 * length:
                area = (region.array if isinstance(con, Corridor) else
                        con.array if isinstance(con, Region) else None)
                raise end_pose_error(name, what, bad, con, f.offsets, c, th, body,
                                     1e-9 * length, area)
    for con in geometric:
        if not isinstance(con, Corridor):
            continue
        for i in range(len(con.regions) - 1):
            common = intersect_polygons(con.regions[i].array, con.regions[i + 1].array)
            if len(common) < 3:
                raise InfeasibleError(
                    f"Corridor: regions {i} and {i + 1} do not overlap, so the formation "
                    f"cannot pass from one to the next: {con.label()}",
                    constraints=(con.label(),))


def smallest_width(shape: NDArray[np.float64]) -> float:
    """The thinnest width of a convex polygon (0 for a point or a segment)."""
    if len(shape) < 3:
        return 0.0
    normals, _ = halfplanes(shape)
    return float(np.ptp(shape @ normals.T, axis=0).min())


def end_pose_error(name: str, what: str, bad: float, con: Constraint, offsets: NDArray,
                   centroid: NDArray, heading: float, body: NDArray | None, tol: float,
                   area: NDArray | None = None) -> InfeasibleError:
    """The error for an end pose that breaks ``con`` by ``bad`` (an obstacle, or the
    polygon ``area`` to stay inside): when the agents alone (the hull of their
    positions) would meet it, the carried body is what does not, and the message says
    so with the body's vertices as given (start frame)."""
    message = f"the {name} pose is not {what} (by {bad:.3g} m)"
    if body is not None:
        th = float(heading)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        agents = centroid + body_hull(offsets) @ rot.T
        if isinstance(con, Obstacle):
            alone = max(0.0, con.clearance - float(separation(agents, con.array)[1]))
        else:
            assert area is not None
            alone = float(containment_violation(agents, area))
        if alone <= tol:
            message = (f"the carried body is not {what} at the {name} pose (by {bad:.3g} m; "
                       f"the agents alone are): body {np.round(body, 9).tolist()} "
                       f"(start-frame coordinates)")
    return InfeasibleError(f"{message}: {con.label()}", constraints=(con.label(),))


def narrow_gaps(setup: Setup) -> list[str]:
    """Pairs of obstacles closer together than the body's thinnest width (a hint for
    an infeasibility message)."""
    width = smallest_width(setup.shape)
    obstacles = [c for c in setup.geometric if isinstance(c, Obstacle)]
    out = []
    for i, a in enumerate(obstacles):
        for b in obstacles[i + 1:]:
            gap = float(separation(a.array, b.array)[1])
            if 0.0 < gap < width + a.clearance + b.clearance:
                out.append(f"the gap between {a.label()} and {b.label()} is {gap:.4g} m, "
                           f"narrower than the body's thinnest width {width:.4g} m plus "
                           f"clearances")
    return out


def straight_route(setup: Setup) -> tuple[NDArray, NDArray]:
    p, f = setup.problem, setup.problem.formation
    s = (p.times / p.duration)[:, None]
    return (1.0 - s) * f.start_centroid + s * f.goal_centroid, s[:, 0] * p.heading_change


def corridor_route(setup: Setup) -> tuple[tuple[NDArray, NDArray], list[list[int]]]:
    """Centroid on the polyline start → overlap centroids → goal at constant speed
    (heading at constant rate), and the switch nodes where it passes each overlap."""
    p, f = setup.problem, setup.problem.formation
    K = p.steps
    corridors = setup.corridors
    points = [f.start_centroid]
    marks: list[list[int]] = []
    for con in corridors:
        ids = []
        for i in range(len(con.regions) - 1):
            common = intersect_polygons(con.regions[i].array, con.regions[i + 1].array)
            points.append(common.mean(axis=0))
            ids.append(len(points) - 1)
        marks.append(ids)
    points.append(f.goal_centroid)
    pts = np.array(points)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1] if arc[-1] > 0 else 1.0
    s = p.times / p.duration * total
    centroid = np.stack([np.interp(s, arc, pts[:, a]) for a in range(2)], axis=1)
    heading = p.times / p.duration * p.heading_change
    switches = []
    for ids in marks:
        nodes = [int(np.clip(round(arc[j] / total * K), 1, K - 1)) for j in ids]
        switches.append(list(np.maximum.accumulate(nodes)) if nodes else [])
    return (centroid, heading), switches


def initial_route(setup: Setup, initial: Any) -> tuple[NDArray, NDArray]:
    K = setup.problem.steps
    if isinstance(initial, Plan):
        c, th = initial.centroid, initial.heading
    else:
        try:
            c, th = (np.asarray(a, dtype=float) for a in initial)
        except (TypeError, ValueError):
            raise FormqpError("initial: expected a Plan or a pair (centroid (K+1, 2), "
                              "heading (K+1,))") from None
    if c.shape != (K + 1, 2) or th.shape != (K + 1,):
        raise FormqpError(f"initial: expected centroid shape ({K + 1}, 2) and heading shape "
                          f"({K + 1},), got {c.shape} and {th.shape}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(th))):
        raise FormqpError("initial: the route has non-finite values")
    return c.copy(), th.copy()


