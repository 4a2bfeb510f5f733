r"""Obstacles, regions and corridors: a conservative single QP, or exact sequential
convex programming (SCP) whose every step is a QP on the usual backends.

The protected shape
    Every agent and the carried body stay inside the convex hull ``B`` of the
    agents and of the body polygon, whose vertices in the body frame are ``b_j``.
    A vertex moves as ``p_j(t) = c(t) + R(θ(t)) b_j``. Keeping every vertex on one
    side of a line keeps all of ``B`` there.

Between nodes
    On an interval the centroid moves straight and the heading turns at a constant
    rate by ``φ_k = θ_{k+1} − θ_k``, so a vertex strays from the chord between its
    two node positions by at most ``|b_j| (1 − cos(φ_k / 2))`` (the arc's sagitta,
    :func:`formqp.regions.sagitta`). Every half-plane condition is therefore imposed
    at both ends of each interval, on the same line, with that margin added:

    .. math:: u \cdot p_j(t_k) + |b_j| (1 - \cos(φ_k/2)) \le γ, \quad k \in \{i, i+1\},

    which is sufficient for the whole swept shape, not only the nodes. A region gives
    one such line per edge; an obstacle one line per interval, touching the obstacle
    (``γ = −max_o u·o − clearance`` in the form above).

Exact mode (SCP)
    Start from the unconstrained optimum (or a given route; a corridor starts on the
    route through the overlaps of its regions). For every interval and obstacle a
    separating line starts as the direction between the obstacle and the hull of the
    shape at the interval's two ends (closest-point direction when apart; when they
    overlap, the direction from the obstacle's centroid to the shape's, which
    neighbouring intervals share). At each step linearise the rotation and
    the sagitta about the current headings, and each line's angle too: the lines turn
    with the poses, within their own trust region, as they do in the joint problem
    (:mod:`formqp.nonconvex_baseline`); a fixed line only lets the shape slide along it.
    Bound the heading change by a trust region ``|θ_k − θ̄_k| <= Δ``; give the
    linearised rows of each line on each interval one shared slack ``s >= 0`` with an
    exact penalty ``μ Σ s`` (so every step is feasible, whatever the iterate; the true
    penalty is then the sum over lines of their largest violation); and solve the QP.
    The step is accepted when the true penalised cost falls by at least a tenth of what
    the QP predicted. A rejected step is tried once more through a second-order
    correction (one step on the turned lines from the trial point, since their small
    linearisation error times μ can outweigh the gain), then with the linearisation's
    remainder bounds added to every row (2-D cones: ``|b| δ²/2`` for the rotation,
    ``|b| (Δφ)²/8`` for the sagitta, and for the lines' turn and its product with the
    centroid's move), which make each row a majorant of the true one, so a retry with
    zero slack is truly feasible. The lines' trust region halves at each rejection, the
    headings' only when the bounded retry fails too; both grow on good steps that reach
    them. After each step every line is kept as turned or picked afresh from the
    geometry, whichever the iterate violates less. A run ends once the steps have
    converged *and* the true constraints hold on the recovered paths, checked densely
    between nodes by :mod:`formqp.checks`. When the steps settle while the rows still
    violate, no nearby plan meets the constraints: that is reported as infeasible.

Line patterns
    Which interval's chord wraps round an obstacle's corner is a discrete choice
    the steps cannot change (the wrap is where a line through the corner is
    active), and each choice has its own local optimum, apart by a fraction of a
    percent. After the first converged plan each obstacle's lines are shifted one
    interval later and earlier, a run of at most ``SHIFT_STEPS`` steps starts from
    the plan with those lines, and a plan cheaper by more than ``SHIFT_GAIN``
    (relative) replaces the best; this repeats until no shift helps.

Conservative mode (one QP)
    The shape lies in the disc of radius ``ρ_B = max_j |b_j|`` about the centroid
    whatever the heading, so a region becomes the region shrunk by ``ρ_B`` and an
    obstacle a half-plane for the centroid pushed out by ``ρ_B + clearance``: both
    linear in ``c`` and exact between nodes, as the centroid moves straight. The
    obstacle's line is fixed once, from the unconstrained optimum (or given route):
    per interval, the separating direction between the obstacle and the centroid's
    segment, placed to touch the obstacle. Exact for round formations, cautious for
    long ones.

Corridors
    Each interval is assigned to one region, in order; a node between two intervals
    of different regions lies in both. The switch nodes start where the route
    through the overlaps passes each overlap's centroid, and are then improved by a
    pattern search: move one switch by one node, re-solve (a few warm-started SCP
    steps, or one QP in conservative mode), keep the move while the cost falls.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..errors import ConvergenceError, FormqpError, InfeasibleError, SolverError
from ..geometry import (
    body_hull,
    containment_violation,
    halfplanes,
    hull_separation,
    intersect_polygons,
    rotation_matrix,
    sagitta,
    separation,
)
from ..model.constraints import Constraint
from ..model.problem import ReducedProblem
from ..model.regions import Corridor, Obstacle, Region, validate_body
from ..qp.assembly import QP, assemble
from ..recovery.checks import geometric_violations
from ..recovery.info import SCPInfo
from ..recovery.plan import Plan
from ..recovery.trajectory import Trajectory
from ..solvers import accepts, get_solver
from ..solvers.base import Solution, Status

__all__ = ["GEOMETRIC", "MODES", "STEP_SETTINGS", "plan_geometric"]

#: Constraint types handled here rather than by :func:`formqp.qp.assemble`.
GEOMETRIC = (Region, Corridor, Obstacle)
MODES = ("exact", "conservative")

#: Backend settings of every convex step, under the user's own: OSQP's default
#: iteration limit stops it long before the tight steps near convergence are solved.
STEP_SETTINGS: dict[str, dict[str, Any]] = {"osqp": {"max_iter": 1_000_000}}
#: Convex steps allowed for one SCP run, and in total with the corridor and
#: line-pattern searches.
MAX_STEPS = 150
MAX_TOTAL_STEPS = 400
#: Initial, largest and smallest heading trust region (radians).
TRUST_START, TRUST_MAX, TRUST_MIN = 0.5, math.pi / 2, 1e-7
#: Initial and largest trust region of the obstacle lines' angles (radians).
LINE_TRUST_START, LINE_TRUST_MAX = 0.03, 0.5
#: Step acceptance and trust-region thresholds on actual / predicted decrease.
ACCEPT, SHRINK, GROW = 0.1, 0.25, 0.75
#: Convex steps allowed for one shifted line pattern, and the relative saving that
#: makes it the new best plan (smaller ones are within the convergence tolerance).
SHIFT_STEPS, SHIFT_GAIN = 15, 1e-5
#: Convergence: predicted decrease below this, relative to the cost scale.
STATIONARY_TOL = 1e-6
#: Rows are tightened by this back-off (relative to the length scale) so that the
#: last step's linearisation error cannot show up as a violation; the dense check
#: accepts violations up to the tolerance below.
BACKOFF = 1e-7
FEASIBLE_TOL = 1e-9
#: The steps count as settled at a violation when, over this many accepted steps, the
#: total violation fell by less than this fraction.
STALL_STEPS, STALL_DROP = 10, 1e-3


#: Logs one INFO line per convex step (``formqp plan`` shows them; ``--quiet`` hides them).
LOG = logging.getLogger("formqp.obstacles")

# --------------------------------------------------------------------------------------
# Half-plane rows: u·(c_k + R(θ_k) b) + |b| sag(θ_{i+1} − θ_i) <= γ
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Rows:
    node: NDArray[np.int64]
    interval: NDArray[np.int64]      # −1: no sagitta margin (an isolated node)
    offset: NDArray[np.float64]      # (R, 2): b
    normal: NDArray[np.float64]      # (R, 2): u
    bound: NDArray[np.float64]       # γ
    owner: NDArray[np.int64]         # index into the constraint labels
    line: NDArray[np.int64]          # index into the obstacle lines; −1: a region edge
    group: NDArray[np.int64]         # rows of one line on one interval share a slack

    @property
    def size(self) -> int:
        return int(self.node.size)

    @property
    def groups(self) -> int:
        return int(self.group.max(initial=-1)) + 1

    def violation(self, centroid: NDArray, heading: NDArray) -> float:
        """The penalised violation: per group, its rows' largest, summed."""
        worst = np.zeros(self.groups)
        np.maximum.at(worst, self.group, self.value(centroid, heading))
        return float(worst.sum())

    def value(self, centroid: NDArray, heading: NDArray) -> NDArray[np.float64]:
        """True left side minus γ (> 0: violated)."""
        rot = rotation_matrix(heading[self.node])
        p = centroid[self.node] + np.einsum("rab,rb->ra", rot, self.offset)
        out = np.einsum("ra,ra->r", self.normal, p) - self.bound
        has = self.interval >= 0
        i = self.interval[has]
        out[has] += np.linalg.norm(self.offset[has], axis=1) * sagitta(heading[i + 1]
                                                                       - heading[i])
        return out


