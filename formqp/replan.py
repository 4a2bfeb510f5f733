"""Re-planning in a control loop: one QP set up per formation, horizon and constraint set,
re-solved for each new start and goal by updating its vectors only.

For a fixed formation (M, I and ρ do not depend on its pose), time grid and constraint
set, the QP of :func:`formqp.plan` has the same matrices for every start and goal:
the pose enters only the bounds of the start and goal rows. In the scaled variables the
backends solve, the centroid is taken relative to the start centroid, which moves every
row that reads a centroid by the same shift: a vector again. The scale itself must stay
fixed, so a :class:`Replanner` picks one length per horizon (see :func:`fixed_length`)
instead of one per motion; the backend session then keeps its factorisation (OSQP:
``update`` of l, u and a warm start from the previous answer moved to the new end poses;
Clarabel: ``update`` of q and b, which keeps its symbolic factorisation and workspace;
PIQP: ``update`` of c, b, h_l and h_u, which keeps its KKT pattern and symbolic
factorisation).

Through clutter (regions, corridors, obstacles) the first plan is a cold plan of the
global mode (cells, a route, the polish). Each later tick polishes the last plan, its
rest stretched over the new horizon and its ends moved to the new poses, by the exact
mode within :data:`TICK_STEPS` convex steps (the route kept: no cells, no route
search, no line-pattern search); the cells of each heading slice stay cached. Only
when that polish finds no plan (the route is lost: a new goal on the other side of
an obstacle) does the tick plan cold again. Every tick's plan passed the dense check
(its status says so, as :func:`formqp.plan`'s).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConvergenceError, FormationError, FormqpError, InfeasibleError, SolverError
from .model.constraints import Constraint
from .model.formation import Formation, formation_of, make_formation
from .model.problem import ReducedProblem, reduced_problem
from .model.regions import validate_body
from .obstacles import GEOMETRIC
from .planner import plan as cold_plan
from .planner import plan_tick, plan_with_geometry
from .qp.assembly import QP, assemble
from .recovery.plan import Plan, recover
from .solvers import AUTO, get_session, pick, pick_for
from .solvers.base import Status, as_settings

__all__ = ["TICK_STEPS", "Replanner", "fixed_length"]

#: Convex steps of a re-planning tick through clutter before it plans cold instead.
TICK_STEPS = 30


def fixed_length(formation: Formation) -> float:
    """The length L of the scaled variables for every motion of a re-planner: the
    formation radius ρ (1 for a single agent).

    :meth:`QP.scaled` takes L = max(|Δc|, r_g |Δθ|, ρ) per motion, so a cold plan never
    uses a length below ρ. A re-planner cannot follow the motion without changing the
    matrices; with L = ρ its scaled unknowns and cost are never smaller than a cold
    plan's, only larger for long moves, which both backends' relative tolerances absorb
    (the tests hold moves of 10⁻⁴ ρ to 2·10³ ρ, at coordinates up to 10⁴, to the
    tolerance table). A length far above the motion would shrink the scaled cost below
    Clarabel's absolute gap tolerance and lose digits (at L = 40 |Δc|, 10⁻⁶ of the cost
    instead of 10⁻⁹), so an upper bound of the motion such as v t_f is the wrong choice.
    """
    return formation.radius if formation.radius > 0.0 else 1.0


class Replanner:
    """Plans of one formation over one horizon and constraint set, for changing start and
    goal poses, reusing the solver's factorisation and its previous answer.

    Parameters
    ----------
    shape : array_like, shape (N, 2)
        The agents' positions in any pose: every start and goal must be a proper rigid
        motion of it.
    duration, steps, constraints, solver, settings, weights
        As :func:`formqp.plan`. Without geometric constraints ``solver`` must have a
        data-update session (``"clarabel"``, ``"osqp"`` or ``"piqp"``); ``"auto"``
        (default) picks as :func:`formqp.plan` does for the same constraints
        (:func:`formqp.solvers.pick`: PIQP for linear rows only, Clarabel with norm
        cones). With Region, Corridor or Obstacle constraints each tick re-polishes
        the last plan (see the module's notes), with a backend that reads the
        matrices (``"auto"``: as :func:`formqp.plan` picks for them).
    body : array_like, shape (M, 2), optional
        The carried body, as :func:`formqp.plan` takes it, in the frame of ``shape``
        (it moves with the formation from pose to pose).
    length : float, optional
        The length of the scaled variables (default :func:`fixed_length`, the formation
        radius, or 1 for a single agent; give a single agent the typical size of its
        moves when that is far from 1).

    Attributes
    ----------
    solver : str
        The backend that runs (the one ``"auto"`` picked); ``Plan.solution.solver``
        names it too.
    settings : dict
        The settings given, passed to that backend.

    Raises
    ------
    FormationError
        A bad shape or weights.
    FormqpError
        Any bad argument :func:`formqp.plan` rejects.
    SolverError
        Unknown settings, or a backend without a data-update session.
    SolverUnavailableError
        The backend is not installed, or ``"auto"`` found none that takes the
        constraints exactly.

    Notes
    -----
    A Replanner holds one solver workspace and the previous answer: calls follow one
    another (one Replanner per thread), and each starts from the last successful one.

    Examples
    --------
    >>> rp = Replanner([(0, 0), (1, 0), (0, 1)], duration=1.0, steps=50, solver="osqp")
    >>> p = rp.plan([(0, 0), (1, 0), (0, 1)], [(2, 0), (3, 0), (2, 1)])
    >>> round(p.cost, 6)
    6.0
    """

    def __init__(self, shape: ArrayLike, duration: float = 1.0, steps: int = 100,
                 constraints: Iterable[Constraint] = (), solver: str = AUTO,
                 settings: Mapping[str, Any] | None = None, weights: ArrayLike | None = None,
                 length: float | None = None, body: ArrayLike | None = None) -> None:
        template = make_formation(shape, shape, weights, names=("shape", "shape"))
        problem = reduced_problem(template, duration, steps, 0, constraints)
        if length is not None and (isinstance(length, bool)
                                   or not isinstance(length, numbers.Real)
                                   or not (math.isfinite(length) and length > 0.0)):
            raise FormqpError(f"length: expected a finite number > 0, got {length!r}")
        self.shape = template.start
        self.weights = template.weights
        self._template = template
        # What the shape check needs: the offsets and their weighted (dot, cross) partners.
        self._offsets = template.offsets
        w = template.weights[:, None]
        self._dot = w * template.offsets
        self._cross = w * template.offsets[:, ::-1] * np.array([-1.0, 1.0])
        self.settings = as_settings(str(solver), settings)
        self.length = fixed_length(template) if length is None else float(length)
        self._problem = problem
        self._clutter: _Clutter | None = None
        if body is not None:
            validate_body(body)
        if any(isinstance(c, GEOMETRIC) for c in problem.constraints):
            self.solver = (pick_for(frozenset({"matrices", "cones"}))
                           if str(solver).lower() == AUTO else str(solver).lower())
            self._clutter = _Clutter(problem, self.solver, self.settings, body)
            return
        qp = assemble(problem)
        # As a cold plan picks for its QP: every motion's QP has this one's rows and
        # cones, so one pick holds for all of them.
        self.solver = pick(qp) if str(solver).lower() == AUTO else str(solver).lower()
        session = get_session(self.solver)
        sqp, _, self._scale = qp.scaled(lifted=session.lifted, length=self.length)
        self._qp, self._sqp, self._problem = qp, sqp, problem
        # The scaled form's rows and cones are divided by these (see QP.scaled).
        self._row_scale = np.ones(qp.A.shape[0]) if sqp.row_scale is None else sqp.row_scale
        self._cone_scale = np.ones(qp.n_cones) if sqp.cone_scale is None else sqp.cone_scale
        self._cone_scale2 = np.repeat(self._cone_scale, 2)
        self._session = session(sqp, **self.settings)
        self._prepare_updates(qp)
        self._last: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def _prepare_updates(self, qp: QP) -> None:
        """What each solve writes: the end rows' coefficients on the end poses and the
        shift of every row and cone by a unit start centroid."""
        index, K = qp.index, qp.problem.steps
        self._ends = []
        for owner, node in ((0, 0), (1, K)):
            rows = np.flatnonzero(qp.row_owner == owner)
            block = qp.A[rows]
            cols = np.r_[index.centroid[node], index.heading[node]]
            coef = block[:, cols].toarray()
            if abs(block).sum() != abs(coef).sum():
                raise FormqpError(f"{qp.labels[owner]}: rows read more than the end node")
            self._ends.append((rows, coef))
        # Both ends at once: the end rows and their coefficients on (start pose, goal pose).
        (r0, k0), (r1, k1) = self._ends
        self._end_rows = np.concatenate([r0, r1])
        self._end_coef = np.zeros((self._end_rows.size, 6))
        self._end_coef[:r0.size, :3] = k0
        self._end_coef[r0.size:, 3:] = k1
        others = ~np.isin(qp.row_owner, (0, 1))
        finite = np.concatenate([qp.l[others], qp.u[others], qp.eta, qp.g])
        self._static_scale = float(np.abs(finite[np.isfinite(finite)]).max(initial=0.0))
        # Rows: the offset, the row shift, the cone shifts (g, η) per unit of c0_x, c0_y.
        units = np.zeros((qp.n, 2))
        units[index.centroid[:, 0], 0] = 1.0
        units[index.centroid[:, 1], 1] = 1.0
        self._unit = (np.ascontiguousarray(units.T),
                      *(np.ascontiguousarray((M @ units).T) for M in (qp.A, qp.G, qp.H)))
        # Node weights of the end poses in the warm start: the unconstrained optimum is
        # linear in them, (1 − s) start + s goal.
        s = np.repeat(qp.problem.times / qp.problem.duration, 3)
        self._blend = np.stack([1.0 - s, s])
        self._axis = np.tile(np.arange(3), qp.problem.steps + 1)

    @property
    def steps(self) -> int:
        return self._problem.steps

    @property
    def duration(self) -> float:
        return self._problem.duration

    @property
    def constraints(self) -> tuple[Constraint, ...]:
        return self._problem.constraints

    def _formation(self, start: ArrayLike, goal: ArrayLike) -> Formation:
        """The formation of a (start, goal) pair, as :func:`formqp.plan` builds it, with the
        start checked against the shape too (the goal then is, through the start)."""
        try:
            formation = self._read(start, goal)
        except FormationError:
            # Name the pose at fault against the shape; a pair that only fails between
            # themselves keeps the original message.
            make_formation(self.shape, start, self.weights, names=("shape", "start"))
            make_formation(self.shape, goal, self.weights, names=("shape", "goal"))
            raise
        # The least-squares rotation of the shape onto the start, as make_formation fits
        # it, and the same tolerance.
        offsets = formation.offsets
        heading = math.atan2(float(np.vdot(self._cross, offsets)),
                             float(np.vdot(self._dot, offsets)))
        c, s = math.cos(heading), math.sin(heading)
        err = offsets - self._offsets @ np.array([[c, s], [-s, c]])
        if float(np.einsum("na,na->n", err, err).max()) > formation.tolerance ** 2:
            make_formation(self.shape, formation.start, self.weights, names=("shape", "start"))
        return formation

    def _read(self, start: ArrayLike, goal: ArrayLike) -> Formation:
        """:func:`make_formation` of the pair with this shape's weights; float arrays of
        the shape's size that are finite (what a control loop passes) go straight to
        its congruence and digits checks (:func:`formation_of`), anything else is read
        in full, with its messages."""
        n = self.shape.shape
        if (type(start) is np.ndarray and type(goal) is np.ndarray
                and start.dtype == np.float64 and goal.dtype == np.float64
                and start.shape == n and goal.shape == n
                and math.isfinite(float(start.sum() + goal.sum()))):
            return formation_of(start, goal, self.weights)
        return make_formation(start, goal, self.weights)

    def _vectors(self, formation: Formation, heading_change: float) -> tuple[
            QP, QP, NDArray[np.float64]]:
        """The QP of this motion and its scaled form (new vectors, the same matrices)."""
        qp, sqp = self._qp, self._sqp
        c0, c1 = formation.start_centroid, formation.goal_centroid
        rows, coef = self._end_rows, self._end_coef
        values = coef @ np.array([c0[0], c0[1], 0.0, c1[0], c1[1], heading_change])
        lower, upper = qp.l.copy(), qp.u.copy()
        lower[rows] = upper[rows] = values
        top = max(self._static_scale, float(np.abs(values).max(initial=0.0)))
        offset = c0 @ self._unit[0]
        row_shift = c0 @ self._unit[1]
        g, eta = (qp.g + c0 @ self._unit[2], qp.eta + c0 @ self._unit[3]) if qp.n_cones \
            else (qp.g, qp.eta)
        low, high = lower - row_shift, upper - row_shift
        # The end rows relative to the start from the agents' own displacements (as
        # QP.scaled writes them): far from the origin c1 − c0 keeps few digits.
        move = formation.weights @ (formation.goal - formation.start) / formation.mass
        low[rows] = high[rows] = coef @ np.array([0.0, 0.0, 0.0, move[0], move[1],
                                                  heading_change])
        rs, cs = self._row_scale, self._cone_scale2
        problem = ReducedProblem(formation=formation, times=self._problem.times,
                                 heading_change=heading_change,
                                 constraints=self._problem.constraints)
        new = qp.with_vectors(problem, lower, upper)
        # QP.scale of the new bounds without its concatenation: only the end rows changed
        # (the cached property lives in the instance dict).
        new.__dict__["scale"] = max(1.0, top)
        scaled = sqp.with_vectors(problem, low / rs, high / rs, g / cs, eta / self._cone_scale)
        return new, scaled, offset

    def _warm(self, z_ends: NDArray[np.float64], offset: NDArray[np.float64]
              ) -> NDArray[np.float64] | None:
        """The previous answer with its end poses moved to the new ones (exact for the
        unconstrained optimum), in the scaled variables."""
        if self._last is None:
            return None
        z, ends = self._last
        delta = (z_ends - ends).reshape(2, 3)[:, self._axis]  # per end, on each node's axis
        moved = z + np.einsum("en,en->n", self._blend, delta)
        return (moved - offset) / self._scale

    def plan(self, start: ArrayLike, goal: ArrayLike, winding: int = 0) -> Plan:
        """The plan from ``start`` to ``goal`` (poses of the shape), as :func:`formqp.plan`
        would give it with the same solver and settings.

        Raises
        ------
        FormationError
            A pose that is not a proper rigid motion of the shape (the message names the
            pose and the agents).
        InfeasibleError
            The constraints admit no plan for this motion (found by a cold
            :func:`formqp.plan`, which names an irreducible conflicting set).
        SolverError
            The backend failed.
        """
        formation = self._formation(start, goal)
        if isinstance(winding, bool) or not isinstance(winding, int | np.integer):
            raise FormqpError(f"winding: expected an integer, got {winding!r}")
        heading_change = 0.0 if formation.inertia == 0.0 else formation.heading_change(
            int(winding))
        if self._clutter is not None:
            return self._clutter.plan(formation, heading_change)
        qp, sqp, offset = self._vectors(formation, heading_change)
        c0, c1 = formation.start_centroid, formation.goal_centroid
        ends = np.array([c0[0], c0[1], 0.0, c1[0], c1[1], heading_change])
        solution = self._session.solve(qp, sqp, offset, self._scale,
                                       warm=self._warm(ends, offset) if self._session.warm_start
                                       else None)
        if solution.status is Status.PRIMAL_INFEASIBLE:
            self._last = None
            # The cold planner names an irreducible conflicting set (or, should the
            # session have been wrong, plans).
            return cold_plan(start, goal, self.duration, self.steps, self.solver,
                             self.constraints, self.weights, int(winding), self.settings)
        result = recover(qp, solution)
        assert solution.x is not None  # recover raised otherwise
        self._last = (solution.x, ends)
        return result


class _Clutter:
    """The ticks of a :class:`Replanner` with geometric constraints: a cold global plan
    first, then the exact mode from the last plan while it finds one."""

    def __init__(self, problem: ReducedProblem, solver: str, settings: Mapping[str, Any],
                 body: ArrayLike | None) -> None:
        self.problem, self.solver, self.settings = problem, solver, dict(settings)
        template = problem.formation
        self.body = None if body is None else validate_body(body) - template.start_centroid
        self.template = template
        self.last: Plan | None = None
        #: Ticks that polished the last plan, and ticks that planned cold.
        self.warm = self.cold = 0

    def _body(self, formation: Formation) -> NDArray[np.float64] | None:
        """The body in the frame of this motion's start pose."""
        if self.body is None:
            return None
        angle = _turn(self.template, formation)
        c, s = math.cos(angle), math.sin(angle)
        return formation.start_centroid + self.body @ np.array([[c, s], [-s, c]])

    def plan(self, formation: Formation, heading_change: float) -> Plan:
        problem = replace(self.problem, formation=formation, heading_change=heading_change)
        body = self._body(formation)
        if self.last is not None:
            start = _moved(self.last, problem)
            try:
                found = plan_tick(problem, self.solver, self.settings, body, start, TICK_STEPS)
            except (InfeasibleError, ConvergenceError, SolverError):
                found = None
            if found is not None and found.solution.status is Status.OPTIMAL:
                self.last, self.warm = found, self.warm + 1
                return found
        found = plan_with_geometry(problem, self.solver, self.settings, body, "global", None)
        self.last, self.cold = found, self.cold + 1
        return found


def _turn(a: Formation, b: Formation) -> float:
    """The rotation from ``a``'s start pose to ``b``'s (the same shape)."""
    w = a.weights
    dot = float(np.sum(w * np.einsum("na,na->n", a.offsets, b.offsets)))
    cross = float(np.sum(w * (a.offsets[:, 0] * b.offsets[:, 1]
                              - a.offsets[:, 1] * b.offsets[:, 0])))
    return math.atan2(cross, dot)


def _moved(last: Plan, problem: ReducedProblem) -> tuple[NDArray, NDArray]:
    """The last plan as a start for this motion: its rest after the pose nearest the new
    start, stretched over the horizon, in the new start's frame, with its ends moved
    to the new start and goal poses (linearly in time)."""
    f = problem.formation
    times, T = problem.times, problem.duration
    c_old = last.centroid
    th_old = last.heading - _turn(last.formation, f)
    # The nearest node in the metric of the cost (c, r θ), r² = I / M.
    r2 = f.inertia / f.mass if f.mass > 0 else 0.0
    near = np.sum((c_old - f.start_centroid) ** 2, axis=1) + r2 * th_old**2
    tau = float(last.times[int(np.argmin(near))])
    t = tau + (last.duration - tau) * times / T
    centroid = np.stack([np.interp(t, last.times, c_old[:, a]) for a in range(2)], axis=1)
    heading = np.interp(t, last.times, th_old)
    s = times / T
    d0c, d0h = f.start_centroid - centroid[0], -heading[0]
    d1c, d1h = f.goal_centroid - centroid[-1], problem.heading_change - heading[-1]
    centroid = centroid + (1.0 - s)[:, None] * d0c + s[:, None] * d1c
    heading = heading + (1.0 - s) * d0h + s * d1h
    return centroid, heading
