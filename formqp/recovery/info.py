"""What a plan records about how it was found, beyond the solver's answer."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["RouteInfo", "SCPInfo"]


@dataclass(frozen=True)
class SCPInfo:
    """How a plan with obstacles, regions or corridors was found.

    Attributes
    ----------
    mode : str
        ``"exact"`` (sequential convex programming) or ``"conservative"`` (one QP
        per corridor assignment; exactly one without a corridor).
    converged : bool
        The steps converged and the true constraints hold on the dense check.
    iterations : int
        Convex steps (QPs solved) in total, the corridor and line-pattern searches
        included.
    accepted : int
        Steps accepted.
    trust_region : float
        Final heading trust region Δ (radians); nan in conservative mode.
    qp_time : float
        Total setup and solve time of every QP (seconds).
    max_violation : float
        Largest violation of the geometric constraints on the returned path,
        from the dense check (metres).
    penalty : float
        The slack penalty μ (cost per metre of violation).
    history : tuple of float
        Cost after each accepted step of the final run.
    corridors : tuple of tuple of int
        Per Corridor, the region of each node (the region of the interval that starts
        there; the last node takes the last interval's). A switch node lies in both
        the region before and the one after it.
    switch_nodes : tuple of tuple of int
        Per Corridor, the first node of each region after the first.
    assignments_tried : int
        Corridor assignments solved.
    line_shifts_tried : int
        Obstacle line patterns tried after the first converged plan (each obstacle's
        lines moved one interval earlier or later).
    first_plan_steps : int
        Convex steps taken when the first plan that meets the constraints was found
        (the rest went to the corridor and line-pattern searches); 0 if none was.
    first_plan_time, search_time : float
        Wall time of the first run (to the first plan, or to the failure) and of the
        corridor and line-pattern searches after it (seconds).
    qp_status : str
        Backend, status and native status of the QP whose answer is the plan (the
        last convex step); the plan's own ``solution.status`` says whether the plan
        holds (it passed the dense check), see :func:`formqp.plan`.
    qp_statuses : tuple of (str, int)
        How many convex steps ended with each status.
    """

    mode: str
    converged: bool
    iterations: int
    accepted: int
    trust_region: float
    qp_time: float
    max_violation: float
    penalty: float
    history: tuple[float, ...] = ()
    corridors: tuple[tuple[int, ...], ...] = ()
    switch_nodes: tuple[tuple[int, ...], ...] = ()
    assignments_tried: int = 1
    line_shifts_tried: int = 0
    first_plan_steps: int = 0
    first_plan_time: float = 0.0
    search_time: float = 0.0
    qp_status: str = ""
    qp_statuses: tuple[tuple[str, int], ...] = ()

    def __repr__(self) -> str:
        # The history and the corridor nodes are long: attributes, not the repr.
        regions = f", corridors={len(self.corridors)}" if self.corridors else ""
        return (f"SCPInfo(mode={self.mode!r}, converged={self.converged}, "
                f"iterations={self.iterations}, accepted={self.accepted}, "
                f"qp_time={self.qp_time * 1e3:.1f} ms, max_violation={self.max_violation:.3g}"
                f"{regions}, history=<{len(self.history)} costs>)")


@dataclass(frozen=True)
class RouteInfo:
    """How a plan of the global mode was found: a route through configuration-space
    cells, one QP per route, then the exact mode's polish.

    Attributes
    ----------
    cells : int
        Cells of the finest heading resolution built.
    slice_width : float
        Width of the heading slices of that resolution (radians).
    route : tuple of int
        The chosen route's cells (indices of the cell set).
    route_cells : tuple of tuple of tuple of float
        Each of those cells' polygon, as vertices (for figures).
    route_slices : tuple of tuple of float
        Each of those cells' heading slice ``(lo, hi)`` (radians).
    switch_nodes : tuple of int
        The nodes where the chosen route passes from one cell to the next.
    routes_tried : int
        Routes solved (one convex QP each, plus their re-splits).
    route_qps : int
        Convex QPs solved along all routes.
    route_cost : float
        The chosen route plan's cost, before the polish.
    polished : bool
        The returned plan is the polish (else the route plan: the polish failed or
        was not cheaper).
    polish_steps : int
        Convex steps of the polish (0 if it failed before its first step).
    polish_error : str
        Why the polish did not give a better plan ("" if it did).
    cells_time, graph_time, route_time, polish_time : float
        Wall time of each stage (seconds).
    polish_qps : int
        Convex QPs solved by every polish (each start's first run and searches, and
        the polishes that failed); :attr:`polish_steps` counts the chosen one's.
    polishes : int
        Polishes run (route plans and the given ``initial``, plus the straight line
        when no route plan met the standard constraints).
    """

    cells: int
    slice_width: float
    route: tuple[int, ...]
    route_cells: tuple[tuple[tuple[float, float], ...], ...]
    route_slices: tuple[tuple[float, float], ...]
    switch_nodes: tuple[int, ...]
    routes_tried: int
    route_qps: int
    route_cost: float
    polished: bool
    polish_steps: int
    polish_error: str
    cells_time: float
    graph_time: float
    route_time: float
    polish_time: float
    polish_qps: int = 0
    polishes: int = 0

    def __repr__(self) -> str:
        # The cells' polygons and slices are long: attributes, not the repr.
        return (f"RouteInfo(cells={self.cells}, route=<{len(self.route)} cells>, "
                f"routes_tried={self.routes_tried}, route_cost={self.route_cost:.6g}, "
                f"polished={self.polished}, polish_steps={self.polish_steps}, time="
                f"{(self.cells_time + self.graph_time + self.route_time + self.polish_time):.3g}"
                f" s)")
