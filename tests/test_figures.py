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


# ---------------------------------------------------------------------------
# Figures as matplotlib objects, what their keys explain, the 3-D figure and GIF


def _labels(ax) -> list[str]:
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


@pytest.fixture(scope="module")
def global_plan() -> formqp.Plan:
    box = formqp.Obstacle([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]], clearance=0.15)
    p = formqp.plan([[-2.5, -0.6], [-2.5, 0.6]], [[2.5, -0.6], [2.5, 0.6]], 4.0, 20,
                    constraints=[box])
    assert p.route is not None
    return p


def test_plan_figure_is_a_figure_and_its_png_is_the_same_drawing(global_plan):
    from matplotlib.figure import Figure

    fig = figures.plan_figure(global_plan, title="box")
    assert isinstance(fig, Figure)
    left, top, bottom = fig.axes
    assert (left.get_xlabel(), left.get_ylabel()) == ("x (m)", "y (m)")
    assert top.get_ylabel() == "centroid (m)" and bottom.get_xlabel() == "time (s)"
    assert fig.get_suptitle() == f"box: J = {global_plan.cost:.6g}"
    png = figures.to_png(fig, dpi=50)
    with PIL.open(io.BytesIO(png)) as im:
        assert im.size == (550, 240)
    with PIL.open(io.BytesIO(figures.render_figure(global_plan, dpi=50))) as im:
        assert im.size == (550, 240)


def test_the_figure_keys_route_cells_clearance_start_and_goal(global_plan):
    ax = figures.plan_figure(global_plan).axes[0]
    labels = _labels(ax)
    for key in ("route cell (centroid region)", "clearance", "obstacle", "start", "goal",
                "centroid", "agent 0", "agent 1"):
        assert key in labels, labels
    # The clearance outline is the obstacle grown by 0.15 m (dashed, no fill).
    dashed = [p for p in ax.patches if isinstance(p, Polygon) and p.get_linestyle() == "--"]
    (outline,) = dashed
    xy = outline.get_xy()
    assert xy[:, 0].min() == pytest.approx(-0.65, abs=1e-9)
    assert xy[:, 1].max() == pytest.approx(0.65, abs=1e-9)
    # One cell polygon per route cell, as given by the route.
    cells = [a for a in ax.get_children() if isinstance(a, Polygon) and a.get_zorder() == 0]
    assert len(cells) == len(global_plan.route.route_cells)
    assert np.allclose(cells[0].get_xy()[:-1], global_plan.route.route_cells[0])
    # Start and goal: hollow circles at the start, crosses at the goal.
    marks = [c for c in ax.collections if c.get_offsets().shape == (2, 2)]
    offsets = [np.asarray(c.get_offsets()) for c in marks]
    f = global_plan.formation
    assert any(np.allclose(o, f.start) for o in offsets)
    assert any(np.allclose(o, f.goal) for o in offsets)


def test_plan_plot_draws_on_given_axes_and_makes_its_own(global_plan):
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    assert global_plan.plot(ax) is ax
    assert ax.get_xlabel() == "x (m)" and "start" in _labels(ax)
    assert len(ax.patches) >= 2  # the obstacle and its clearance
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    own = global_plan.plot(snapshots=2)
    assert isinstance(own, Axes) and own.get_title() == "trajectory (2 snapshots)"
    plt.close(own.get_figure())


@pytest.fixture(scope="module")
def drone_plan() -> formqp.Plan:
    shape = np.array([[-1, -1, 0], [1, -1, 1], [1, 1, 0], [-1, 1, 1]], dtype=float)
    yaw = math.radians(90.0)
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                    [0, 0, 1]])
    start = shape + [0, 0, 1]
    goal = (start - start.mean(axis=0)) @ rot.T + [8, 0, 11.5]
    return formqp.plan(start, goal, duration=10.0, steps=20,
                       constraints=[formqp.Waypoint(5.0, centroid=(4.0, 0.0, 6.5))])


def test_3d_figure_has_units_colour_key_altitude_and_yaw(drone_plan):
    fig = figures.plan_figure_3d(drone_plan, title="drones")
    view, top, xy, up, yaw = fig.axes
    assert xy.get_ylabel() == "centroid (m)"
    assert view.name == "3d"
    assert (view.get_xlabel(), view.get_ylabel(), view.get_zlabel()) == ("x (m)", "y (m)",
                                                                         "z (m)")
    assert {"agent 0", "agent 1", "agent 2", "agent 3", "start", "goal", "centroid"} <= set(
        _labels(view))
    assert (top.get_xlabel(), top.get_ylabel()) == ("x (m)", "y (m)")
    assert up.get_ylabel() == "altitude z (m)" and yaw.get_ylabel().startswith("yaw (deg)")
    # The panels draw the pose: altitude from 1.5 m to 11.5 m, yaw to 90 degrees.
    (alt,) = [line for line in up.lines if line.get_label() == "centroid z"]
    t, z = alt.get_data()
    _, yaws = drone_plan.pose(np.asarray(t))
    centre, _ = drone_plan.pose(np.asarray(t))
    assert np.allclose(z, centre[:, 2]) and z[0] == pytest.approx(1.5)
    (turn,) = [line for line in yaw.lines if line.get_label() == "yaw"]
    assert np.allclose(turn.get_ydata(), np.degrees(yaws)) and turn.get_ydata()[-1] == (
        pytest.approx(90.0))
    # The waypoint is on the altitude panel, at its height.
    stars = [line for line in up.lines if line.get_marker() == "*"]
    assert stars and stars[0].get_ydata()[0] == pytest.approx(6.5)
    with PIL.open(io.BytesIO(figures.render_figure_3d(drone_plan, dpi=40))) as im:
        assert im.size == (560, 216)


def test_3d_gif_moves_the_agents_where_the_plan_puts_them(drone_plan):
    _fig, _ax, draw, times = figures._animation_3d(drone_plan, "drones", frames=7, width=4.0)
    agents = next(c for c in _ax.collections if len(c._offsets3d[0]) == 4)
    draw(4)
    x, y, z = (np.asarray(v) for v in agents._offsets3d)
    assert np.allclose(np.column_stack([x, y, z]), drone_plan.at(times[4]))
    gif = figures.render_animation(drone_plan, frames=5, dpi=40)
    with PIL.open(io.BytesIO(gif)) as im:
        assert im.n_frames == 5
