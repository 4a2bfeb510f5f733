"""The searches over discrete choices the steps cannot change: the corridors' switch
nodes and the obstacles' line patterns.

Corridor switches
    The switch nodes start where the route through the overlaps passes each
    overlap's centroid (:func:`formqp.obstacles.setup.corridor_route`), and are then
    improved by a pattern search: move one switch by one node, re-solve (a few
    warm-started SCP steps, or one QP in conservative mode), keep the move while the
    cost falls.

Line patterns
    Which interval's chord wraps round an obstacle's corner is a discrete choice the
    steps cannot change (the wrap is where a line through the corner is active), and
    each choice has its own local optimum, apart by a fraction of a percent. After
    the first converged plan the lines of each obstacle the plan touches
    (:data:`ACTIVE_WITHIN`) are shifted one interval later and earlier, a run of at
    most ``SHIFT_STEPS`` steps starts from the plan with those lines, and a plan
    cheaper by more than ``SHIFT_GAIN`` (relative) replaces the best; this
    repeats until no shift helps. A run stops early once it cannot beat the best
    plan or is back near it (its lines returned to the plan's), and a run that is
    cheaper but out of its steps is finished once the other shifts are spent.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import ConvergenceError, InfeasibleError, SolverError
from ..model.regions import Obstacle
from .exact import SAME_POSE, run_exact
from .rows import Lines, Rows, build_rows
from .setup import Setup
from .step import Run

__all__ = ["line_search", "region_of_nodes", "switch_search"]

#: Convex steps allowed in total, with the corridor and line-pattern searches.
MAX_TOTAL_STEPS = 400
#: Convex steps allowed for one shifted line pattern, and the relative saving that
#: makes it the new best plan (smaller ones are within the convergence tolerance).
SHIFT_STEPS, SHIFT_GAIN = 15, 1e-5
#: Stop a shifted pattern's run once an accepted step leaves its cost no lower than
#: the best plan's and than two accepted steps before (:func:`.exact._hopeless`),
#: and order the shifts by the last one that helped. The runs that ended cheaper,
#: on the door scenario and the held-out cases, had their cost falling by their
#: third accepted step; the ones that ended worse took 4-13 steps each.
HOPELESS = True
#: Shift only the lines of obstacles the best plan touches: some row of their lines
#: within this (relative to the length scale) of active. A row's slack bounds the
#: shape's true gap to the obstacle from below, so an obstacle left out is clear of
#: the plan by more than this on every interval; the plan is then a local optimum
#: whatever that obstacle's lines, and its shifts only re-converge to the same plan
#: (on the 8-box warehouse, 12 of the 16 shifts, each one step and a dense check).
#: None: every obstacle.
ACTIVE_WITHIN: float | None = 1e-3
#: Stop a shifted pattern's run once its cost is above the best plan's by more than
#: this times what its last three accepted steps gained (:func:`.exact._out_of_reach`):
#: its steps gain less and less as it converges. None: only :data:`HOPELESS`.
SHIFT_REACH: float | None = 3.0
#: Stop a shifted pattern's run once an accepted step is back within this of the best
#: plan's poses (relative to the length scale; radians for the heading) while its
#: cost is still at or above the bar (:func:`.exact._returning`): its lines went back
#: to the plan's pattern, and it would converge to the plan again. Such runs took 358
#: of the polish's 1 420 QPs on the held-out and 27 generated cases of
#: ``scripts/bench_global.py``. The bound is the pose tolerance by which two plans are
#: one (:data:`.exact.SAME_POSE`, 1e-3): a run that ended 2.2e-5 cheaper (a clutter at
#: K = 50) had come within 2e-3 of the plan; at 5e-3 the search took 12 % fewer steps
#: and lost that. None: they converge.
RETURN_WITHIN: float | None = SAME_POSE
#: Once no shift from the best plan helps, a shifted pattern's run that ran out of its
#: :data:`SHIFT_STEPS` while cheaper than the bar is finished (as many steps again,
#: from where it stopped) and the search goes on from it if it ends cheaper: on
#: box_on_line_7 of ``scripts/bench_global.py`` (K = 50) such a run was dropped and
#: the search ended 1.7 % above the best known plan. False: dropped.
SHIFT_FINISH = True

#: A run of a mode for switch nodes, from a route, with a step budget.
Runner = Callable[[list[list[int]], tuple[NDArray, NDArray], int], Run]


def switch_search(setup: Setup, run: Runner, best: Run, switches: list[list[int]],
                   steps: int, limit: int = MAX_TOTAL_STEPS
                   ) -> tuple[Run, list[list[int]], int]:
    """Move one switch node by one while the cost falls (each move a run of at most
    ``steps`` steps from the best plan, while fewer than ``limit`` were taken in all);
    the best plan, its switches, and how many assignments were tried (the first one
    included)."""
    K = setup.problem.steps
    tried = 1
    seen = {repr(switches)}
    improved = True
    while improved and setup.steps < limit:
        improved = False
        for cand in _moves(switches, K):
            if repr(cand) in seen or setup.steps >= limit:
                continue
            seen.add(repr(cand))
            tried += 1
            try:
                res = run(cand, (best.centroid, best.heading),
                          min(steps, limit - setup.steps))
            except (InfeasibleError, ConvergenceError):
                continue
            if res.converged and res.cost < best.cost - 1e-9 * setup.cost_scale:
                best, switches, improved = res, cand, True
                break
    return best, switches, tried


def line_search(setup: Setup, best: Run, switches: list[list[int]],
                 penalty: float, limit: int = MAX_TOTAL_STEPS) -> tuple[Run, int]:
    """Shift each obstacle's lines by one interval either way from the best plan and
    keep what is cheaper, until no shift helps or ``limit`` steps were taken in all
    (a shift cut short by it is not converged, so the best plan stands); the best
    plan and the shifts tried.

    After a shift that helped, the same shift is tried first (its reverse is still
    tried: a shift that gained little need not have left the pattern); each shift's
    run stops as soon as its cost shows it will not beat the best plan
    (:data:`HOPELESS`) or it is back near that plan (:data:`RETURN_WITHIN`). Once no
    shift helps, the runs that ran out of their steps while cheaper than the bar are
    finished (:data:`SHIFT_FINISH`)."""
    n_obstacles = sum(isinstance(c, Obstacle) for c in setup.geometric)
    last: tuple[int, int] | None = None
    shifts = 0
    improved = True
    while improved and setup.steps < limit:
        improved = False
        short: list[Run] = []  # runs cut short by SHIFT_STEPS while cheaper than the bar
        rows, lines = build_rows(setup, best.centroid, best.heading, switches, conservative=False)
        if best.angles is not None:
            lines = lines.turned(best.angles)
        moves = [(o, d) for o in _touched(setup, rows, lines, best, n_obstacles)
                 for d in (1, -1)]
        # An obstacle bound on one interval (a moving one's piece) has no pattern to shift.
        spans = np.bincount(lines.obstacle[lines.interval >= 0], minlength=n_obstacles)
        moves = [m for m in moves if spans[m[0]] > 1]
        order = moves if last is None or not HOPELESS else [last, *(m for m in moves
                                                                    if m != last)]
        for obstacle, by in order:
            if setup.steps >= limit:
                break
            shifts += 1
            beat = best.cost * (1.0 - SHIFT_GAIN)
            try:
                res = run_exact(setup, best.centroid, best.heading, switches, penalty,
                             max_steps=min(SHIFT_STEPS, limit - setup.steps),
                             angles=lines.shifted(obstacle, by), screen=True,
                             beat=beat if HOPELESS else None,
                             reach=SHIFT_REACH if HOPELESS else None,
                             back=RETURN_WITHIN if HOPELESS else None)
            except (InfeasibleError, SolverError):
                continue  # a pattern that does not work out; the best plan stands
            if res.converged and res.cost < beat:
                best, improved, last = res, True, (obstacle, by)
                break
            if not res.converged and not res.stalled and res.cost < beat:
                short.append(res)
        if not improved and SHIFT_FINISH:
            best, improved = _finish_short(setup, best, short, switches, penalty, limit)
            last = None if improved else last
    return best, shifts


def _finish_short(setup: Setup, best: Run, short: list[Run], switches: list[list[int]],
                  penalty: float, limit: int) -> tuple[Run, bool]:
    """Finish the runs that ran out of :data:`SHIFT_STEPS` while cheaper than the bar,
    cheapest first (as many steps again, from where each stopped), until one ends
    converged and cheaper than ``best``: that plan and True, else ``best`` and False."""
    for run in sorted(short, key=lambda r: r.cost):
        if setup.steps >= limit:
            break
        try:
            res = run_exact(setup, run.centroid, run.heading, switches, penalty,
                         max_steps=min(SHIFT_STEPS, limit - setup.steps),
                         trust=run.trust, angles=run.angles, screen=True)
        except (InfeasibleError, SolverError):
            continue
        if res.converged and res.cost < best.cost * (1.0 - SHIFT_GAIN):
            return res, True
    return best, False


def _touched(setup: Setup, rows: Rows, lines: Lines, best: Run, n_obstacles: int
             ) -> list[int]:
    """The obstacles whose lines have a row within :data:`ACTIVE_WITHIN` of active at
    the best plan (every obstacle when it is None)."""
    if ACTIVE_WITHIN is None or not lines.size:
        return list(range(n_obstacles))
    on = rows.line >= 0
    value = lines.apply(rows).value(best.centroid, best.heading)[on]
    worst = np.full(n_obstacles, -np.inf)
    np.maximum.at(worst, lines.obstacle[rows.line[on]], value)
    return [int(o) for o in np.flatnonzero(worst >= -ACTIVE_WITHIN * setup.length_scale)]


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


def region_of_nodes(switches: list[list[int]], K: int) -> tuple[tuple[int, ...], ...]:
    out = []
    for sw in switches:
        region = np.searchsorted(np.asarray(sw, dtype=int), np.arange(K + 1), side="right")
        region[K] = region[K - 1] if K else region[K]
        out.append(tuple(int(r) for r in region))
    return tuple(out)
