r"""Exact mode: sequential convex programming (SCP) for a fixed corridor assignment.

Start from the unconstrained optimum (or a given route; a corridor starts on the
route through the overlaps of its regions), with every obstacle line picked from the
geometry (:mod:`formqp.obstacles.rows`). At each step solve the step QP
(:mod:`formqp.obstacles.step`): the rows linearised about the current poses and
lines, a heading trust region, one slack per line and interval under an exact
penalty ``μ Σ s`` (the true penalty is then the sum over lines of their largest
violation). The step is accepted when the true penalised cost falls by at least a
tenth of what the QP predicted. A rejected step is tried once more through a
second-order correction (one step on the turned lines from the trial point, since
their small linearisation error times μ can outweigh the gain); then both trust
regions halve (with :data:`TRUST_FIRST` off, a retry with the linearisation's
remainder bounds added to every row comes first: they make each row a majorant of
the true one, so a retry with zero slack is truly feasible, but they are cones). In
the runs that start from a plan, region rows far inside their edges are left out of a
step, and put back when the step comes near them. Both trust regions grow on good
steps that reach them. After each step every line is kept as
turned or picked afresh from the geometry, whichever the iterate violates less. A
run ends once the steps have converged *and* the true constraints hold on the
recovered paths, checked densely between nodes by :mod:`formqp.recovery.checks`.
When the steps settle while the rows still violate, no nearby plan meets the
constraints: that is reported as infeasible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..solvers.base import Solution
from .rows import Lines, Rows, better_lines, build_rows
from .setup import Setup, path_cost
from .step import Run, accepted_step, heading_curvature, step_qp

__all__ = ["SAME_POSE", "near_poses", "run_exact"]

#: Initial, largest and smallest heading trust region (radians).
TRUST_START, TRUST_MAX, TRUST_MIN = 0.5, math.pi / 2, 1e-7
#: Initial and largest trust region of the obstacle lines' angles (radians).
LINE_TRUST_START, LINE_TRUST_MAX = 0.03, 0.5
#: Initial line trust region of a run that starts from a plan with its own lines (a
#: route plan's polish, a re-planning tick, not a shifted line pattern): its lines
#: are near their place, and its steps were accepted with a ratio near 1 while the
#: trust region doubled from :data:`LINE_TRUST_START`. (On shifted patterns too it
#: missed the door's cheaper wrap, by 0.08 %; four times it lost 0.24 % on a box.)
#: None: :data:`LINE_TRUST_START` for every run.
PLAN_LINE_TRUST: float | None = 0.06
#: Step acceptance and trust-region thresholds on actual / predicted decrease.
ACCEPT, SHRINK, GROW = 0.1, 0.25, 0.75
#: Two converged plans are one when their poses agree to this (relative to the length
#: scale; radians for the heading; :func:`near_poses`): distinct local optima differ in
#: poses by the length of a wrap.
SAME_POSE = 1e-3
#: Convergence: predicted decrease below this, relative to the cost scale.
STATIONARY_TOL = 1e-6
#: The dense check accepts violations up to this (relative to the length scale).
FEASIBLE_TOL = 1e-9
#: The steps count as settled at a violation when, over this many accepted steps, the
#: total violation fell by less than this fraction.
STALL_STEPS, STALL_DROP = 10, 1e-3
#: In a run that starts from a plan (the line-pattern search), region rows farther
#: than this inside their edges (relative to the length scale) are left out of a step
#: (on the door most of the room's rows, rarely active); a step that comes within half
#: of it of one of them is solved again with every row. Not in the first run: it
#: starts far from the plan, and its path of steps is sensitive to any change.
SCREEN = 0.3
#: Obstacle rows far from the shape are left out too, not only region rows: in a
#: warehouse most boxes are far from most intervals.
SCREEN_LINES = True
#: The second-order correction's QP is screened as the step's is: in clutter it had
#: every row (7 285 against the step's 5 661 on a 7-obstacle case) and cost as much.
SCREEN_FIX = True
#: A rejected step shrinks the trust regions at once instead of being tried again with
#: the remainder bounds first. Those bounds are second-order cones: the retry went to
#: Clarabel, 8× a linear step's time (25 ms against 3 ms on the box off the line, where
#: two retries were a quarter of the polish's QP time), and came back inaccurate.
#: Measured on the 6 held-out and 55 generated feasible cases: median 0.95× the time,
#: 2.6 % more QPs, seven costs lower (up to 0.16 %) and two higher by 3e-7 at most.
TRUST_FIRST = True
#: Each step QP carries the heading block of the Lagrangian's Hessian, from the
#: multipliers of the last accepted step (:func:`.step.heading_curvature`): an SQP
#: step in the headings instead of a plain linearisation. Where a plan slides along an
#: obstacle the plain steps converged linearly (on the box off the line each 0.65 of
#: the one before, along one direction; the shifted patterns' runs took 9-15 steps).
CURVATURE = True


@dataclass
class _State:
    """The current iterate of one run, its rows and lines, and the trust regions."""

    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    rows: Rows
    lines: Lines
    merit: float
    trust: float
    line_trust: float
    remainder: float = 0.0
    solution: Solution | None = None
    accepted: int = 0
    slack: float = math.inf
    history: list[float] = field(default_factory=list)
    slacks: list[float] = field(default_factory=list)
    screen: bool = False
    multipliers: NDArray[np.float64] | None = None   # per row of ``rows``, at the iterate


class _Answer(NamedTuple):
    """A step QP's answer: the lines' angles, the solution and poses, the rows'
    multipliers (one per row asked for; zero on rows left out) and the model's value
    (the QP's objective with the curvature's constant)."""

    angles: NDArray[np.float64]
    solution: Solution
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    multipliers: NDArray[np.float64]
    model: float


@dataclass
class _Trial:
    """A step's trial point, on its turned lines, and how well the QP predicted it."""

    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    lines: Lines
    rows: Rows
    solution: Solution
    predicted: float
    ratio: float
    moved: float
    multipliers: NDArray[np.float64]