def _concat(parts: Sequence[_Rows]) -> _Rows:
    if not parts:
        return _Rows(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)),
                     np.zeros(0), np.zeros(0, int), np.zeros(0, int), np.zeros(0, int))
    first = np.cumsum([0] + [p.groups for p in parts[:-1]])
    node, interval, offset, normal, bound, owner, line = (
        np.concatenate([getattr(p, f) for p in parts])
        for f in ("node", "interval", "offset", "normal", "bound", "owner", "line"))
    group = np.concatenate([p.group + g for p, g in zip(parts, first, strict=True)])
    return _Rows(node, interval, offset, normal, bound, owner, line, group)


@dataclass(frozen=True)
class _Lines:
    """The separating lines of obstacles, one per obstacle and interval (or lone node).

    Line ℓ has unit normal ``n(ψ_ℓ) = (cos ψ_ℓ, sin ψ_ℓ)``, pointing from the
    obstacle to the shape, and touches the obstacle pushed out by its clearance: the
    shape must satisfy ``n·p >= max_o n·o + clearance``.
    """

    angle: NDArray[np.float64]       # (L,) ψ
    ref: NDArray[np.float64]         # (L, 2) a point of the obstacle (its centroid)
    verts: NDArray[np.float64]       # (L, V, 2) obstacle vertices relative to ref
    clearance: NDArray[np.float64]   # (L,)
    interval: NDArray[np.int64]      # (L,) the line's interval, or −(k+1) for node k alone
    obstacle: NDArray[np.int64]      # (L,) which obstacle (0, 1, … in constraint order)

    @property
    def size(self) -> int:
        return int(self.angle.size)

    def normal(self) -> NDArray[np.float64]:
        return np.stack([np.cos(self.angle), np.sin(self.angle)], axis=1)

    def support(self) -> NDArray[np.float64]:
        """``max_o n·(o − ref)`` per line."""
        return np.einsum("la,lva->lv", self.normal(), self.verts).max(axis=1, initial=-np.inf)

    def turned(self, angle: NDArray[np.float64]) -> _Lines:
        return _Lines(angle, self.ref, self.verts, self.clearance, self.interval,
                      self.obstacle)

    def shifted(self, obstacle: int, by: int) -> NDArray[np.float64]:
        """Angles with the lines of one obstacle moved ``by`` intervals later: each
        interval takes the angle of the one ``by`` before it (the first or last
        repeated at the ends)."""
        angle = self.angle.copy()
        pick = np.flatnonzero((self.obstacle == obstacle) & (self.interval >= 0))
        order = pick[np.argsort(self.interval[pick])]
        source = np.clip(np.arange(order.size) - by, 0, max(order.size - 1, 0))
        angle[order] = self.angle[order[source]]
        return angle

    def apply(self, rows: _Rows) -> _Rows:
        """``rows`` with every obstacle row on these lines."""
        on = np.flatnonzero(rows.line >= 0)
        line = rows.line[on]
        n = self.normal()
        normal, bound = rows.normal.copy(), rows.bound.copy()
        normal[on] = -n[line]
        bound[on] = -(np.einsum("la,la->l", n, self.ref) + self.support()
                      + self.clearance)[line]
        return _Rows(rows.node, rows.interval, rows.offset, normal, bound, rows.owner,
                     rows.line, rows.group)

    def violation(self, rows: _Rows, centroid: NDArray, heading: NDArray) -> NDArray:
        """Per line, the largest true violation of its rows (as in the penalty)."""
        on = rows.line >= 0
        worst = np.zeros(self.size)
        np.maximum.at(worst, rows.line[on], self.apply(rows).value(centroid, heading)[on])
        return worst


