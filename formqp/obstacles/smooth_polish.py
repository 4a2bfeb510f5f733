r"""The polish of smooth plans among obstacles: the exact mode on the smooth problem.

The route plan (:mod:`.smooth`) holds each interval's three Bézier control points in
one cell, which is conservative. The polish runs the exact mode's sequential convex
steps (:func:`.exact.run_exact`, :mod:`.step`, :mod:`.rows`) on the smooth problem
itself: the acceleration QP (:func:`~formqp.qp.acceleration.assemble_acceleration`,
its θ̇⁴ cones and standard constraints kept), with the middle control points
``c_k + h/2 v_k``, ``θ_k + h/2 ω_k`` as unknowns of their own (equality rows), so the
rows can apply to the control poses as they apply to the nodes of a velocity plan
(:class:`.setup.ControlPoses`). Per interval and obstacle one separating line, turned
with the steps; its rows at both ends of the three edges of the interval's control
triangle, each linearised in θ with the sagitta margin, under an exact penalty. A line
that keeps the three edges clear keeps the triangle clear, and the quadratic piece
stays in it: clear between nodes too, exactly (see
:mod:`.setup`). The dense check on the quadratic pieces decides convergence. The runs
start from one or more route plans; the cheapest converged one is followed by the
line-pattern search of :mod:`.searches`, as in the velocity mode.

Every step is the smooth QP, so the velocities are continuous by construction. The
caller keeps the route plan when the polish fails or costs more.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import InfeasibleError, SolverError
from ..model.problem import ReducedProblem
from ..model.regions import Obstacle
from ..qp.acceleration import AccelerationIndex, AccelerationQP
from ..qp.assembly import QP, IndexMap
from ..recovery.info import SCPInfo
from ..recovery.plan import Plan
from ..solvers.base import Solution
from .exact import run_exact
from .searches import line_search
from .setup import GEOMETRIC, ControlPoses, Setup
from .step import Run

__all__ = ["PENALTY", "SEARCH", "control_qp", "polish_smooth"]

#: The exact penalty μ, times the cost scale (the route plan's cost) per length scale
#: (the exact mode's choice).
PENALTY = 1e3
#: Whether the cheapest converged run is followed by the line-pattern search: each
#: obstacle's lines shifted one interval either way (on door_pipe at K = 100 the
#: polish of the cheapest route plan stopped at 0.19622, its search reached 0.19478,
#: IPOPT 0.19481).
SEARCH = True

#: The label of the rows that define the middle control points.
MIDDLE = "Bézier middle control points"


def control_qp(base: AccelerationQP, problem: ReducedProblem) -> tuple[QP, ControlPoses]:
    """``base`` with the middle control points as unknowns (``m_k = x_k + h/2 ẋ_k`` for
    x = c, θ; equality rows) and its index on the control poses of
    :class:`.setup.ControlPoses`; the labels of ``problem``'s geometric constraints
    follow its own."""
    assert base.dynamics_problem is not None
    idx = base.index
    assert isinstance(idx, AccelerationIndex)
    dp = base.dynamics_problem
    K, h, n = problem.steps, problem.step, base.n
    pos = np.concatenate([idx.centroid, idx.heading[:, None]], axis=1)          # (K+1, 3)
    vel = np.concatenate([idx.velocity, idx.rate[:, None]], axis=1)
    mid = n + np.arange(3 * K).reshape(K, 3)
    rows = np.arange(3 * K)
    E = sp.csr_matrix((np.r_[np.ones(3 * K), -np.ones(3 * K), np.full(3 * K, -0.5 * h)],
                       (np.r_[rows, rows, rows],
                        np.r_[mid.ravel(), pos[:-1].ravel(), vel[:-1].ravel()])),
                      shape=(3 * K, n + 3 * K))
    poses = np.concatenate([np.stack([pos[:-1], mid, pos[1:], pos[:-1]], axis=1).reshape(-1, 3),
                            pos[-1:]])
    m = n + 3 * K
    P = sp.csc_matrix(sp.block_diag([base.P, sp.csc_matrix((3 * K, 3 * K))]))
    geometric = tuple(c.label() for c in problem.constraints if isinstance(c, GEOMETRIC))
    qp = QP(P=P, q=np.r_[base.q, np.zeros(3 * K)],
            A=sp.csc_matrix(sp.vstack([_wide(base.A, m), E])),
            l=np.r_[base.l, np.zeros(3 * K)], u=np.r_[base.u, np.zeros(3 * K)],
            G=sp.csc_matrix(_wide(base.G, m)), g=base.g, H=sp.csc_matrix(_wide(base.H, m)),
            eta=base.eta,
            row_owner=np.r_[base.row_owner, np.full(3 * K, len(base.labels))],
            cone_owner=base.cone_owner, labels=(*base.labels, MIDDLE, *geometric),
            index=IndexMap(centroid=poses[:, :2], heading=poses[:, 2]), problem=problem)
    f = problem.formation
    control = ControlPoses(K, h, np.asarray(dp.goal_velocity, dtype=float), f.mass, f.inertia)
    return qp, control


def _wide(M: sp.spmatrix, n: int) -> sp.csr_matrix:
    """``M`` with zero columns up to ``n``."""
    M = sp.csr_matrix(M)
    return sp.csr_matrix((M.data, M.indices, M.indptr), shape=(M.shape[0], n))


def polish_smooth(problem: ReducedProblem, base: AccelerationQP,
                  starts: list[NDArray[np.float64]],
                  geometry: tuple[NDArray, NDArray | None, float], solve: Any,
                  settings: dict[str, Any], budget: int, cost_scale: float,
                  search: bool = SEARCH) -> tuple[Plan | None, str, int]:
    """The exact mode on the smooth problem from route plans' QP vectors ``starts``;
    from the cheapest plan it converges to, the line-pattern search
    (:func:`.searches.line_search`) when ``search``.

    Parameters
    ----------
    problem : ReducedProblem
        With its geometric constraints (convex regions and obstacles).
    base : AccelerationQP
        The smooth problem without them.
    starts : list of ndarray
        QP vectors of ``base`` (route plans').
    geometry : (shape, body, length)
        The protected shape's body-frame vertices, the carried body and the length
        scale.
    solve, settings
        The backend (a callable taking a QP and settings) and its settings.
    budget : int
        Convex steps allowed to the run from each start, and to the search.
    cost_scale : float
        The cost scale of the penalty and of the stationarity test (the route plan's
        cost).
    search : bool
        Whether to run the line-pattern search.

    Returns
    -------
    (Plan or None, str, int)
        The polished plan (``scp`` filled in) if a run converged and passed the
        dense check, else None and why (a step QP without a usable answer too); and
        the convex steps taken in all.
    """
    if budget <= 0:
        return None, "no polish: a step budget of 0", 0
    shape, body, length = geometry
    qp, control = control_qp(base, problem)
    labels = {id(c): len(base.labels) + 1 + i for i, c in enumerate(
        c for c in problem.constraints if isinstance(c, GEOMETRIC))}
    setup = Setup(problem=problem, base=qp, shape=shape, body=body, labels=labels,
                  solve=solve, settings=settings, cost_scale=cost_scale,
                  length_scale=length, poses=control)
    penalty = PENALTY * cost_scale / length
    best: Run | None = None
    errors: list[str] = []
    for start in starts:
        velocity, rate = base.velocities(start)
        c0, th0 = control.poses(start[base.index.centroid], start[base.index.heading],
                                velocity, rate)
        try:
            run = run_exact(setup, c0, th0, [], penalty, max_steps=budget, screen=True)
        except (InfeasibleError, SolverError) as exc:
            # A step QP without a usable answer: a failure of the polish, never a
            # verdict on the problem (the route plan is a plan).
            errors.append(f"{type(exc).__name__}: {exc}")
            continue
        if not run.converged:
            errors.append(f"a polish did not converge in {budget} convex steps (violation "
                          f"{run.violation:.3g} m{', ' + run.worst if run.worst else ''})")
        elif best is None or run.cost < best.cost:
            best = run
    if best is None:
        return None, "; ".join(errors), setup.steps
    shifts = 0
    if search and any(isinstance(c, Obstacle) for c in problem.constraints):
        best, shifts = line_search(setup, best, [], penalty, setup.steps + budget)
    return _plan_of(problem, base, setup, best, penalty, shifts), "", setup.steps


def _plan_of(problem: ReducedProblem, base: AccelerationQP, setup: Setup, run: Run,
             penalty: float, shifts: int) -> Plan:
    """The plan of a converged run, with its :class:`SCPInfo`."""
    # The step's vector starts with the smooth QP's own (the poses, rates and cone
    # auxiliaries): the plan reads it through ``base``'s index. Not recover(): the dense
    # check, not the last step's QP status, says whether the plan holds.
    solution: Solution = run.solution
    assert solution.x is not None
    centroid, heading = base.unpack(solution.x)
    velocity, rate = base.velocities(solution.x)
    info = SCPInfo(
        mode="exact", converged=True, iterations=setup.steps, accepted=run.accepted,
        trust_region=run.trust, qp_time=setup.qp_time, max_violation=run.violation,
        penalty=penalty, history=tuple(run.history), line_shifts_tried=shifts,
        qp_status=f"{solution.solver}: {solution.status.value} ({solution.native_status})",
        qp_statuses=tuple(sorted(setup.statuses.items())))
    return Plan(formation=problem.formation, times=problem.times, centroid=centroid,
                heading=heading, solution=solution, constraints=problem.constraints,
                centroid_rate=velocity, heading_rate=rate, scp=info)
