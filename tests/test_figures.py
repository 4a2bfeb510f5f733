"""Figures: the GIF draws the scene of plan.png, boxes and subsets are drawn as stated."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.patches import Polygon

import formqp
from formqp.io import figures

PIL = pytest.importorskip("PIL.Image")


@pytest.fixture(scope="module")
def pipe_plan() -> formqp.Plan:
    # Two agents (a pipe) in a room beside a wall that is not in the way.
    room = formqp.Region([[-3, -3], [3, -3], [3, 3], [-3, 3]])
    wall = formqp.Obstacle([[2.0, -1.0], [2.5, -1.0], [2.5, 1.0], [2.0, 1.0]])
    return formqp.plan([(-1, -1), (0, -1)], [(-1, 1), (0, 1)], duration=2.0, steps=10,
                       constraints=[room, wall])


def test_animation_draws_obstacles_regions_and_the_pipe(pipe_plan):
    _fig, ax, draw, times = figures._animation(pipe_plan, "pipe", frames=5, width=4.0)
    polygons = [p.get_xy()[:-1] for p in ax.patches if isinstance(p, Polygon)]
    for con in pipe_plan.constraints:
        assert any(len(xy) == len(con.array) and np.allclose(np.sort(xy, axis=0),
                                                             np.sort(con.array, axis=0))
                   for xy in polygons), con.label()
    draw(3)
    # The pipe is the segment between the two agents, where they are at that frame.
    pipe = [line for line in ax.lines if line.get_visible() and len(line.get_xdata()) == 2
            and line.get_linewidth() > 2]
    assert len(pipe) == 1
    ends = np.column_stack([pipe[0].get_xdata(), pipe[0].get_ydata()])
    agents = pipe_plan.at(times[3])
    assert np.allclose(np.sort(ends, axis=0), np.sort(agents, axis=0), atol=1e-9)


def test_gif_has_every_frame(pipe_plan):
    gif = figures.render_animation(pipe_plan, frames=6, dpi=40)
    with PIL.open(io.BytesIO(gif)) as im:
        assert im.n_frames == 6


def test_box_edges_leave_out_sides_at_infinity():
    box = formqp.CentroidBox(lower=(-math.inf, -2.0), upper=(math.inf, 2.0))
    edges = figures._box_edges(box, (-10.0, 70.0, -30.0, 30.0))
    assert len(edges) == 2
    assert sorted(float(e[0, 1]) for e in edges) == [-2.0, 2.0]
    assert all(e[:, 0].tolist() == [-10.0, 70.0] for e in edges)
    # A box wholly outside the view draws nothing.
    assert figures._box_edges(formqp.CentroidBox(lower=(100, 100), upper=(101, 101)),
                              (0.0, 1.0, 0.0, 1.0)) == []


def test_many_agents_draw_an_even_subset_of_paths():
    assert figures.shown_agents(30).tolist() == list(range(30))
    shown = figures.shown_agents(1000)
    assert len(shown) == figures._PATHS_SHOWN and shown[0] == 0 and shown[-1] == 999


def test_figure_draws_boxes_and_waypoints():
    start, goal = [(0, 0), (0, 1)], [(4, 0), (4, 1)]
    box = formqp.CentroidBox(lower=(-1, -0.2), upper=(5, 1.0))
    way = formqp.Waypoint(0.5, centroid=(2.0, 0.8))
    p = formqp.plan(start, goal, constraints=[box, way], steps=20)
    fig = figures._figure(p, "t", (8, 4))
    ax = fig.add_subplot()
    figures._trajectory_panel(ax, p, 3)
    labels = ax.get_legend_handles_labels()[1] or [t.get_text() for t in ax.get_legend().texts]
    assert {"centroid", "centroid box", "waypoint (centroid)", "agent 0", "agent 1"} <= set(
        labels)
    boxes = [c for c in ax.collections if isinstance(c, LineCollection)
             and len(c.get_segments()) == 4]
    assert len(boxes) == 1
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
