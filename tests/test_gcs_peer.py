"""The GCS peer (``formqp[gcs]``, benchmark only) against the closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

import formqp
from formqp.bench import gcs_peer
from formqp.model.formation import make_formation
from formqp.model.problem import reduced_problem

pytest.importorskip("pydrake")


def test_gcs_in_a_room_finds_the_straight_line():
    """Inside a room and nothing else, the straight move at constant rate is clear:
    GCS's path through the cells (several heading slices) must cost the closed form
    (M|Δc|² + I Δθ²) / (2 t_f), and Drake's objective must agree with the energy
    recomputed from its poses and times."""
    room = formqp.Region([[-4, -3], [4, -3], [4, 3], [-4, 3]])
    start = np.array([[-2.0, -0.5], [-2.0, 0.5]])
    turn = 0.5
    rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    goal = (start - start.mean(0)) @ rot.T + [2.0, 0.8]
    f = make_formation(start, goal)
    problem = reduced_problem(f, 3.0, 20, 0, [room])
    closed = formqp.closed_form(start, goal, 3.0).cost
    r = gcs_peer.solve_gcs(problem, None, math.radians(10.0), zmax=10 * closed)
    assert r.status == "ok"
    assert len(r.path) >= 3  # 0.5 rad crosses slices of 10°
    assert r.cost == pytest.approx(closed, rel=1e-5)
    assert r.drake_cost == pytest.approx(r.cost, rel=1e-6)
    assert r.max_outside <= 1e-6
    # Drake's convex problem on that path alone: the same straight line.
    again = gcs_peer.solve_gcs(problem, None, math.radians(10.0), 10 * closed, route=r.path)
    assert again.route_cost == pytest.approx(closed, rel=1e-5)
