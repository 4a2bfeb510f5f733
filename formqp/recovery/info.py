"""What a plan records about how it was found, beyond the solver's answer."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SCPInfo"]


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
