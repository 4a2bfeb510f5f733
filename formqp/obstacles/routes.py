r"""One convex QP per route of cells: a plan that is clear by construction.

For a route of cells :math:`C_1, \dots, C_m` and switch nodes
:math:`0 < s_1 < \dots < s_{m-1} < K` (:math:`s_0 = 0`, :math:`s_m = K`), nodes
:math:`s_{r-1}, \dots, s_r` lie in :math:`C_r`, so each switch node lies in two
cells. The QP is the problem's own (energy, start and goal poses, the standard
constraints) plus linear rows only:

.. math::

    \min_z \tfrac12 z^\top P z \quad \text{s.t.} \quad l \le A z \le u, \quad
    N_r c_k \le o_r, \quad \theta^{lo}_r \le \theta_k \le \theta^{hi}_r
    \quad (s_{r-1} \le k \le s_r,\; r = 1, \dots, m),

with :math:`N_r, o_r` the half-planes of :math:`C_r`'s polygon and
:math:`[\theta^{lo}_r, \theta^{hi}_r]` its slice. Every interval has both ends in
one cell, which is convex in ``(c, θ)`` and clear, so the whole motion is clear,
between nodes too.

The switch nodes start in proportion to the route's scaled length up to each
crossing point; after a solve they are moved to where the plan's own scaled arc
length puts them (at the optimum of a fixed path the speed is constant), a few
times while the cost falls.

With time phases (:func:`.cells.phased`) the switch between a cell of phase ``p``
and one of phase ``p + 1`` is fixed at phase ``p``'s last node, and the other
switches are placed in the same way within their phase.

Across terrain (cells with a ground factor, :func:`.cells.on_ground`) each interval
is charged by its cell's factor :math:`w_r`
(:func:`formqp.qp.assembly.charge_intervals`, the cost of :mod:`.terrain`), and the
lengths that place the switches count :math:`\sqrt{w_r}` times, since the best split
of the time gives cell r a share :math:`\propto \sqrt{w_r} \ell_r`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..qp.assembly import QP, charge_intervals, stack_csc
from ..solvers.base import Solution, Status
from .cells import CellSet
from .graph import Route, metric

__all__ = ["RoutePlan", "arc_switches", "energy", "initial_switches", "interval_factor",
           "monotone", "refine_switches", "resplit", "route_plan_at", "solve_route"]

#: Re-splits of the time along a route after its first solve.
RESPLITS = 3


@dataclass(frozen=True)
class RoutePlan:
    """The best plan found along one route (``feasible=False``: it ignores the
    standard constraints, see :func:`solve_route`); ``factor``: the ground factor of
    each interval (None: no terrain)."""

    route: Route
    switches: tuple[int, ...]
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    cost: float
    solution: Solution
    qps: int
    feasible: bool = True
    factor: NDArray[np.float64] | None = None


def monotone(nodes: NDArray[np.float64], K: int, lo: int = 0) -> tuple[int, ...]:
    """Switch nodes rounded inside ``lo + 1 … K − 1``, strictly increasing when there
    are nodes enough; else some cells get no interval of their own, and their switch
    node has to lie in three or more cells at once (the QP says whether it can)."""
    m = nodes.size
    out = np.clip(np.round(nodes).astype(int), lo + 1, max(K - 1, lo + 1))
    if m > K - 1 - lo:
        return tuple(int(x) for x in np.maximum.accumulate(np.minimum(out, K)))
    for r in range(1, m):
        out[r] = max(out[r], out[r - 1] + 1)
    for r in range(m - 1, -1, -1):
        out[r] = min(out[r], K - 1 - (m - 1 - r))
        if r + 1 < m:
            out[r] = min(out[r], out[r + 1] - 1)
    return tuple(int(x) for x in out)


def _phase_spans(cells: CellSet | None, route: Route, K: int
                 ) -> list[tuple[int, int, int, int]]:
    """Per time phase of the route: ``(first cell, last cell, first node, last node)``
    (one span over the whole horizon without windows); between spans the switch is
    the phase's last node."""
    if cells is None or not cells.phase_nodes:
        return [(0, len(route.cells) - 1, 0, K)]
    nodes = cells.phase_nodes
    phase = [cells.cells[ci].phase for ci in route.cells]
    spans = []
    first = 0
    for r in range(1, len(phase) + 1):
        if r == len(phase) or phase[r] != phase[first]:
            p = phase[first]
            spans.append((first, r - 1, nodes[p], nodes[p + 1]))
            first = r
    return spans