def _expand(intervals: NDArray, normals: NDArray, bounds: NDArray, owner: int,
            offsets: NDArray, first_line: int = -1) -> _Rows:
    """Rows for lines (one per entry of ``intervals``) at both interval ends and every
    vertex; ``intervals`` may hold −(k+1) for a line at node k alone. With
    ``first_line`` the lines are obstacle lines ``first_line, first_line + 1, …``."""
    m = offsets.shape[0]
    alone = intervals < 0
    nodes = np.stack([np.where(alone, -intervals - 1, intervals),
                      np.where(alone, -intervals - 1, intervals + 1)], axis=1)  # (L, 2)
    ends = 1 + (~alone)                                                        # 1 or 2
    keep = np.arange(2)[None, :] < ends[:, None]                               # (L, 2)
    line = np.repeat(np.arange(intervals.size), 2)[keep.ravel()]
    node = nodes.ravel()[keep.ravel()]
    node, line = np.repeat(node, m), np.repeat(line, m)
    vert = np.tile(np.arange(m), node.size // m)
    return _Rows(node=node, interval=np.where(alone[line], -1, intervals[line]),
                 offset=offsets[vert], normal=normals[line], bound=bounds[line],
                 owner=np.full(node.size, owner),
                 line=line + first_line if first_line >= 0 else np.full(node.size, -1),
                 group=line)


def _window(con: Constraint, times: NDArray) -> tuple[NDArray, NDArray]:
    """Intervals overlapping the window (so the whole of each is constrained) and the
    window's nodes that no such interval covers, as −(k+1)."""
    lo, hi = con.window(float(times[-1]))
    slack = 1e-9 * float(times[-1])
    intervals = np.flatnonzero((times[:-1] < hi - slack) & (times[1:] > lo + slack))
    nodes = np.flatnonzero(con.node_mask(times))
    covered = np.zeros(times.size, bool)
    covered[intervals] = covered[intervals + 1] = True
    return intervals, -(nodes[~covered[nodes]] + 1)


# --------------------------------------------------------------------------------------
# The problem with its geometry
# --------------------------------------------------------------------------------------


@dataclass
class _Setup:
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

    @property
    def geometric(self) -> list[Constraint]:
        return [c for c in self.problem.constraints if isinstance(c, GEOMETRIC)]

    @property
    def corridors(self) -> list[Corridor]:
        return [c for c in self.problem.constraints if isinstance(c, Corridor)]

    @property
    def radius(self) -> float:
        return float(np.linalg.norm(self.shape, axis=1).max())

    def run_qp(self, qp: QP) -> Solution:
        solution = self.solve(qp, **self.settings)
        self.qp_time += solution.setup_time + solution.solve_time
        self.steps += 1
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
                    scp=info)

    def dense_violation(self, centroid: NDArray, heading: NDArray) -> tuple[float, str]:
        """Largest true violation of the geometric constraints on the recovered paths."""
        p = self.problem
        viol = geometric_violations(Trajectory(p.formation, p.times, centroid, heading,
                                               p.constraints, self.body))
        if not viol:
            return 0.0, ""
        worst = max(viol, key=lambda k: viol[k])
        return viol[worst], worst


def _setup(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
           body: ArrayLike | None) -> _Setup:
    f = problem.formation
    solve = get_solver(solver)
    if "matrices" not in accepts(solver):
        raise SolverError(f"{solver}: this backend models the problem again from the "
                          "constraint objects and has no model of regions, corridors or "
                          "obstacles; use 'clarabel' or 'osqp'")
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    base = assemble(ReducedProblem(formation=f, times=problem.times,
                                   heading_change=problem.heading_change,
                                   constraints=standard))
    body_arr = None if body is None else validate_body(body)
    shape = body_hull(f.offsets, body_arr, f.start_centroid)
    length = max(1e-3, float(np.linalg.norm(f.goal_centroid - f.start_centroid)),
                 float(np.linalg.norm(shape, axis=1).max()))
    turn = problem.heading_change
    cost = (f.mass * length**2 + f.inertia * max(turn * turn, 1.0)) / (2.0 * problem.duration)
    labels = {}
    all_labels = list(base.labels)
    for con in problem.constraints:
        if isinstance(con, GEOMETRIC):
            labels[id(con)] = len(all_labels)
            all_labels.append(con.label())
    base = QP(P=base.P, q=base.q, A=base.A, l=base.l, u=base.u, G=base.G, g=base.g, H=base.H,
              eta=base.eta, row_owner=base.row_owner, cone_owner=base.cone_owner,
              labels=tuple(all_labels), index=base.index, problem=problem)
    return _Setup(problem=problem, base=base, shape=shape, body=body_arr, labels=labels,
                  solve=solve, settings={**STEP_SETTINGS.get(solver, {}), **(settings or {})},
                  cost_scale=cost, length_scale=length)


def _shape_at(setup: _Setup, centroid: NDArray, heading: NDArray) -> NDArray[np.float64]:
    """World vertices of the protected shape at poses: (..., m, 2)."""
    return centroid[..., None, :] + np.einsum("...ab,mb->...ma", rotation_matrix(heading),
                                              setup.shape)


def _check_ends(setup: _Setup) -> None:
    """The start and goal poses are fixed: a violation there is plain infeasibility."""
    p, f = setup.problem, setup.problem.formation
    poses = {"start": (0, f.start_centroid, 0.0),
             "goal": (p.steps, f.goal_centroid, p.heading_change)}
    for name, (node, c, th) in poses.items():
        pts = _shape_at(setup, c, np.asarray(th))
        for con in setup.geometric:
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
            if bad > 1e-9 * setup.length_scale:
                raise InfeasibleError(
                    f"the {name} pose is not {what} (by {bad:.3g} m): {con.label()}",
                    constraints=(con.label(),))
    for con in setup.corridors:
        for i in range(len(con.regions) - 1):
            common = intersect_polygons(con.regions[i].array, con.regions[i + 1].array)
            if len(common) < 3:
                raise InfeasibleError(
                    f"Corridor: regions {i} and {i + 1} do not overlap, so the formation "
                    f"cannot pass from one to the next: {con.label()}",
                    constraints=(con.label(),))


def _narrow_gaps(setup: _Setup) -> list[str]:
    """Pairs of obstacles closer together than the body's thinnest width (a hint for
    an infeasibility message)."""
    shape = setup.shape
    if len(shape) >= 3:
        normals, _ = halfplanes(shape)
        width = float(np.ptp(shape @ normals.T, axis=0).min())
    else:
        width = 0.0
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


# --------------------------------------------------------------------------------------
# Rows of each constraint
# --------------------------------------------------------------------------------------


