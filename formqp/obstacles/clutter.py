"""Clutter as users draw it: non-convex obstacles and regions, corridors as unions, and
obstacles with many vertices, handed to the modes as convex constraints.

The modes plan with convex regions and obstacles only. Before they run, each user
constraint becomes convex ones that mean the same (or, for a detailed obstacle,
slightly more):

* a non-convex :class:`Obstacle` becomes its convex pieces, with its clearance and
  window; one with more than :data:`~formqp.model.regions.SIMPLIFY_VERTICES`
  vertices, the pieces of a simpler polygon that contains it
  (:attr:`Obstacle.plan_pieces`);
* a moving :class:`Obstacle` (a ``velocity``) becomes, for each interval that
  overlaps its window, the hulls of its pieces' placements at the interval's ends,
  bound on that interval alone;
* a non-convex :class:`Region` becomes its bounding box (a convex region) and the
  convex pieces of the box outside it as obstacles without clearance
  (:attr:`Region.walls`);
* in the global mode, a :class:`Corridor` becomes the same
  walls of the union of its regions, which the cells then decompose.

The plan is returned with the user's own constraints: its checks
(:func:`formqp.recovery.checks.geometric_violations`) measure those.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError, InfeasibleError
from ..geometry import body_hull, intersect_polygons, rotation_matrix
from ..model.constraints import Constraint
from ..model.problem import ReducedProblem
from ..model.regions import Corridor, Obstacle, Region, validate_body
from ..recovery.checks import geometric_violation

__all__ = ["ConvexProblem", "convex_problem"]

#: Violation (relative to the length scale) above which a fixed end pose is infeasible.
END_TOL = 1e-9


@dataclass(frozen=True)
class ConvexProblem:
    """The problem with convex geometric constraints only, and where each came from.

    Attributes
    ----------
    problem : ReducedProblem
        The problem the modes plan.
    origin : dict of str to Constraint
        The user's constraint behind each new constraint's label.
    changed : bool
        Whether any constraint was replaced.
    """

    problem: ReducedProblem
    origin: dict[str, Constraint]
    changed: bool


def _verts(a: NDArray) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in a)


def _as_walls(con: Constraint, walls: tuple[NDArray, tuple[NDArray, ...]]
              ) -> list[Constraint]:
    box, pieces = walls
    return [Region(_verts(box), start=con.start, end=con.end),
            *(Obstacle(_verts(p), start=con.start, end=con.end) for p in pieces)]


def _swept(con: Obstacle, times: NDArray[np.float64]) -> list[Constraint]:
    """A moving obstacle as static convex ones, one set per interval that overlaps its
    window, each bound on that interval alone: the hull of each piece's placements
    at the interval's ends in the window."""
    duration = float(times[-1])
    lo, hi = con.window(duration)
    out: list[Constraint] = []
    for k in np.flatnonzero(con.overlap_mask(times)):
        t0, t1 = float(times[k]), float(times[k + 1])
        for piece in con.swept(max(t0, lo), min(t1, hi), duration):
            out.append(Obstacle(_verts(piece), clearance=con.clearance, start=t0, end=t1))
    return out


def _convex(con: Constraint, union: bool, times: NDArray[np.float64]) -> list[Constraint]:
    """The convex constraints that stand for ``con``."""
    if isinstance(con, Obstacle) and con.moving:
        return _swept(con, times)
    if isinstance(con, Obstacle):
        pieces = con.plan_pieces
        if len(pieces) == 1 and np.array_equal(pieces[0], con.array):
            return [con]
        return [Obstacle(_verts(p), clearance=con.clearance, start=con.start, end=con.end)
                for p in pieces]
    if isinstance(con, Region):
        return [con] if con.convex else _as_walls(con, con.walls)
    if isinstance(con, Corridor):
        for i in range(len(con.regions) - 1):
            common = intersect_polygons(con.regions[i].array, con.regions[i + 1].array) \
                if con.regions[i].convex and con.regions[i + 1].convex else None
            if common is not None and len(common) < 3:
                raise InfeasibleError(
                    f"Corridor: regions {i} and {i + 1} do not overlap, so the formation "
                    f"cannot pass from one to the next: {con.label()}",
                    constraints=(con.label(),))
        if union:
            if con.union.geom_type != "Polygon":
                raise InfeasibleError(f"Corridor: the union of the regions is in several "
                                      f"parts: {con.label()}", constraints=(con.label(),))
            return _as_walls(con, con.walls)
        bad = [i for i, r in enumerate(con.regions) if not r.convex]
        if bad:
            raise FormqpError(
                f"Corridor.regions[{bad[0]}]: not convex; mode='exact' and "
                f"'conservative' keep the formation in one convex region of a corridor at "
                f"a time: split it into convex regions, or plan in the union with "
                f"mode='global'")
    return [con]


def _check_ends(problem: ReducedProblem, body: NDArray | None,
                replaced: list[Constraint]) -> None:
    """The fixed start and goal poses against the user's replaced constraints, so that
    the error names them and not the pieces."""
    f = problem.formation
    shape = body_hull(f.offsets, body, f.start_centroid)
    length = max(1e-3, float(np.linalg.norm(f.goal_centroid - f.start_centroid)),
                 float(np.linalg.norm(shape, axis=1).max()))
    poses = (("start", 0.0, f.start_centroid, 0.0),
             ("goal", problem.duration, f.goal_centroid, problem.heading_change))
    for name, t, c, th in poses:
        pts = (c + shape @ rotation_matrix(th).T)[None]
        for con in replaced:
            bad = geometric_violation(con, np.array([t]), pts)
            if bad > END_TOL * length:
                what = ("clear of the obstacle" if isinstance(con, Obstacle) else
                        "inside the corridor's regions" if isinstance(con, Corridor) else
                        "inside the region")
                raise InfeasibleError(f"the {name} pose is not {what} (by {bad:.3g} m): "
                                      f"{con.label()}", constraints=(con.label(),))


def convex_problem(problem: ReducedProblem, body: object, union_corridors: bool
                   ) -> ConvexProblem:
    """The problem with every geometric constraint made convex (see the module's notes).

    Parameters
    ----------
    problem : ReducedProblem
    body : array_like or None
        The carried body, as :func:`formqp.plan` takes it (for the checks of the ends).
    union_corridors : bool
        Plan corridors in the union of their regions (the global mode); else they
        stay chains of convex regions for the local modes.

    Raises
    ------
    InfeasibleError
        A fixed end pose violates a replaced constraint, or a corridor's regions do not
        overlap.
    FormqpError
        A non-convex region in a corridor of a local mode.
    """
    out: list[Constraint] = []
    origin: dict[str, Constraint] = {}
    replaced: list[Constraint] = []
    for con in problem.constraints:
        parts = _convex(con, union_corridors, problem.times)
        if parts != [con]:
            replaced.append(con)
        for part in parts:
            origin[part.label()] = con
        out.extend(parts)
    if replaced:
        _check_ends(problem, None if body is None else validate_body(body), replaced)
    return ConvexProblem(replace(problem, constraints=tuple(out)), origin, bool(replaced))