def _split(cells: CellSet | None, route: Route, K: int,
           place: Callable[[int, int, int, int], NDArray[np.float64]]) -> tuple[int, ...]:
    """Switch nodes: in each phase span ``(a, b, k0, k1)`` those between its cells at
    ``place(a, b, k0, k1)`` (real node numbers), rounded in order inside the span; then
    the span's last node, where the route passes on to the next phase."""
    out: list[int] = []
    spans = _phase_spans(cells, route, K)
    for n, (a, b, k0, k1) in enumerate(spans):
        if b > a:
            out += monotone(place(a, b, k0, k1), k1, k0)
        if n + 1 < len(spans):
            out.append(k1)
    return tuple(out)


def initial_switches(route: Route, scale: float, K: int,
                     cells: CellSet | None = None) -> tuple[int, ...]:
    """Switch nodes in proportion to the scaled length up to each crossing (within
    each time phase of ``cells``, when given)."""
    seg = np.linalg.norm(np.diff(route.points * metric(route.points.shape[1], scale), axis=0),
                         axis=1)
    if cells is not None:
        # Leg r of the polyline lies in the route's cell r.
        seg = seg * np.sqrt([cells.cells[ci].factor for ci in route.cells])
    arc = np.r_[0.0, np.cumsum(seg)]

    def place(a: int, b: int, k0: int, k1: int) -> NDArray[np.float64]:
        # Points a + 1 … b are the crossings inside the span; a and b + 1 its ends.
        total = arc[b + 1] - arc[a]
        frac = ((arc[a + 1:b + 1] - arc[a]) / total if total > 0
                else np.arange(1, b - a + 1) / (b - a + 1))
        return k0 + frac * (k1 - k0)

    return _split(cells, route, K, place)


def _altitude_rows(base: QP, cells: CellSet, route: Route, nodes: list[NDArray],
                   rows: list, cols: list, vals: list, upper: list, count: int) -> int:
    """A 3-D formation's cells are altitude layers too: rows ``floor <= c_z <= ceiling``
    (two one-sided rows each, like the polygon's) appended; the new row count."""
    if base.index.centroid.shape[1] != 3:
        return count
    for ci, at in zip(route.cells, nodes, strict=True):
        cell = cells.cells[ci]
        for sign, bound in ((1.0, cell.ceiling), (-1.0, -cell.floor)):
            if not np.isfinite(bound):
                continue
            rows.append(count + np.arange(at.size))
            cols.append(base.index.centroid[at, 2])
            vals.append(np.full(at.size, sign))
            upper.append(np.full(at.size, bound))
            count += at.size
    return count


def interval_factor(cells: CellSet, route: Route, switches: tuple[int, ...], K: int
                    ) -> NDArray[np.float64]:
    """The ground factor of each interval: that of the route's cell that holds it."""
    bounds = [0, *switches, K]
    out = np.ones(K)
    for r, ci in enumerate(route.cells):
        out[bounds[r]:bounds[r + 1]] = cells.cells[ci].factor
    return out