def _obstacle_lines(setup: _Setup, con: Obstacle, centroid: NDArray, heading: NDArray,
                    intervals: NDArray, conservative: bool) -> tuple[NDArray, NDArray]:
    """Per line (interval, or −(k+1) for node k alone): normal u and bound γ, with the
    line touching the obstacle and the shape required on its far side."""
    obst = con.array
    normals = np.empty((intervals.size, 2))
    for alone in (False, True):
        pick = np.flatnonzero((intervals < 0) == alone)
        if not pick.size:
            continue
        ids = intervals[pick]
        ends = (-ids - 1)[:, None] if alone else np.stack([ids, ids + 1], axis=1)
        if conservative:
            pts = centroid[ends]                                             # (L, e, 2)
        else:
            pts = _shape_at(setup, centroid[ends], heading[ends]).reshape(ids.size, -1, 2)
        normal, gap = hull_separation(pts, obst)
        inside = np.flatnonzero(gap < 0)
        if inside.size and not conservative:
            # Overlapping: push away from the obstacle's centroid. The axis of least
            # penetration can flip between neighbouring intervals and leave the
            # path wedged across the obstacle.
            away = pts[inside].mean(axis=1) - obst.mean(axis=0)
            size = np.linalg.norm(away, axis=1, keepdims=True)
            normal[inside] = np.where(size > 0, away / np.maximum(size, 1e-300),
                                      normal[inside])
        normals[pick] = normal
    support = (obst @ normals.T).max(axis=0)
    return -normals, -(support + con.clearance)


def _rows(setup: _Setup, centroid: NDArray, heading: NDArray, switches: Sequence[Sequence[int]],
          conservative: bool) -> tuple[_Rows, _Lines]:
    """All geometric rows at the current iterate, and the obstacles' lines (picked
    from it)."""
    times = setup.problem.times
    K = setup.problem.steps
    offsets = np.zeros((1, 2)) if conservative else setup.shape
    shrink = setup.radius if conservative else 0.0
    parts = []
    angles, refs, verts, clearances, where, which = [], [], [], [], [], []
    n_lines = 0
    corridor_no = 0
    for con in setup.geometric:
        owner = setup.labels[id(con)]
        if isinstance(con, Obstacle):
            lines, alone = _window(con, times)
            ids = np.concatenate([lines, alone])
            normals, bounds = _obstacle_lines(setup, con, centroid, heading, ids, conservative)
            parts.append(_expand(ids, normals, bounds - shrink, owner, offsets, n_lines))
            n_lines += ids.size
            ref = con.array.mean(axis=0)
            angles.append(np.arctan2(-normals[:, 1], -normals[:, 0]))
            refs.append(np.tile(ref, (ids.size, 1)))
            verts.append((con.array - ref, ids.size))
            clearances.append(np.full(ids.size, con.clearance))
            where.append(ids)
            which.append(np.full(ids.size, len(where) - 1))
            continue
        if isinstance(con, Region):
            lines, alone = _window(con, times)
            polys = [(np.concatenate([lines, alone]), con.array)]
        else:
            assert isinstance(con, Corridor)
            edges = [0, *switches[corridor_no], K]
            corridor_no += 1
            polys = [(np.arange(edges[r], edges[r + 1]), region.array)
                     for r, region in enumerate(con.regions)]
        for ids, poly in polys:
            if not ids.size:
                continue
            n, beta = halfplanes(poly)
            parts.append(_expand(np.repeat(ids, len(beta)), np.tile(n, (ids.size, 1)),
                                 np.tile(beta, ids.size) - shrink, owner, offsets))
    # Obstacles with fewer vertices repeat their first one, which changes no maximum.
    most = max((len(v) for v, _ in verts), default=1)
    padded = [np.tile(np.concatenate([v, np.repeat(v[:1], most - len(v), axis=0)]), (m, 1, 1))
              for v, m in verts]
    lines_of = _Lines(np.concatenate(angles) if angles else np.zeros(0),
                      np.concatenate(refs) if refs else np.zeros((0, 2)),
                      np.concatenate(padded) if padded else np.zeros((0, most, 2)),
                      np.concatenate(clearances) if clearances else np.zeros(0),
                      np.concatenate(where) if where else np.zeros(0, int),
                      np.concatenate(which) if which else np.zeros(0, int))
    return _concat(parts), lines_of


# --------------------------------------------------------------------------------------
# The QP of one step
# --------------------------------------------------------------------------------------