def _stalled(violations: Sequence[float], floor: float) -> bool:
    """The last ``STALL_STEPS + 1`` accepted steps all violate by more than ``floor``
    and the violation fell by less than ``STALL_DROP`` (relative) over them."""
    last = violations[-STALL_STEPS - 1:]
    return (len(violations) > STALL_STEPS and min(last) > floor
            and last[0] - last[-1] <= STALL_DROP * last[0])


def _hopeless(history: Sequence[float], beat: float, tol: float) -> bool:
    """After three accepted steps or more, the cost is at or above ``beat`` and no
    lower than two accepted steps before: the run is heading for a plan no cheaper
    than ``beat``. (A shifted pattern's first steps restore its clearance and raise
    the cost; the runs that end cheaper fall again by their third step.)"""
    return len(history) >= 3 and history[-1] >= beat and history[-1] > history[-3] - tol


def _new_violation(st: _State, floor: float) -> bool:
    """The last accepted step brought the only violation: the iterate before it met
    its rows. A step on lines turned far (their trust region grows to half a radian)
    can leave a linearisation error that its tiny predicted gain does not show; the
    next step removes it, so this is no stationary point that violates. (Seen on the
    8-box warehouse at K = 400, where it ended a polish one step from its plan.)"""
    return len(st.slacks) >= 2 and st.slacks[-2] <= floor


def _out_of_reach(history: Sequence[float], beat: float, reach: float) -> bool:
    """After four accepted steps or more, the cost is above ``beat`` by more than
    ``reach`` times what the last three steps gained: the run's steps, which gain less
    and less as it converges, would need that many more at that rate."""
    return (len(history) >= 4 and history[-1] > beat
            and history[-1] - beat > reach * (history[-4] - history[-1]))


def near_poses(setup: Setup, a: tuple[NDArray, NDArray], b: tuple[NDArray, NDArray],
               tol: float) -> bool:
    """Whether the poses ``a`` and ``b`` (centroids, headings) agree to ``tol``: of the
    length scale for the centroids, radians for the headings."""
    return bool(np.abs(a[0] - b[0]).max() <= tol * setup.length_scale
                and np.abs(a[1] - b[1]).max() <= tol)


def _returning(setup: Setup, st: _State, start: tuple[NDArray, NDArray], beat: float,
               back: float) -> bool:
    """The cost is at or above ``beat`` and the poses are back within ``back``
    (:func:`near_poses`) of the run's start: a run from a plan on a shifted line
    pattern whose lines went back to the plan's is returning to it."""
    return st.history[-1] >= beat and near_poses(setup, (st.centroid, st.heading), start,
                                                 back)


def _merit(setup: Setup, rows: Rows, centroid: NDArray, heading: NDArray,
           penalty: float) -> float:
    return path_cost(setup, centroid, heading) + penalty * rows.violation(centroid, heading)