def _route_qp(base: QP, cells: CellSet, route: Route, switches: tuple[int, ...]) -> QP:
    K = base.problem.steps
    bounds = [0, *switches, K]
    rows, cols, vals, upper = [], [], [], []
    hrows, hlo, hhi = [], [], []
    count = 0
    for r, ci in enumerate(route.cells):
        cell = cells.cells[ci]
        nodes = np.arange(bounds[r], bounds[r + 1] + 1)
        # The start and goal are fixed and clear: they may touch the backed-off cell's
        # outside (the route graph's end tolerance), and a segment from there to a node
        # inside stays within that back-off of the cell.
        nodes = nodes[(nodes > 0) & (nodes < K)]
        e = cell.normals.shape[0]
        rr = count + np.arange(nodes.size * e)
        kk = np.repeat(nodes, e)
        nn = np.tile(cell.normals, (nodes.size, 1))
        rows += [rr, rr]
        cols += [base.index.centroid[kk, 0], base.index.centroid[kk, 1]]
        vals += [nn[:, 0], nn[:, 1]]
        upper.append(np.tile(cell.offsets, nodes.size))
        count += rr.size
        hrows.append(nodes)
        hlo.append(np.full(nodes.size, cell.lo))
        hhi.append(np.full(nodes.size, cell.hi))
    hn = np.concatenate(hrows)
    count = _altitude_rows(base, cells, route, hrows, rows, cols, vals, upper, count)
    hr = count + np.arange(hn.size)
    rows.append(hr)
    cols.append(base.index.heading[hn])
    vals.append(np.ones(hn.size))
    extra = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(count + hn.size, base.n))
    label = len(base.labels)
    factor = interval_factor(cells, route, switches, K)
    if np.any(factor != 1.0):
        base = charge_intervals(base, factor)
    return replace(base, A=stack_csc([base.A, extra]),
                   l=np.concatenate([base.l, np.full(count, -np.inf), np.concatenate(hlo)]),
                   u=np.concatenate([base.u, np.concatenate(upper), np.concatenate(hhi)]),
                   row_owner=np.concatenate([base.row_owner, np.full(extra.shape[0], label)]),
                   # Metres and radians: the user's units.
                   row_unit=None if base.row_unit is None else
                   np.concatenate([base.row_unit, np.ones(extra.shape[0])]),
                   labels=(*base.labels, "route cells"))


def energy(base: QP, centroid: NDArray, heading: NDArray,
           factor: NDArray[np.float64] | None = None) -> float:
    """``Σ_k w_k (M |Δc_k|² + I Δθ_k²) / (2 h_k)`` at the nodes (``w = factor``,
    default 1)."""
    f, dt = base.problem.formation, np.diff(base.problem.times)
    dc, dth = np.diff(centroid, axis=0), np.diff(heading)
    w = 1.0 if factor is None else factor
    return float(np.sum(w * (f.mass * np.einsum("ka,ka->k", dc, dc) + f.inertia * dth**2)
                        / (2.0 * dt)))


def arc_switches(centroid: NDArray, heading: NDArray, switches: tuple[int, ...],
                 scale: float, K: int, cells: CellSet | None = None,
                 route: Route | None = None,
                 timing: Callable[[NDArray], NDArray] | None = None,
                 weighted: bool = True) -> tuple[int, ...]:
    """Switch nodes where the plan's own scaled arc length (each interval's times the
    square root of its ground factor, unless not ``weighted``: constant speed) would
    put them at the best split of the time (within each time phase of ``cells`` along
    ``route``); with ``timing``, at the time fraction it gives for each arc fraction
    instead (one phase only)."""
    step = np.hypot(np.linalg.norm(np.diff(centroid, axis=0), axis=1),
                    scale * np.diff(heading))
    if cells is not None and route is not None and weighted:
        step = step * np.sqrt(interval_factor(cells, route, switches, K))
    arc = np.concatenate([[0.0], np.cumsum(step)])
    if cells is None or route is None or not cells.phase_nodes:
        if arc[-1] <= 0:
            return switches
        frac = arc[list(switches)] / arc[-1]
        return monotone((frac if timing is None else timing(frac)) * K, K)

    def place(a: int, b: int, k0: int, k1: int) -> NDArray[np.float64]:
        now = np.array(switches[a:b], dtype=int)
        total = arc[k1] - arc[k0]
        if total <= 0:
            return now.astype(float)
        return k0 + (arc[now] - arc[k0]) / total * (k1 - k0)

    return _split(cells, route, K, place)