def _step_qp(setup: _Setup, rows: _Rows, centroid: NDArray, heading: NDArray,
             trust: float | None, penalty: float, remainder: float = 1.0,
             lines: _Lines | None = None, line_trust: float = 0.0) -> QP:
    """The base QP plus the rows linearised about (centroid, heading).

    With ``trust`` (exact mode) the QP vector is ``(z, q, w, e, f, ξ, β, s)``: 2-D
    cones ``q_k >= (θ_k − θ̄_k)²`` per node and ``w_i >= (φ_i − φ̄_i)²`` per
    interval, the heading trust region ``|θ_k − θ̄_k| <= Δ``, and one slack
    ``s_g >= 0`` per group of rows (one line or region edge on one interval, at both
    ends and every vertex), penalised by ``penalty · s_g``.

    With ``lines`` and ``line_trust > 0``, each obstacle line turns too: its angle
    ``ψ_ℓ = ξ_ℓ / L`` (L the length scale) has its own trust region
    ``|ψ_ℓ − ψ̄_ℓ| <= line_trust``, its offset ``β_ℓ`` (from the obstacle's centroid
    ``o_c``) is free, and the rows ``n(ψ)·(o − o_c) <= β_ℓ`` for every obstacle
    vertex and ``n(ψ)·(p − o_c) >= β_ℓ + clearance`` for the shape are both
    linearised in ψ as well.

    With ``remainder > 0`` each row carries the bounds that make it a majorant of
    the true row for any step (``e_ℓ >= δ_ℓ²`` for the line's turn δ, and
    ``f_k >= (Δc_k)²`` per axis for the centroid's move, when the lines turn):

    * rotation: ``|u·(R(θ)b − R(θ̄)b − ε J R(θ̄)b)| <= |b| ε²/2``, so ``+ |b| q_k / 2``
      on a fixed line; on a turning one it is a function of ``θ − ψ``, so
      ``+ |b| (q_k + e_ℓ)``;
    * sagitta: its second derivative is at most 1/4, so ``+ |b| w_i / 8``;
    * the line's turn: ``+ |c̄_k − o_c| e_ℓ / 2`` for the centroid's side, and
      ``|(n(ψ) − n̄)·Δc| <= (L e_ℓ + |Δc|² / L) / 2`` for the product of the two
      moves; ``+ |o − o_c| e_ℓ / 2`` on the obstacle's rows.

    A step with zero slack therefore meets the true rows, not only their
    linearisation, and the bounds vanish as the steps shrink.
    """
    base, index = setup.base, setup.base.index
    K = setup.problem.steps
    n0 = base.n
    R = rows.size
    nrm = np.linalg.norm(rows.offset, axis=1)
    th = heading[rows.node]
    rb = np.einsum("rab,rb->ra", rotation_matrix(th), rows.offset)
    grad = np.einsum("ra,ra->r", rows.normal, np.stack([-rb[:, 1], rb[:, 0]], axis=1))
    rhs = rows.bound - np.einsum("ra,ra->r", rows.normal, rb) + grad * th
    rhs -= BACKOFF * setup.length_scale
    exact = trust is not None
    # The remainder cones are only needed while the bounds are on.
    bounded = exact and remainder > 0.0
    turning = exact and lines is not None and lines.size > 0 and line_trust > 0.0
    nq, nw = (K + 1, K) if bounded else (0, 0)
    nl = lines.size if turning and lines is not None else 0
    ne, nf = (nl, 2 * (K + 1)) if bounded and turning else (0, 0)
    ns = rows.groups if exact else 0
    q_col, w_col, e_col = n0, n0 + nq, n0 + nq + nw
    f_col = e_col + ne
    xi_col = f_col + nf
    beta_col, s_col = xi_col + nl, xi_col + 2 * nl
    n = s_col + ns
    r_idx = [np.arange(R)] * 3
    c_idx = [index.centroid[rows.node, 0], index.centroid[rows.node, 1], index.heading[rows.node]]
    vals = [rows.normal[:, 0], rows.normal[:, 1], grad]
    extra: list[tuple[sp.csr_matrix, NDArray, NDArray, int]] = []
    # Rotated cones v >= d², d = d_rows z + d_off, for the remainder bounds.
    squares: list[tuple[sp.csr_matrix, NDArray, NDArray]] = []
    if turning:
        assert lines is not None and trust is not None
        L = setup.length_scale
        on = np.flatnonzero(rows.line >= 0)
        line = rows.line[on]
        nbar = lines.normal()
        perp = np.stack([-nbar[:, 1], nbar[:, 0]], axis=1)
        # u·p with u = −n(ψ): d/dψ = −n⊥·p; the offset now comes in as β_ℓ, not as
        # the support of the current line.
        rel = centroid[rows.node[on]] + rb[on] - lines.ref[line]
        g_psi = -np.einsum("ra,ra->r", perp[line], rel) / L
        rhs[on] += lines.support()[line] + g_psi * L * lines.angle[line]
        r_idx += [on, on]
        c_idx += [xi_col + line, beta_col + line]
        vals += [g_psi, np.ones(on.size)]
        # n(ψ)·(o − o_c) <= β_ℓ, linearised: n̄·v + (ψ − ψ̄) n̄⊥·v <= β_ℓ.
        V = lines.verts.shape[1]
        ell = np.repeat(np.arange(nl), V)
        v = lines.verts.reshape(-1, 2)
        dv = np.einsum("ra,ra->r", perp[ell], v)
        t_idx = [np.arange(ell.size)] * 2
        t_col = [xi_col + ell, beta_col + ell]
        t_val = [dv / L, -np.ones(ell.size)]
        if bounded:
            # Remainders with δ = ψ − ψ̄ (e_ℓ >= δ²), ε = θ_k − θ̄_k (q_k >= ε²) and
            # Δc = c_k − c̄_k (f_k >= Δc² per axis), for τ = L:
            #   −n(ψ)·(c̄ − o_c): |c̄ − o_c| δ²/2;   −(n(ψ) − n̄)·Δc: (τ δ² + |Δc|²/τ)/2;
            #   −n(ψ)·R(θ)b, a function of θ − ψ: |b| (ε − δ)²/2 <= |b| (ε² + δ²);
            #   n(ψ)·(o − o_c): |o − o_c| δ²/2.
            far = np.linalg.norm(centroid[rows.node[on]] - lines.ref[line], axis=1)
            node = rows.node[on]
            r_idx += [on, on, on, on]
            c_idx += [e_col + line, q_col + node, f_col + 2 * node, f_col + 2 * node + 1]
            vals += [remainder * (0.5 * far + 0.5 * L + nrm[on]), 0.5 * remainder * nrm[on],
                     np.full(on.size, 0.5 * remainder / L), np.full(on.size, 0.5 * remainder / L)]
            t_idx.append(np.arange(ell.size))
            t_col.append(e_col + ell)
            t_val.append(0.5 * remainder * np.linalg.norm(v, axis=1))
            lk = np.arange(nl)
            squares.append((sp.csr_matrix((np.full(nl, 1.0 / L), (lk, xi_col + lk)),
                                          shape=(nl, n)), -lines.angle, e_col + lk))
            k2 = np.arange(2 * (K + 1))
            squares.append((sp.csr_matrix((np.ones(k2.size), (k2, index.centroid.ravel())),
                                          shape=(k2.size, n)), -centroid.ravel(), f_col + k2))
        tilt = sp.csr_matrix((np.concatenate(t_val), (np.concatenate(t_idx),
                                                      np.concatenate(t_col))),
                             shape=(ell.size, n))
        extra.append((tilt, np.full(ell.size, -np.inf),
                      dv * lines.angle[ell] - np.einsum("ra,ra->r", nbar[ell], v), 0))
        turn = sp.csr_matrix((np.ones(nl), (np.arange(nl), xi_col + np.arange(nl))),
                             shape=(nl, n))
        extra.append((turn, L * (lines.angle - line_trust), L * (lines.angle + line_trust), 1))
    has = np.flatnonzero(rows.interval >= 0)
    i = rows.interval[has]
    phi = heading[i + 1] - heading[i]
    slope = nrm[has] * 0.5 * np.sin(0.5 * phi)
    rhs[has] -= nrm[has] * sagitta(phi) - slope * phi
    r_idx += [has, has]
    c_idx += [index.heading[i + 1], index.heading[i]]
    vals += [slope, -slope]
    if exact:
        r_idx += [np.arange(R)]
        c_idx += [s_col + rows.group]
        vals += [-np.ones(R)]
    if bounded:
        r_idx += [np.arange(R), has]
        c_idx += [q_col + rows.node, w_col + i]
        vals += [0.5 * remainder * nrm, 0.125 * remainder * nrm[has]]
    labels = list(base.labels)
    blocks = [sp.hstack([base.A, sp.csr_matrix((base.A.shape[0], n - n0))]),
              sp.csr_matrix((np.concatenate(vals),
                             (np.concatenate(r_idx), np.concatenate(c_idx))), shape=(R, n))]
    lower = [base.l, np.full(R, -np.inf)]
    upper = [base.u, rhs]
    owner = [base.row_owner, rows.owner]
    G, g, H, eta, cone_owner = (sp.hstack([base.G, sp.csr_matrix((base.G.shape[0], n - n0))]),
                                base.g, sp.hstack([base.H, sp.csr_matrix((base.H.shape[0],
                                                                          n - n0))]),
                                base.eta, base.cone_owner)
    if exact:
        assert trust is not None
        labels += [f"heading trust region ±{trust:.3g} rad", "slack >= 0",
                   "remainder bounds of the linearisation"]
        remainder_label = len(labels) - 1
        inner = np.arange(1, K)
        blocks += [sp.csr_matrix((np.ones(inner.size), (np.arange(inner.size),
                                                         index.heading[inner])),
                                 shape=(inner.size, n)),
                   sp.csr_matrix((np.ones(ns), (np.arange(ns), s_col + np.arange(ns))),
                                 shape=(ns, n))]
        lower += [heading[inner] - trust, np.zeros(ns)]
        upper += [heading[inner] + trust, np.full(ns, np.inf)]
        owner += [np.full(inner.size, len(labels) - 3), np.full(ns, len(labels) - 2)]
    if extra:
        labels += ["obstacle lines (linearised)",
                   f"obstacle line trust region ±{line_trust:.3g} rad"]
        for block, lo, hi, which in extra:
            blocks.append(block)
            lower.append(lo)
            upper.append(hi)
            owner.append(np.full(block.shape[0], len(labels) - 2 + which))
    if bounded:
        k = np.arange(K + 1)
        kk = np.arange(K)
        squares.append((sp.csr_matrix((np.ones(K + 1), (k, index.heading)), shape=(K + 1, n)),
                        -heading, q_col + k))
        squares.append((sp.csr_matrix((np.r_[np.ones(K), -np.ones(K)],
                                       (np.r_[kk, kk],
                                        np.r_[index.heading[1:], index.heading[:-1]])),
                                      shape=(K, n)), -np.diff(heading), w_col + kk))
        # Rotated cones v >= d² as |(2d, v − 1)| <= v + 1.
        d_rows = sp.vstack([d for d, _, _ in squares], format="csr")
        d_off = np.concatenate([o for _, o, _ in squares])
        v_col = np.concatenate([c for _, _, c in squares])
        m = v_col.size
        v_rows = sp.csr_matrix((np.ones(m), (np.arange(m), v_col)), shape=(m, n))
        order = np.stack([np.arange(m), m + np.arange(m)], axis=1).ravel()
        G = sp.vstack([G, sp.vstack([2.0 * d_rows, v_rows], format="csr")[order]],
                      format="csc")
        g = np.r_[g, np.r_[2.0 * d_off, np.full(m, -1.0)][order]]
        H = sp.vstack([H, v_rows], format="csc")
        eta = np.r_[eta, np.ones(m)]
        cone_owner = np.r_[cone_owner, np.full(m, remainder_label)]
    P = sp.block_diag([base.P, sp.csc_matrix((n - n0, n - n0))], format="csc")
    return QP(P=P, q=np.concatenate([base.q, np.zeros(s_col - n0), np.full(ns, penalty)]),
              A=sp.vstack(blocks, format="csc"), l=np.concatenate(lower),
              u=np.concatenate(upper), G=sp.csc_matrix(G), g=g, H=sp.csc_matrix(H), eta=eta,
              row_owner=np.concatenate(owner), cone_owner=cone_owner,
              labels=tuple(labels), index=index, problem=setup.problem)


