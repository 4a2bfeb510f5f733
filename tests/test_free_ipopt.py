"""The free per-agent IPOPT baseline (each agent free, pairwise distances >= lo × start):
checked against closed forms and against formqp's similarity plans where the two problems
coincide (two agents: every pair of distinct points is a similarity image of another)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

import formqp
from formqp.errors import FormationError

pytest.importorskip("casadi")
from formqp.bench.baselines.free_ipopt import solve_free_ipopt

PAIR0 = np.array([[-1.0, 0.0], [1.0, 0.0]])
PAIR1 = np.array([[1.0, 0.3], [-1.0, -0.3]])


def test_unconstrained_is_straight_lines() -> None:
    rng = np.random.default_rng(3)
    p0, p1, m = rng.normal(size=(5, 2)), rng.normal(size=(5, 2)), rng.uniform(0.5, 2, 5)
    sol = solve_free_ipopt(p0, p1, duration=3.0, steps=12, weights=m)
    assert sol.success
    # Closed form: every agent on its straight line at constant speed.
    assert sol.cost == pytest.approx(float(np.sum(m * np.sum((p1 - p0)**2, 1))) / 6.0,
                                     rel=1e-9)
    s = np.linspace(0, 1, 13)[:, None, None]
    np.testing.assert_allclose(sol.positions, (1 - s) * p0 + s * p1, atol=1e-7)


def test_two_agents_match_the_similarity_plan() -> None:
    # The straight lines would meet at the origin; lo = 0.6 keeps them 1.2 m apart.
    sol = solve_free_ipopt(PAIR0, PAIR1, duration=2.0, steps=40, lo=0.6)
    plan = formqp.plan(PAIR0, PAIR1, duration=2.0, steps=40, transform="similarity",
                       scale=(0.6, 1.5), solver="clarabel")
    assert sol.success and sol.min_distance_ratio >= 0.6 - 1e-7
    # Between nodes, by dense samples of the chords: the exact minimum is no larger.
    t = np.linspace(0, 1, 201)[:, None, None]
    rel = sol.positions[:, 0] - sol.positions[:, 1]
    dense = np.linalg.norm(rel[:-1] * (1 - t) + rel[1:] * t, axis=-1) / 2.0
    assert sol.min_segment_ratio <= dense.min() + 1e-12
    assert sol.min_segment_ratio >= dense.min() - 1e-4
    # Nodes only (a relaxation of formqp's continuous bound, and free headings): at most
    # formqp's cost, and close to it.
    assert sol.cost <= plan.cost * (1 + 1e-7)
    assert sol.cost >= plan.cost * (1 - 1e-2)
    assert sol.cost > float(np.sum((PAIR1 - PAIR0)**2)) / 4.0


def test_agents_clear_an_obstacle() -> None:
    wall = formqp.Obstacle([[-0.5, -0.2], [0.5, -0.2], [0.5, 0.2], [-0.5, 0.2]],
                           clearance=0.1)
    p0 = np.array([[-0.2, -2.0], [0.3, -2.0]])
    sol = solve_free_ipopt(p0, p0 + [0, 4], duration=2.0, steps=20, lo=0.5,
                           obstacles=[wall])
    assert sol.success
    t = np.linspace(0, 1, 51)[:, None, None]
    dense = (sol.positions[:-1, None] * (1 - t) + sol.positions[1:, None] * t)
    gap = shapely.distance(shapely.Polygon(wall.array), shapely.points(dense.reshape(-1, 2)))
    assert gap.min() >= 0.1 - 1e-6


@pytest.mark.parametrize(("kw", "text"), [
    ({"lo": 1.5}, "lo must be"),
    ({"steps": 0}, "steps must be"),
    ({"initial": np.zeros((3, 2, 2))}, "initial must be"),
    ({"weights": [1.0, -1.0]}, "weights must be"),
])
def test_bad_input(kw: dict, text: str) -> None:
    with pytest.raises(FormationError, match=text):
        solve_free_ipopt(PAIR0, PAIR1, **kw)


def _slanted_channel() -> tuple[np.ndarray, list]:
    """A 2 × 4 grid and a channel x = y/2 ± 0.65 through a 3 m wall (|y| <= 1.5)."""
    grid = np.array([(x, y) for y in np.arange(4) - 1.5 for x in (-0.5, 0.5)])
    walls = [formqp.Obstacle([[-8, -1.5], [-1.4, -1.5], [0.1, 1.5], [-8, 1.5]]),
             formqp.Obstacle([[-0.1, -1.5], [8, -1.5], [8, 1.5], [1.4, 1.5]])]
    return grid, walls


@pytest.mark.slow
def test_deformable_ipopt_heading_rows_bind() -> None:
    from formqp.bench.baselines.deformable_ipopt import solve_deformable_ipopt
    from formqp.model.transform import lipman

    grid, walls = _slanted_channel()
    kw = {"duration": 10.0, "steps": 20, "transform": "affine", "scale": (0.85, 1 / 0.85),
          "obstacles": walls}
    headings = []
    for heading in (None, (-0.3, 0.3)):
        sol = solve_deformable_ipopt(grid + [-3, -6], grid + [3, 6], heading=heading, **kw)
        assert sol.success
        ab = np.array([lipman(A)[:2] for A in sol.maps])
        headings.append(float(np.abs(np.arctan2(ab[:, 1], ab[:, 0])).max()))
    # Free, the map turns past 0.3 rad in the channel; with the rows it stays within.
    assert headings[0] > 0.3 + 1e-3 and headings[1] <= 0.3 + 1e-7
    plan = formqp.plan(grid + [-3, -6], grid + [3, 6], duration=10.0, steps=20,
                       constraints=[*walls, formqp.HeadingRange(-0.3, 0.3)],
                       transform="affine", scale=(0.85, 1 / 0.85), solver="clarabel")
    # IPOPT's slices are free: at most formqp's cost, and close.
    assert sol.cost <= plan.cost * (1 + 1e-7) and plan.cost <= sol.cost * (1 + 2e-3)


def test_deformable_ipopt_bad_heading() -> None:
    from formqp.bench.baselines.deformable_ipopt import solve_deformable_ipopt
    from formqp.errors import FormqpError

    with pytest.raises(FormqpError, match="heading must be"):
        solve_deformable_ipopt(PAIR0, PAIR1 * 1.1, steps=4, heading=(1.0, -1.0))
