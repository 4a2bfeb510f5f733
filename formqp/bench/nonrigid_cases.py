"""Formations that scale and shear among walls: the cases of ``scripts/bench_nonrigid.py``
and of the comparison report's section on them.

- ``window``: a 5 × 5 drone grid (1 m spacing, 4 m wide) flies 10 m across a room
  through a 2 m window in a wall. Rigid it cannot pass; as a similarity with
  ``scale=(0.4, 1)`` it may shrink to 1.6 m, pass and spread out again.
- ``two-windows``: 100 drones (a 10 × 10 grid, 9 m wide) through two 4 m windows in two
  walls, 6 m apart sideways, as a similarity with ``scale=(0.3, 1)``.
- ``shear``: a 2 × 4 grid through a channel slanted at atan(0.5) in a 3 m thick wall,
  heading kept within ±0.3 rad. A similarity would have to shrink below ``lo = 0.85``;
  an affine map leans the columns (a shear) and passes with both singular values in
  ``(0.85, 1/0.85)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..model.constraints import Constraint, HeadingRange
from ..model.regions import Obstacle, Region
from ..model.transform import make_deformable_formation
from ..planner import plan

__all__ = ["NONRIGID_CASES", "NonrigidCase", "grid", "ipopt_starts"]


@dataclass(frozen=True)
class NonrigidCase:
    """A scaling or shearing formation among walls.

    Attributes
    ----------
    free : bool
        Whether the benchmark also solves the free per-agent problem (costly for many
        agents).
    also : tuple or None
        Another ``(transform, scale)`` that is expected to find no plan.
    """

    name: str
    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    constraints: tuple[Constraint, ...]
    transform: str
    scale: tuple[float, float]
    duration: float
    heading: tuple[float, float] | None = None
    free: bool = False
    also: tuple[str, tuple[float, float]] | None = None
    obstacles: tuple[Obstacle, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(
            c for c in self.constraints if isinstance(c, Obstacle)))


def grid(nx: int, ny: int) -> NDArray[np.float64]:
    """An ``nx`` × ``ny`` grid of 1 m spacing about the origin, row by row."""
    xs, ys = np.arange(nx) - (nx - 1) / 2, np.arange(ny) - (ny - 1) / 2
    return np.array([(x, y) for y in ys for x in xs])


Vertices = tuple[tuple[float, float], ...]


def _v(points: list[tuple[float, float]]) -> Vertices:
    return tuple((float(x), float(y)) for x, y in points)


def _box(x0: float, y0: float, x1: float, y1: float) -> Vertices:
    return _v([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


def window_case() -> NonrigidCase:
    g = grid(5, 5)
    walls = (Obstacle(_box(-8, -0.1, -1, 0.1)), Obstacle(_box(1, -0.1, 8, 0.1)))
    return NonrigidCase("window", g + [0, -5], g + [0, 5],
                        (Region(_box(-8, -9, 8, 9)), *walls), "similarity", (0.4, 1.0), 10.0,
                        free=True)


def two_windows_case() -> NonrigidCase:
    g = grid(10, 10)
    walls = (Obstacle(_box(-15, -4.1, -5, -3.9)), Obstacle(_box(-1, -4.1, 15, -3.9)),
             Obstacle(_box(-15, 3.9, 1, 4.1)), Obstacle(_box(5, 3.9, 15, 4.1)))
    return NonrigidCase("two-windows", g + [0, -12], g + [0, 12],
                        (Region(_box(-15, -20, 15, 20)), *walls), "similarity", (0.3, 1.0),
                        20.0)


def shear_case() -> NonrigidCase:
    g = grid(2, 4)
    slope, half, width = 0.5, 1.5, 1.3          # channel x = slope·y ± width/2, |y| <= half
    lo, hi = (slope * -half - width / 2, -half), (slope * half - width / 2, half)
    left = Obstacle(_v([(-8, -half), lo, hi, (-8, half)]))
    right = Obstacle(_v([(lo[0] + width, -half), (8, -half), (8, half), (hi[0] + width, half)]))
    return NonrigidCase("shear", g + [-3, -6], g + [3, 6],
                        (Region(_box(-8, -10, 8, 10)), left, right, HeadingRange(-0.3, 0.3)),
                        "affine", (0.85, 1 / 0.85), 10.0, heading=(-0.3, 0.3),
                        also=("similarity", (0.85, 1.0)))


#: The cases by name.
NONRIGID_CASES = {"window": window_case, "two-windows": two_windows_case, "shear": shear_case}


def ipopt_starts(case: NonrigidCase, answer: NDArray[np.float64] | None, steps: int
                 ) -> list[tuple[str, NDArray[np.float64] | None]]:
    """IPOPT's starting paths: formqp's own initial path (the rigid plan of the shape
    shrunk to the lower scale bound, with the true ends) when the case has no heading
    range, else the straight lines; then formqp's ``answer`` when given."""
    starts: list[tuple[str, NDArray[np.float64] | None]] = []
    if case.heading is None:
        f = make_deformable_formation(case.start, case.goal, transform=case.transform,
                                      scale=case.scale)
        lo = case.scale[0]
        shrunk = plan(f.start_centroid + lo * f.offsets, f.goal_centroid + lo * f.offsets,
                      duration=case.duration, steps=steps, constraints=case.constraints)
        guess = shrunk.positions.copy()
        guess[0], guess[-1] = case.start, case.goal
        starts.append(("from the shrunk rigid plan", guess))
    else:
        starts.append(("from the straight lines", None))
    if answer is not None:
        starts.append(("from formqp's answer", answer))
    return starts