def _cost(setup: _Setup, centroid: NDArray, heading: NDArray) -> float:
    f, h = setup.problem.formation, setup.problem.step
    dc = np.diff(centroid, axis=0)
    return float((f.mass * np.sum(dc * dc) + f.inertia * np.sum(np.diff(heading) ** 2))
                 / (2.0 * h))


def _accepted(setup: _Setup, solution: Solution, what: str) -> NDArray[np.float64]:
    """The QP vector of a usable step, else the matching error."""
    if solution.status is Status.PRIMAL_INFEASIBLE:
        named = solution.infeasible
        raise InfeasibleError(
            f"{what}: the constraints admit no plan ({solution.solver}: "
            f"{solution.native_status}); constraints involved: "
            f"{', '.join(named) or 'not named by the solver'}", constraints=named)
    if solution.x is None or solution.status not in (Status.OPTIMAL, Status.INACCURATE):
        hint = ("; raise its iteration limit in settings"
                if solution.status is Status.MAX_ITERATIONS else "")
        raise SolverError(f"{what}: {solution.solver} returned no usable step: status "
                          f"{solution.status.value} ({solution.native_status}){hint}")
    return solution.x


# --------------------------------------------------------------------------------------
# Modes
# --------------------------------------------------------------------------------------


@dataclass
class _Run:
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    cost: float
    solution: Solution
    converged: bool
    trust: float
    accepted: int
    violation: float
    worst: str
    slack: float
    history: list[float]
    stalled: bool = False            # the steps settled (or could not go on)
    angles: NDArray[np.float64] | None = None   # the obstacle lines at the end


def _conservative(setup: _Setup, lines_from: tuple[NDArray, NDArray],
                  switches: Sequence[Sequence[int]]) -> _Run:
    rows, _ = _rows(setup, *lines_from, switches, conservative=True)
    qp = _step_qp(setup, rows, *lines_from, trust=None, penalty=0.0)
    solution = setup.run_qp(qp)
    x = _accepted(setup, solution, "conservative mode (disc of the body's radius "
                  f"{setup.radius:.4g} m about the centroid; try mode='exact')")
    c, th = qp.unpack(x)
    viol, worst = setup.dense_violation(c, th)
    return _Run(c, th, _cost(setup, c, th), solution, viol <= FEASIBLE_TOL * setup.length_scale,
                math.nan, 1, viol, worst, 0.0, [_cost(setup, c, th)])


def _stalled(violations: Sequence[float], floor: float) -> bool:
    """The last ``STALL_STEPS + 1`` accepted steps all violate by more than ``floor``
    and the violation fell by less than ``STALL_DROP`` (relative) over them."""
    last = violations[-STALL_STEPS - 1:]
    return (len(violations) > STALL_STEPS and min(last) > floor
            and last[0] - last[-1] <= STALL_DROP * last[0])