#: Builds the QP of a route with given switch nodes from the problem's own QP.
RouteBuilder = Callable[[QP, CellSet, Route, tuple[int, ...]], QP]
#: The cost of a route QP's solution: ``price(qp, solution, centroid, heading)``.
Price = Callable[[QP, Solution, NDArray, NDArray], float]


def _energy_price(qp: QP, solution: Solution, centroid: NDArray, heading: NDArray) -> float:
    return energy(qp, centroid, heading)


def _solve(base: QP, cells: CellSet, route: Route, switches: tuple[int, ...],
           solve: Callable[[QP], Solution], build: RouteBuilder
           ) -> tuple[NDArray, NDArray, Solution, QP] | None:
    qp = build(base, cells, route, switches)
    solution = solve(qp)
    if solution.x is None or solution.status not in (Status.OPTIMAL, Status.INACCURATE):
        return None
    c, th = qp.unpack(solution.x)
    return c, th, solution, qp


def route_plan_at(base: QP, cells: CellSet, route: Route, switches: tuple[int, ...],
                  solve: Callable[[QP], Solution]) -> RoutePlan | None:
    """The plan along ``route`` with these switch nodes (None if its QP gives none)."""
    got = _solve(base, cells, route, switches, solve, _route_qp)
    if got is None:
        return None
    return RoutePlan(route, switches, got[0], got[1], energy(base, got[0], got[1]), got[2], 1)


def _plan(base: QP, cells: CellSet, route: Route, switches: tuple[int, ...],
          got: tuple[NDArray, NDArray, Solution, QP], qps: int, price: Price | None = None
          ) -> RoutePlan:
    """The route plan of a solve, charged by the ground under each interval (or by
    ``price``)."""
    c, th, sol, qp = got
    factor = interval_factor(cells, route, switches, base.problem.steps)
    plain = bool(np.all(factor == 1.0))
    cost = (price(qp, sol, c, th) if price is not None
            else energy(base, c, th, None if plain else factor))
    return RoutePlan(route, switches, c, th, cost, sol, qps, factor=None if plain else factor)


def solve_route(base: QP, cells: CellSet, route: Route, scale: float,
                solve: Callable[[QP], Solution], bare: QP | None = None, *,
                build: RouteBuilder | None = None, price: Price | None = None,
                timing: Callable[[NDArray], NDArray] | None = None,
                switches: tuple[int, ...] | None = None,
                resplits: int = RESPLITS) -> RoutePlan | None:
    """The cheapest plan found along ``route`` (None if no split gave one).

    With ``bare`` (the same problem without its standard constraints), a split that
    the standard constraints (a speed limit, say) reject is mended first: the bare
    QP is solved on it and the switches moved to that plan's constant-speed split.
    If even then no plan meets them, the bare plan is returned with
    ``feasible=False``: a start for the polish, not a plan.

    ``build`` poses the route QP (default: the nodes in the cells, for velocity
    plans), ``price`` its cost (default :func:`energy`), and ``timing`` maps arc
    fractions to time fractions when the switches are placed and moved (default:
    constant speed); ``switches`` are the first split (default: in proportion to the
    route's length up to each crossing); ``resplits``: how many times the switches
    are moved to the plan's own arc length (:func:`resplit`).
    """
    K = base.problem.steps
    make = build or _route_qp
    if switches is None:
        switches = initial_switches(route, scale, K, cells)
        if timing is not None and not cells.phase_nodes:
            switches = monotone(timing(np.asarray(switches, float) / K) * K, K)
    qps = 1
    got = _solve(base, cells, route, switches, solve, make)
    if got is None and bare is not None:
        loose = _solve(bare, cells, route, switches, solve, make)
        qps += 1
        if loose is None:
            return None
        # Across terrain a speed limit may refuse the split by √w too: then constant
        # speed, which suits it best.
        first = switches
        for weighted in (True, False):
            mended = arc_switches(loose[0], loose[1], first, scale, K, cells, route, timing,
                                  weighted)
            if got is None and mended != switches:
                got = _solve(base, cells, route, mended, solve, make)
                qps += 1
                switches = mended
        if got is None:
            return replace(_plan(base, cells, route, switches, loose, qps, price),
                           feasible=False)
    if got is None:
        return None
    return resplit(base, cells, _plan(base, cells, route, switches, got, qps, price), scale,
                   solve, resplits, build=build, price=price, timing=timing)


