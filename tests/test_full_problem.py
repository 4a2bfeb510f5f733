"""The reduction checked against the full, unreduced problem (2N states, IPOPT)."""

from __future__ import annotations

import numpy as np
import pytest
from solved_problems import EXAMPLE_GOAL, EXAMPLE_START, rotate

import formqp
from formqp.bench.baselines.full_problem import rigidity_edges, solve_full

pytest.importorskip("casadi")


def _random_motion(n: int, seed: int):
    rng = np.random.default_rng(seed)
    start = rng.normal(size=(n, 2)) * rng.uniform(0.5, 3.0)
    goal = rotate(start - start.mean(0), rng.uniform(-2.5, 2.5)) + start.mean(0) + rng.normal(
        size=2) * 3
    weights = rng.uniform(0.5, 2.0, size=n)
    return start, goal, weights


@pytest.mark.parametrize("n", [2, 3, 4, 10])
def test_full_problem_reaches_the_reduced_cost(n):
    start, goal, weights = _random_motion(n, seed=n)
    if n == 2:
        start, goal, weights = EXAMPLE_START, EXAMPLE_GOAL, None
    reduced = formqp.plan(start, goal, duration=2.0, steps=40, weights=weights)
    gaps = []
    for steps in (20, 40):
        full = solve_full(start, goal, duration=2.0, steps=steps, weights=weights)
        assert full.success, full.status
        assert full.distance_error <= 1e-7
        # Chords are shorter than arcs: the full discrete optimum is a little lower.
        gaps.append(reduced.cost - full.cost)
    assert gaps[0] > 0 and gaps[1] > 0
    assert gaps[1] <= 1e-3 * reduced.cost
    # O(h²): halving the step divides the gap by about four.
    assert 3.0 <= gaps[0] / gaps[1] <= 5.0


def test_rigidity_edges_are_minimally_rigid():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(12, 2))
    edges = rigidity_edges(pts)
    assert edges.shape == (2 * 12 - 3, 2)
    # Infinitesimal rigidity: the rigidity matrix has rank 2N − 3.
    rows = np.zeros((len(edges), 24))
    for r, (i, j) in enumerate(edges):
        d = pts[i] - pts[j]
        rows[r, 2 * i:2 * i + 2] = d
        rows[r, 2 * j:2 * j + 2] = -d
    assert np.linalg.matrix_rank(rows) == 2 * 12 - 3