def _better_lines(setup: _Setup, centroid: NDArray, heading: NDArray,
                  switches: Sequence[Sequence[int]], kept: _Lines) -> tuple[_Rows, _Lines]:
    """Rows at a new iterate, each obstacle line either kept from the step or picked
    afresh from the geometry, whichever the iterate violates less (kept on a tie: a
    line the step turned is where the step wanted it)."""
    rows, fresh = _rows(setup, centroid, heading, switches, conservative=False)
    if not fresh.size:
        return rows, fresh
    keep = kept.violation(rows, centroid, heading) <= fresh.violation(rows, centroid, heading)
    lines = fresh.turned(np.where(keep, kept.angle, fresh.angle))
    return lines.apply(rows), lines


def _exact(setup: _Setup, centroid: NDArray, heading: NDArray,
           switches: Sequence[Sequence[int]], penalty: float, trust: float = TRUST_START,
           max_steps: int = MAX_STEPS, angles: NDArray | None = None) -> _Run:
    """SCP from (centroid, heading) for a fixed corridor assignment; the obstacle
    lines start from ``angles`` if given, else from the geometry of the start."""
    c, th = centroid.copy(), heading.copy()
    rows, lines = _rows(setup, c, th, switches, conservative=False)
    if angles is not None:
        lines = lines.turned(angles)
        rows = lines.apply(rows)
    merit = _cost(setup, c, th) + penalty * rows.violation(c, th)
    tol = STATIONARY_TOL * setup.cost_scale
    history: list[float] = []
    accepted = 0
    solution: Solution | None = None
    slack = math.inf
    remainder = 0.0
    line_trust = LINE_TRUST_START if lines.size else 0.0
    slacks: list[float] = []
    first = setup.steps
    while setup.steps - first < max_steps:
        qp = _step_qp(setup, rows, c, th, trust, penalty, remainder, lines, line_trust)
        step = setup.run_qp(qp)
        x = _accepted(setup, step, "exact mode step")
        c_new, th_new = qp.unpack(x)
        lines_new, rows_new = lines, rows
        if line_trust > 0.0:
            # ξ comes after z, q, w, e and f, and before β and s (see _step_qp).
            xi = x[qp.n - rows.groups - 2 * lines.size:][:lines.size]
            lines_new = lines.turned(xi / setup.length_scale)
            rows_new = lines_new.apply(rows)
        merit_new = (_cost(setup, c_new, th_new)
                     + penalty * rows_new.violation(c_new, th_new))
        predicted = merit - step.objective
        moved = float(np.abs(th_new - th).max(initial=0.0))
        ratio = (merit - merit_new) / predicted if predicted > tol else 1.0
        if line_trust > 0.0 and ratio < ACCEPT and predicted > tol \
                and setup.steps - first < max_steps:
            # Second-order correction: the turned lines' linearisation error, small
            # but times the penalty, can outweigh the gain; one step on the turned
            # lines from the trial point removes it.
            fix = _step_qp(setup, rows_new, c_new, th_new, trust, penalty, 0.0)
            fix_step = setup.run_qp(fix)
            y = _accepted(setup, fix_step, "exact mode step")
            c_fix, th_fix = fix.unpack(y)
            merit_fix = (_cost(setup, c_fix, th_fix)
                         + penalty * rows_new.violation(c_fix, th_fix))
            if (merit - merit_fix) / predicted >= ACCEPT:
                c_new, th_new, step, x, qp = c_fix, th_fix, fix_step, y, fix
                ratio = (merit - merit_fix) / predicted
        if ratio >= ACCEPT:
            if line_trust > 0.0 and ratio > GROW \
                    and np.abs(lines_new.angle - lines.angle).max() >= 0.9 * line_trust:
                line_trust = min(2.0 * line_trust, LINE_TRUST_MAX)
            remainder = 0.0
            c, th, solution = c_new, th_new, step
            accepted += 1
            history.append(_cost(setup, c, th))
            rows, lines = _better_lines(setup, c, th, switches, lines_new)
            # The rows' true violation, not the step's slack: a pessimistic
            # linearisation may need slack where the iterate needs none.
            slack = rows.violation(c, th)
            slacks.append(slack)
            merit = _cost(setup, c, th) + penalty * slack
            if ratio > GROW and moved >= 0.9 * trust:
                trust = min(2.0 * trust, TRUST_MAX)
            elif ratio < SHRINK:
                trust *= 0.5
        elif remainder == 0.0:
            remainder = 1.0
            line_trust *= 0.5
        else:
            trust *= 0.5
            line_trust *= 0.5
        if predicted <= tol or trust < TRUST_MIN:
            viol, worst = setup.dense_violation(c, th)
            if solution is not None and viol <= FEASIBLE_TOL * setup.length_scale:
                return _Run(c, th, _cost(setup, c, th), solution, True, trust, accepted,
                            viol, worst, slack, history, angles=lines.angle)
            if predicted <= tol and slack > 1e-6 * setup.length_scale:
                # A stationary point of the penalised problem that still violates:
                # no nearby plan meets the constraints.
                break
            if trust < TRUST_MIN:
                break
        if _stalled(slacks, 1e-6 * setup.length_scale):
            # The violation has stopped falling: the steps settled where it stays.
            break
    viol, worst = setup.dense_violation(c, th)
    if solution is None:
        solution = step
    settled = predicted <= tol or trust < TRUST_MIN or _stalled(slacks,
                                                                 1e-6 * setup.length_scale)
    return _Run(c, th, _cost(setup, c, th), solution, False, trust, accepted, viol, worst,
                slack, history, stalled=settled, angles=lines.angle)


# --------------------------------------------------------------------------------------
# Initial route and corridor assignment
# --------------------------------------------------------------------------------------


def _straight(setup: _Setup) -> tuple[NDArray, NDArray]:
    p, f = setup.problem, setup.problem.formation
    s = (p.times / p.duration)[:, None]
    return (1.0 - s) * f.start_centroid + s * f.goal_centroid, s[:, 0] * p.heading_change


def _corridor_route(setup: _Setup) -> tuple[tuple[NDArray, NDArray], list[list[int]]]:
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


def _initial(setup: _Setup, initial: Any) -> tuple[NDArray, NDArray]:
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


def _moves(switches: list[list[int]], K: int) -> list[list[list[int]]]:
    """Assignments one switch node away (order kept, inside the horizon)."""
    out = []
    for ci, sw in enumerate(switches):
        for r in range(len(sw)):
            for d in (1, -1):
                new = [list(s) for s in switches]
                new[ci][r] += d
                lo = new[ci][r - 1] if r else 0
                hi = new[ci][r + 1] if r + 1 < len(sw) else K
                if lo <= new[ci][r] <= hi:
                    out.append(new)
    return out