def resplit(base: QP, cells: CellSet, best: RoutePlan, scale: float,
            solve: Callable[[QP], Solution], times: int = RESPLITS, *,
            build: RouteBuilder | None = None, price: Price | None = None,
            timing: Callable[[NDArray], NDArray] | None = None) -> RoutePlan:
    """``best`` with its switches moved to where its own scaled arc length puts them
    (:func:`arc_switches`) and solved again, at most ``times`` times while the cost
    falls; ``qps`` counts the new solves too."""
    K = base.problem.steps
    make = build or _route_qp
    route, qps = best.route, best.qps
    seen = {best.switches}
    for _ in range(times):
        switches = arc_switches(best.centroid, best.heading, best.switches, scale, K,
                                cells, route, timing)
        if switches in seen:
            break
        seen.add(switches)
        got = _solve(base, cells, route, switches, solve, make)
        qps += 1
        if got is None:
            break
        trial = _plan(base, cells, route, switches, got, qps, price)
        if trial.cost >= best.cost:
            break
        best = trial
    return replace(best, qps=qps)


def _fixed_switches(cells: CellSet, route: Route) -> set[int]:
    """The switches where the route passes on to the next time phase (fixed at the
    phase's last node)."""
    phase = [cells.cells[ci].phase for ci in route.cells]
    return {j for j in range(len(phase) - 1) if phase[j] != phase[j + 1]}


def refine_switches(base: QP, cells: CellSet, best: RoutePlan,
                    solve: Callable[[QP], Solution], budget: int, *,
                    build: RouteBuilder | None = None, price: Price | None = None
                    ) -> RoutePlan:
    """A pattern search over the switch nodes of a route plan: each switch in turn moved
    by ``±step`` (order kept, phase crossings fixed), a move kept when the plan costs
    less, the step halved from about K/8 to 1 once no move gains; at most ``budget``
    QPs. Where the cost punishes sudden changes (smooth plans: a turn through several
    heading slices bunched into consecutive nodes by the length-proportional split)
    this finds the timing that the split misses."""
    make = build or _route_qp
    cost_of = price or _energy_price
    K = base.problem.steps
    route = best.route
    free = [j for j in range(len(best.switches)) if j not in _fixed_switches(cells, route)]
    seen = {best.switches}
    qps = 0
    step = max(1, K // 8)
    while step >= 1 and qps < budget:
        gained = False
        for j in free:
            for delta in (-step, step):
                sw = list(best.switches)
                sw[j] += delta
                lo = sw[j - 1] + 1 if j > 0 else 1
                hi = sw[j + 1] - 1 if j + 1 < len(sw) else K - 1
                trial = tuple(sw)
                if not lo <= sw[j] <= hi or trial in seen or qps >= budget:
                    continue
                seen.add(trial)
                got = _solve(base, cells, route, trial, solve, make)
                qps += 1
                if got is None:
                    continue
                cost = cost_of(got[3], got[2], got[0], got[1])
                if cost < best.cost:
                    best = RoutePlan(route, trial, got[0], got[1], cost, got[2], best.qps,
                                     best.feasible)
                    gained = True
                    break
        if not gained:
            step //= 2
    return replace(best, qps=best.qps + qps)