def _screened_step(setup: Setup, st: _State, penalty: float, rows: Rows | None = None,
                   at: tuple[NDArray, NDArray] | None = None, fixed: bool = False) -> _Answer:
    """The step QP's answer from ``at`` on ``rows`` (default: the state's; ``fixed``:
    the lines held, no remainder bounds or curvature, as in a second-order
    correction) with the rows farther than ``SCREEN`` inside their lines left out;
    when the answer comes within half that of one of them (on the lines as the step
    turned them), solved again with every row."""
    L = setup.length_scale
    margin = SCREEN * L
    rows = st.rows if rows is None else rows
    centroid, heading = (st.centroid, st.heading) if at is None else at
    lines, line_trust, remainder = (None, 0.0, 0.0) if fixed else \
        (st.lines, st.line_trust, st.remainder)
    known = None if fixed or not CURVATURE else st.multipliers
    far = rows.value(centroid, heading) < -margin
    if not SCREEN_LINES:
        far &= rows.line < 0
    screen = st.screen and (SCREEN_FIX or not fixed)
    tries = ((rows.subset(~far), np.flatnonzero(~far)), (rows, np.arange(rows.size))) \
        if far.any() and screen else ((rows, np.arange(rows.size)),)
    for some, where in tries:
        curvature = None if known is None else \
            heading_curvature(setup, some, known[where], heading)
        qp, cols = step_qp(setup, some, centroid, heading, st.trust, penalty, remainder,
                            lines, line_trust, curvature=curvature)
        step = setup.run_qp(qp)
        x = accepted_step(setup, step, "exact mode step")
        c, th = qp.unpack(x)
        xi = cols.read(x, "xi")
        angles = st.lines.angle
        if xi.size:
            # A line with every row left out is free in the QP: it keeps its angle.
            held = np.ones(xi.size, bool)
            held[some.line[some.line >= 0]] = False
            angles = np.where(held, st.lines.angle, xi / L)
        if some is rows:
            break
        turned = st.lines.turned(angles).apply(rows) if xi.size else rows
        if turned.value(c, th)[far].max() < -0.5 * margin:
            break
    multipliers = np.zeros(rows.size)
    y = step.row_multipliers()
    if y is not None:
        first = setup.base.A.shape[0]
        multipliers[where] = np.maximum(y[first:first + some.size], 0.0)
    model = step.objective + (0.0 if curvature is None else curvature.quadratic(heading))
    return _Answer(angles, step, c, th, multipliers, model)


def _trial(setup: Setup, st: _State, penalty: float, tol: float, limit: int) -> _Trial:
    """Solve the step QP at ``st`` and evaluate its point; a poor step on turning lines
    gets one second-order correction while fewer than ``limit`` steps were taken."""
    answer = _screened_step(setup, st, penalty)
    c, th, step = answer.centroid, answer.heading, answer.solution
    lines, rows = st.lines, st.rows
    if st.line_trust > 0.0:
        lines = st.lines.turned(answer.angles)
        rows = lines.apply(st.rows)
    predicted = st.merit - answer.model
    moved = float(np.abs(th - st.heading).max(initial=0.0))
    merit = _merit(setup, rows, c, th, penalty)
    ratio = (st.merit - merit) / predicted if predicted > tol else 1.0
    if st.line_trust > 0.0 and ratio < ACCEPT and predicted > tol and setup.steps < limit:
        # Second-order correction: the turned lines' linearisation error, small but
        # times the penalty, can outweigh the gain; one step on the turned lines from
        # the trial point removes it.
        fix = _screened_step(setup, st, penalty, rows, (c, th), fixed=True)
        gain = (st.merit - _merit(setup, rows, fix.centroid, fix.heading, penalty)) / predicted
        if gain >= ACCEPT:
            c, th, step, ratio = fix.centroid, fix.heading, fix.solution, gain
    return _Trial(c, th, lines, rows, step, predicted, ratio, moved, answer.multipliers)