def _region_of_nodes(switches: list[list[int]], K: int) -> tuple[tuple[int, ...], ...]:
    out = []
    for sw in switches:
        region = np.searchsorted(np.asarray(sw, dtype=int), np.arange(K + 1), side="right")
        region[K] = region[K - 1] if K else region[K]
        out.append(tuple(int(r) for r in region))
    return tuple(out)


def plan_geometric(problem: ReducedProblem, solver: str = "clarabel",
                   settings: Mapping[str, Any] | None = None, body: ArrayLike | None = None,
                   mode: str = "exact", initial: Any = None) -> Plan:
    """Plan under :class:`Region`, :class:`Corridor` and :class:`Obstacle` constraints.

    Parameters
    ----------
    problem : ReducedProblem
        The problem with its constraints, geometric and standard.
    solver : str
        A backend that reads the assembled matrices (``"clarabel"`` or ``"osqp"``).
    settings : mapping, optional
        The backend's own settings, for every QP, over :data:`STEP_SETTINGS` (OSQP's
        iteration limit raised to 10⁶).
    body : array_like, shape (M, 2), optional
        Convex polygon of the carried body, in start-frame coordinates. The protected
        shape is the convex hull of it and the agents; without it, of the agents.
    mode : {"exact", "conservative"}
        Sequential convex programming, or one QP with a disc of the shape's radius.
    initial : Plan or (centroid, heading), optional
        Route to start from (its lines, in conservative mode); default the
        unconstrained optimum, or with a corridor the route through the overlaps.

    Returns
    -------
    Plan
        With ``mode``, ``body`` and ``scp`` (an :class:`SCPInfo`) filled in.

    Raises
    ------
    InfeasibleError
        A start or goal pose violates a constraint, corridor regions do not
        overlap, the conservative QP is infeasible, or the exact mode ends at a
        point where the constraints cannot be met (the message says what was tried).
    ConvergenceError
        The exact mode ran out of steps before converging.
    """
    if mode not in MODES:
        raise FormqpError(f"mode: expected 'exact' or 'conservative', got {mode!r}")
    setup = _setup(problem, solver, settings, body)
    _check_ends(setup)
    K = problem.steps
    if setup.corridors and initial is None:
        start, switches = _corridor_route(setup)
    else:
        start = _straight(setup) if initial is None else _initial(setup, initial)
        switches = _corridor_route(setup)[1]
    penalty = 1e3 * setup.cost_scale / setup.length_scale

    def run(sw: list[list[int]], frm: tuple[NDArray, NDArray], steps: int) -> _Run:
        if mode == "conservative":
            return _conservative(setup, start, sw)
        return _exact(setup, *frm, sw, penalty, max_steps=steps)

    best = run(switches, start, MAX_STEPS)
    first_plan_steps = setup.steps if best.converged else 0
    tried = 1
    if setup.corridors and (best.converged or mode == "conservative"):
        seen = {repr(switches)}
        improved = True
        while improved and setup.steps < MAX_TOTAL_STEPS:
            improved = False
            for cand in _moves(switches, K):
                if repr(cand) in seen or setup.steps >= MAX_TOTAL_STEPS:
                    continue
                seen.add(repr(cand))
                tried += 1
                try:
                    res = run(cand, (best.centroid, best.heading), MAX_STEPS // 2)
                except InfeasibleError:
                    continue
                if res.converged and res.cost < best.cost - 1e-9 * setup.cost_scale:
                    best, switches, improved = res, cand, True
                    break
    shifts = 0
    n_obstacles = sum(isinstance(c, Obstacle) for c in setup.geometric)
    if mode == "exact" and best.converged and n_obstacles:
        # Which interval's chord wraps round an obstacle's corner is a discrete choice
        # that the steps cannot change, and each choice has its own local optimum:
        # shift each obstacle's lines by one interval and keep what is cheaper.
        improved = True
        while improved and setup.steps < MAX_TOTAL_STEPS:
            improved = False
            _, lines = _rows(setup, best.centroid, best.heading, switches, conservative=False)
            if best.angles is not None:
                lines = lines.turned(best.angles)
            for obstacle, by in ((o, d) for o in range(n_obstacles) for d in (1, -1)):
                if setup.steps >= MAX_TOTAL_STEPS:
                    break
                shifts += 1
                try:
                    res = _exact(setup, best.centroid, best.heading, switches, penalty,
                                 max_steps=SHIFT_STEPS, angles=lines.shifted(obstacle, by))
                except (InfeasibleError, SolverError):
                    continue  # a pattern that does not work out; the best plan stands
                if res.converged and res.cost < best.cost * (1.0 - SHIFT_GAIN):
                    best, improved = res, True
                    break
    info = SCPInfo(
        mode=mode, converged=best.converged, iterations=setup.steps, accepted=best.accepted,
        trust_region=best.trust, qp_time=setup.qp_time, max_violation=best.violation,
        penalty=penalty if mode == "exact" else 0.0, history=tuple(best.history),
        corridors=_region_of_nodes(switches, K) if setup.corridors else (),
        switch_nodes=tuple(tuple(int(s) for s in sw) for sw in switches)
        if setup.corridors else (), assignments_tried=tried, line_shifts_tried=shifts,
        first_plan_steps=first_plan_steps)
    if not best.converged:
        where = f" ({best.worst})" if best.worst else ""
        summary = (f"after {setup.steps} convex steps ({best.accepted} accepted) with "
                   f"{solver}, heading trust region {TRUST_START:g} rad at the start and "
                   f"{best.trust:.3g} rad at the end, {tried} corridor assignment(s) tried")
        if mode == "conservative":
            raise InfeasibleError(
                f"conservative mode: the plan violates a constraint by {best.violation:.3g} m"
                f"{where}; try mode='exact'", constraints=(best.worst,))
        if best.stalled and best.slack > 1e-6 * setup.length_scale:
            hints = _narrow_gaps(setup)
            raise InfeasibleError(
                f"exact mode found no plan that meets the constraints: {summary}; the "
                f"steps settled where the rows are still violated by {best.slack:.3g} m "
                f"(summed over lines), worst violation {best.violation:.3g} m{where}"
                + ("; " + "; ".join(hints) if hints else
                   "; it may help to give an initial route"),
                constraints=(best.worst,) if best.worst else ())
        raise ConvergenceError(
            f"exact mode did not converge: {summary}; last violation "
            f"{best.violation:.3g} m{where}", info)
    return setup.plan_of(best.centroid, best.heading, best.solution, mode, info)
