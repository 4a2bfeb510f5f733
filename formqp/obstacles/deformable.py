"""Obstacles and convex regions for formations that scale and shear.

Between nodes every agent of such a plan moves on a straight segment, and its positions
are linear in the unknowns, so the convex-hull arguments hold exactly: an agent's
segment on interval k clears a convex piece of an obstacle by ``clearance`` when both
its ends lie beyond a line that keeps the piece ``clearance`` away (two linear rows),
and it stays in a convex region when both ends do.

The plan is found by sequential convex programming: from an initial path, each step
picks for every agent, interval and piece the line of largest margin between the
agent's segment and the piece (among the piece's edge normals, the segment's normals
and the directions from a piece vertex to a segment end, which hold the optimum of
every pair of closest features) and solves the QP with those rows, each with an L1
slack. A step whose rows all hold is feasible for the true constraints, and the next
step's lines are chosen on it, so from then on every step is feasible and the cost
never rises. The initial path is the rigid plan of the formation shrunk to its lower
scale bound (planned by formqp's global mode with the same obstacles and region),
joined to the true start and goal, else the straight line.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from ..errors import ConvergenceError, FormqpError, InfeasibleError, SolverError
from ..model.constraints import Constraint
from ..model.regions import Corridor, Obstacle, Region
from ..model.transform import DeformableProblem, unconstrained_cost
from ..qp.affine import DeformableQP, DeformableQuantities, assemble_deformable
from ..qp.rows import Lin, RowBuilder
from ..solvers.base import Solution, Status

__all__ = ["DeformableSCPInfo", "geometric_refusal", "obstacle_violation",
           "plan_deformable_geometric"]

#: Slacks below this (metres) count as zero.
_SLACK_TOL = 1e-7


@dataclass(frozen=True)
class DeformableSCPInfo:
    """How a plan that scales and shears was found among obstacles.

    Attributes
    ----------
    iterations : int
        QPs solved.
    converged : bool
        The last steps' costs agreed to ``rtol`` with no slack left.
    initial : str
        ``"shrunk rigid plan"`` or ``"straight line"``: the first path's origin.
    qp_time : float
        Setup and solve time of every QP (seconds).
    initial_time : float
        Time to find the initial path (seconds).
    history : tuple of float
        The cost after each step whose rows all held.
    """

    iterations: int
    converged: bool
    initial: str
    qp_time: float
    initial_time: float
    history: tuple[float, ...]


def geometric_refusal(con: Constraint) -> str | None:
    """Why a plan that scales and shears cannot take ``con`` (None: it can, or ``con``
    is no region, corridor or obstacle)."""
    if isinstance(con, Corridor) or (isinstance(con, Region) and not con.convex):
        return ("plans that scale and shear take obstacles and convex regions (a corridor "
                "or a non-convex region has no reading for them yet)")
    return None


def _pieces(con: Obstacle) -> list[NDArray[np.float64]]:
    return [np.asarray(p, float) for p in con.plan_pieces]


def _margins(p0: NDArray, p1: NDArray, piece: NDArray) -> tuple[NDArray, NDArray]:
    """For segments ``p0 → p1`` (S, 2) and a convex piece (M, 2): the best unit normal
    (S, 2) from the candidates and its margin ``min(n·p0, n·p1) − max_v n·v`` (S,)."""
    edges = np.roll(piece, -1, axis=0) - piece
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)               # outward (CCW)
    seg = p1 - p0
    cands = [np.broadcast_to(normals[None], (p0.shape[0], *normals.shape))]
    perp = np.stack([-seg[:, 1], seg[:, 0]], axis=1)[:, None, :]
    cands += [perp, -perp]
    cands += [(end[:, None, :] - piece[None]) for end in (p0, p1)]
    n = np.concatenate(cands, axis=1)                                        # (S, C, 2)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(length > 1e-12, n / np.maximum(length, 1e-300), 0.0)
    ends = np.minimum(np.einsum("sca,sa->sc", n, p0), np.einsum("sca,sa->sc", n, p1))
    reach = np.einsum("sca,ma->scm", n, piece).max(axis=-1)
    margin = np.where(length[..., 0] > 1e-12, ends - reach, -np.inf)
    best = np.argmax(margin, axis=1)
    rows = np.arange(p0.shape[0])
    return n[rows, best], margin[rows, best]


@dataclass(frozen=True)
class _Lines:
    """The rows ``normal · r_agent(node) >= bound`` of one step."""

    agents: NDArray[np.int64]
    nodes: NDArray[np.int64]
    normals: NDArray[np.float64]
    bounds: NDArray[np.float64]


def _lines(positions: NDArray, obstacles: list[Obstacle], times: NDArray) -> _Lines:
    """The separating lines of every agent, interval (in the obstacle's window) and
    piece, on the path ``positions`` (K+1, N, 2)."""
    N = positions.shape[1]
    out: list[tuple[NDArray, ...]] = []
    for con in obstacles:
        steps = np.flatnonzero(con.interval_mask(times))
        if not steps.size:
            continue
        k = np.repeat(steps, N)
        i = np.tile(np.arange(N), steps.size)
        p0, p1 = positions[k, i], positions[k + 1, i]
        for piece in _pieces(con):
            n, _ = _margins(p0, p1, piece)
            reach = (n @ piece.T).max(axis=1) + con.clearance
            for end in (0, 1):
                out.append((i, k + end, n, reach))
    if not out:
        return _Lines(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)),
                      np.zeros(0))
    a, nodes, normals, bounds = (np.concatenate(parts) for parts in zip(*out, strict=True))
    return _Lines(a, nodes, normals, bounds)


def _region_rows(regions: list[Region], q: DeformableQuantities, out: RowBuilder,
                 owners: list[int], times: NDArray) -> None:
    """Every agent inside each convex region at the nodes of its window (and so on the
    segments between them)."""
    N = q.formation.n_agents
    for con, owner in zip(regions, owners, strict=True):
        v = con.array
        edges = np.roll(v, -1, axis=0) - v
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        nodes = np.flatnonzero(con.bound_nodes(times))
        for n, vertex in zip(normals, v, strict=True):
            k = np.repeat(nodes, N)
            i = np.tile(np.arange(N), nodes.size)
            expr = q.agent_positions(i, k, np.broadcast_to(n, (k.size, 2)))
            out.bound(expr, -math.inf, float(n @ vertex), owner)


def _extra(lines: _Lines, penalty: float, regions: list[Region], labels_of: list[str],
           times: NDArray) -> Callable[..., tuple[NDArray[np.int64], NDArray[np.float64]]]:
    """The ``extra`` of :func:`assemble_deformable`: the lines with one slack each."""
    def add(q: DeformableQuantities, out: RowBuilder, labels: list[str]
            ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        owners = []
        for label in labels_of:
            owners.append(len(labels))
            labels.append(label)
        _region_rows(regions, q, out, owners[len(owners) - len(regions):], times)
        p = lines.agents.size
        slack = out.n + np.arange(p)
        out.n += p
        owner = owners[0] if owners else len(labels) - 1
        expr = (q.agent_positions(lines.agents, lines.nodes, lines.normals)
                + Lin.of(slack))
        out.bound(expr, lines.bounds, math.inf, owner)
        out.add(slack[:, None], 1.0, 0.0, math.inf, owner)
        return slack, np.full(p, penalty)
    return add


#: The rigid planner, ``formqp.plan``'s signature (passed in: this module is below it).
RigidPlanner = Callable[..., Any]


def _initial(problem: DeformableProblem, geometric: tuple[Constraint, ...],
             solver: str, plan: RigidPlanner) -> tuple[NDArray[np.float64], str]:
    """The first path (K+1, N, 2): the rigid plan of the formation at its lower scale
    bound (at least 0.05) among the same obstacles, else the straight line."""
    f = problem.deformable
    K = problem.steps
    s = np.linspace(0.0, 1.0, K + 1)[:, None, None]
    straight = (1.0 - s) * f.start + s * f.goal
    small = max(f.scale[0], 0.05)
    turn = np.array([[math.cos(f.rotation), -math.sin(f.rotation)],
                     [math.sin(f.rotation), math.cos(f.rotation)]])
    start = f.start_centroid + small * f.offsets
    goal = f.goal_centroid + small * f.offsets @ turn.T
    try:
        rigid = plan(start, goal, duration=problem.duration, steps=K, solver=solver,
                     constraints=geometric, weights=f.weights,
                     winding=round((problem.heading_change - f.rotation) / (2 * math.pi)))
    except FormqpError:
        return straight, "straight line"
    path = rigid.positions.copy()
    path[0], path[-1] = f.start, f.goal
    return path, "shrunk rigid plan"


def obstacle_violation(con: Obstacle, positions: NDArray, times: NDArray) -> float:
    """How far (metres) the agents' straight segments come inside ``con.clearance`` of
    the obstacle on the intervals of its window (exact: shapely distances)."""
    steps = np.flatnonzero(con.interval_mask(times))
    if not steps.size:
        return 0.0
    seg = np.stack([positions[steps], positions[steps + 1]], axis=2)     # (S, N, 2, 2)
    lines = shapely.linestrings(seg.reshape(-1, 2, 2))
    gap = shapely.distance(lines, shapely.Polygon(con.array))
    return float(max(0.0, con.clearance - float(gap.min())))


def _solve_step(problem: DeformableProblem, lines: _Lines, penalty: float,
                regions: list[Region], labels: list[str], solve: Callable[..., Solution],
                settings: Mapping[str, Any]) -> tuple[DeformableQP, Solution]:
    qp = assemble_deformable(problem, _extra(lines, penalty, regions, labels, problem.times))
    solution = solve(qp, **settings)
    if solution.status is Status.PRIMAL_INFEASIBLE:
        raise InfeasibleError(f"the constraints admit no plan ({solution.solver}: "
                              f"{solution.native_status}) even without the obstacles' "
                              f"rows, which have slacks: the standard constraints, the "
                              f"regions or the scale bounds conflict")
    if solution.x is None:
        raise SolverError(f"an obstacle step failed ({solution.solver}: "
                          f"{solution.native_status})")
    return qp, solution


def plan_deformable_geometric(problem: DeformableProblem, solver: str,
                              solve: Callable[..., Solution], settings: Mapping[str, Any],
                              rigid: RigidPlanner, max_steps: int = 60, rtol: float = 1e-7
                              ) -> tuple[DeformableQP, Solution, DeformableSCPInfo]:
    """Plan ``problem`` with its obstacles and convex regions (see the module docstring);
    ``rigid`` plans the shrunk formation's first path (``formqp.plan``).

    Raises
    ------
    FormqpError
        A corridor or a region that is not convex.
    InfeasibleError
        The standard constraints and regions conflict.
    ConvergenceError
        No step ends with every obstacle row held.
    SolverError
        A step's QP failed.
    """
    obstacles = [c for c in problem.constraints if isinstance(c, Obstacle)]
    regions = [c for c in problem.constraints if isinstance(c, Region)]
    for con in problem.constraints:
        why = geometric_refusal(con)
        if why is not None:
            raise FormqpError(f"{con.label()}: {why}")
    standard = tuple(c for c in problem.constraints if not isinstance(c, Obstacle | Region))
    base = replace(problem, constraints=standard)
    labels = ([f"obstacles ({len(obstacles)})"] if obstacles else []) + [
        r.label() for r in regions]
    began = time.perf_counter()
    path, origin = _initial(problem, tuple(obstacles) + tuple(regions), solver, rigid)
    initial_time = time.perf_counter() - began
    f = problem.deformable
    penalty = 1e3 * max(unconstrained_cost(f, problem.duration), 1.0) / max(f.radius, 1e-6)
    history: list[float] = []
    qp_time, converged, steps = 0.0, False, 0
    best: tuple[DeformableQP, Solution] | None = None
    while steps < max_steps:
        steps += 1
        lines = _lines(path, obstacles, problem.times)
        qp, solution = _solve_step(base, lines, penalty, regions, labels, solve, settings)
        qp_time += solution.setup_time + solution.solve_time
        assert solution.x is not None
        centroid, maps = qp.unpack(solution.x)
        path = f.place_maps(centroid, maps)
        slack = solution.x[qp.n - lines.agents.size:qp.n]
        if np.max(slack, initial=0.0) > _SLACK_TOL:
            continue
        cost = float(0.5 * solution.x @ (qp.P @ solution.x))
        history.append(cost)
        best = qp, solution
        if len(history) >= 2 and abs(history[-2] - cost) <= rtol * max(abs(cost), 1.0):
            converged = True
            break
    info = DeformableSCPInfo(iterations=steps, converged=converged, initial=origin,
                             qp_time=qp_time, initial_time=initial_time,
                             history=tuple(history))
    if best is None:
        # The steps are local: no proof that the family has no plan.
        raise ConvergenceError(f"no plan found among the obstacles in {steps} convex steps "
                               f"from the {origin}: the formation at its lower scale bound "
                               f"{f.scale[0]:g} may not fit through (try a lower bound, more "
                               f"steps or a longer duration)", info)
    return best[0], best[1], info