def _advance(setup: Setup, st: _State, trial: _Trial, switches: Sequence[Sequence[int]],
             penalty: float) -> None:
    """Accept or reject ``trial`` and resize the trust regions."""
    ratio = trial.ratio
    if ratio < ACCEPT:
        # Rejected: smaller steps (without TRUST_FIRST, first a retry with the
        # remainder bounds).
        if st.remainder == 0.0 and not TRUST_FIRST:
            st.remainder = 1.0
        else:
            st.trust *= 0.5
        st.line_trust *= 0.5
        return
    if st.line_trust > 0.0 and ratio > GROW \
            and np.abs(trial.lines.angle - st.lines.angle).max() >= 0.9 * st.line_trust:
        st.line_trust = min(2.0 * st.line_trust, LINE_TRUST_MAX)
    st.remainder = 0.0
    st.centroid, st.heading, st.solution = trial.centroid, trial.heading, trial.solution
    st.multipliers = trial.multipliers
    st.accepted += 1
    st.history.append(path_cost(setup, st.centroid, st.heading))
    st.rows, st.lines = better_lines(setup, st.centroid, st.heading, switches, trial.lines)
    # The rows' true violation, not the step's slack: a pessimistic linearisation may
    # need slack where the iterate needs none.
    st.slack = st.rows.violation(st.centroid, st.heading)
    st.slacks.append(st.slack)
    st.merit = path_cost(setup, st.centroid, st.heading) + penalty * st.slack
    if ratio > GROW and trial.moved >= 0.9 * st.trust:
        st.trust = min(2.0 * st.trust, TRUST_MAX)
    elif ratio < SHRINK:
        st.trust *= 0.5


def run_exact(setup: Setup, centroid: NDArray, heading: NDArray,
           switches: Sequence[Sequence[int]], penalty: float, max_steps: int,
           trust: float = TRUST_START, angles: NDArray | None = None,
           screen: bool = False, beat: float | None = None,
           reach: float | None = None, back: float | None = None) -> Run:
    """SCP from (centroid, heading) for a fixed corridor assignment, for at most
    ``max_steps`` convex steps; the obstacle lines start from ``angles`` if given,
    else from the geometry of the start; with ``screen``, far region rows are left
    out of the steps (:data:`SCREEN`); with ``beat``, the run stops unconverged once
    it is :func:`_hopeless` of a cost below it, with ``reach`` too once it is
    :func:`_out_of_reach` of it, and with ``back`` once it is :func:`_returning` to
    its start."""
    c, th = centroid.copy(), heading.copy()
    rows, lines = build_rows(setup, c, th, switches, conservative=False)
    if angles is not None:
        lines = lines.turned(angles)
        rows = lines.apply(rows)
    line_trust = PLAN_LINE_TRUST if screen and angles is None \
        and PLAN_LINE_TRUST is not None else LINE_TRUST_START
    st = _State(c, th, rows, lines, _merit(setup, rows, c, th, penalty), trust,
                line_trust if lines.size else 0.0, screen=screen)
    tol = STATIONARY_TOL * setup.cost_scale
    floor = 1e-6 * setup.length_scale
    limit = setup.steps + max_steps
    trial: _Trial | None = None
    while setup.steps < limit:
        trial = _trial(setup, st, penalty, tol, limit)
        accepted = st.accepted
        _advance(setup, st, trial, switches, penalty)
        if beat is not None and st.accepted > accepted and (
                _hopeless(st.history, beat, tol)
                or (reach is not None and _out_of_reach(st.history, beat, reach))
                or (back is not None and _returning(setup, st, (centroid, heading), beat,
                                                    back))):
            break
        if trial.predicted <= tol or st.trust < TRUST_MIN:
            viol, worst = setup.dense_violation(st.centroid, st.heading)
            if st.solution is not None and viol <= FEASIBLE_TOL * setup.length_scale:
                return _outcome(setup, st, st.solution, True, viol, worst)
            if trial.predicted <= tol and st.slack > floor and not _new_violation(st, floor):
                # A stationary point of the penalised problem that still violates:
                # no nearby plan meets the constraints.
                break
            if st.trust < TRUST_MIN:
                break
        if _stalled(st.slacks, floor):
            # The violation has stopped falling: the steps settled where it stays.
            break
    assert trial is not None, "an SCP run takes at least one step"
    viol, worst = setup.dense_violation(st.centroid, st.heading)
    settled = (trial.predicted <= tol or st.trust < TRUST_MIN or _stalled(st.slacks, floor))
    return _outcome(setup, st, st.solution or trial.solution, False, viol, worst, settled)


def _outcome(setup: Setup, st: _State, solution: Solution, converged: bool, viol: float,
             worst: str, stalled: bool = False) -> Run:
    return Run(st.centroid, st.heading, path_cost(setup, st.centroid, st.heading), solution,
                converged, st.trust, st.accepted, viol, worst, st.slack, st.history,
                stalled=stalled, angles=st.lines.angle)
