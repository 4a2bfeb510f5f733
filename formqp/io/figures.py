"""Figures of a plan, drawn like the paper's: agent paths dotted, the centroid path in
red, snapshots of the formation as the rigid body, and beside them the centroid
coordinates and the heading against time (two panels sharing the time axis); plus a
GIF of the motion.

Both draw the same scene: safe regions and corridor regions (green), obstacles (dark
grey), a centroid box (dashed blue), waypoints (stars) and the moving body (the carried
polygon, else the hull of the agents: for two agents the pipe between them). Agents are
named in a legend up to ten of them, and by a colour bar above that; with many agents
only a few snapshots and an evenly spread subset of the paths are drawn.

Only the Agg canvas is used (no pyplot, no display), so figures can be drawn in
worker processes and threads.
"""

from __future__ import annotations

import io
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from numpy.typing import NDArray

from ..geometry import convex_hull
from ..model.constraints import CentroidBox, HeadingRange, Waypoint
from ..model.regions import Corridor, Obstacle, Region
from ..recovery.checks import shape_at
from ..recovery.trajectory import Trajectory

# Figures take any Trajectory (Plan.plot draws through this module, so this one cannot
# import Plan); a plan's cost and route are read where they exist.

__all__ = ["agent_colors", "deformable_figure", "draw_plan", "draw_plan_3d",
           "draw_route_cells", "plan_figure", "plan_figure_3d", "render_animation",
           "render_figure", "render_figure_3d", "shown_agents", "to_png"]

# Above this many agents the picture is thinned: few snapshots, a subset of the paths.
_MANY_AGENTS = 12
# Up to this many agents each has its own legend entry; above, a colour bar.
_LEGEND_AGENTS = 10
# Paths drawn at most (evenly spread over the agents) when there are many.
_PATHS_SHOWN = 24
_BOX_STYLE: dict[str, Any] = {"edgecolor": "tab:blue", "linestyle": "--", "linewidth": 1.2,
                              "facecolor": "none", "zorder": 2}
_WAYPOINT_STYLE: dict[str, Any] = {"marker": "*", "color": "black", "markersize": 11,
                                   "linestyle": "none", "zorder": 5}


def _marker_size(n: int) -> float:
    """Agent marker area: large for a few agents, shrinking so many do not merge."""
    return max(2.0, min(28.0, 400.0 / n))


def _cmap_name(n: int) -> str:
    return "tab10" if n <= _LEGEND_AGENTS else "viridis"


def _colors(n: int) -> NDArray[np.float64]:
    from matplotlib import colormaps

    cmap = colormaps[_cmap_name(n)]
    return np.asarray(cmap(np.linspace(0, 1, n) if n > _LEGEND_AGENTS else np.arange(n)))


def agent_colors(n: int) -> list[str]:
    """The agents' colours as ``#rrggbb`` (those of the figures: tab10 up to ten
    agents, viridis above)."""
    from matplotlib.colors import to_hex

    return [to_hex(c) for c in _colors(n)]


def shown_agents(n: int) -> NDArray[np.int64]:
    """Indices of the agents whose paths are drawn: all, or an even spread of them."""
    if n <= 2 * _PATHS_SHOWN:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, _PATHS_SHOWN).round().astype(np.int64))


def _draw_body(ax: Axes, points: NDArray[np.float64], alpha: float) -> None:
    outline = convex_hull(points)
    if len(outline) >= 3:
        ax.add_patch(Polygon(outline, closed=True, facecolor="0.6", edgecolor="0.2",
                             alpha=alpha, linewidth=0.8))
    elif len(outline) == 2:
        ax.plot(outline[:, 0], outline[:, 1], color="0.2", linewidth=2.0, alpha=min(1, 2 * alpha))


def _box_edges(box: CentroidBox, view: tuple[float, float, float, float]
               ) -> list[NDArray[np.float64]]:
    """The finite sides of a centroid box as segments, cut at the view's edges (a side
    at infinity is no side)."""
    x0, x1, y0, y1 = view
    lo = (max(box.lower[0], x0), max(box.lower[1], y0))
    hi = (min(box.upper[0], x1), min(box.upper[1], y1))
    if lo[0] > hi[0] or lo[1] > hi[1]:
        return []
    edges = []
    for x in (box.lower[0], box.upper[0]):
        if math.isfinite(x):
            edges.append(np.array([[x, lo[1]], [x, hi[1]]]))
    for y in (box.lower[1], box.upper[1]):
        if math.isfinite(y):
            edges.append(np.array([[lo[0], y], [hi[0], y]]))
    return edges


def _draw_areas(ax: Axes, con: Any, duration: float | None = None) -> list[str]:
    """Draw ``con`` if it is an area: a region or a corridor's regions (green outlines),
    an obstacle (dark grey) and the band of its clearance (dashed: no part of the body
    may enter it); with the plan's ``duration``, an obstacle's window as a note and a
    moving one's place at the window's end (dotted, an arrow from its start). Returns
    the legend kinds drawn (keys of ``_AREA_KEYS``)."""
    kinds = []
    regions = con.regions if isinstance(con, Corridor) else (
        (con,) if isinstance(con, Region) else ())
    for region in regions:
        ax.add_patch(Polygon(region.array, closed=True, facecolor="green", alpha=0.06,
                             edgecolor="green", linewidth=1.0))
        kinds.append("safe region")
    if isinstance(con, Obstacle):
        if con.clearance > 0.0:
            grown = shapely.Polygon(con.array).buffer(con.clearance, quad_segs=8)
            ax.add_patch(Polygon(np.asarray(grown.exterior.coords), closed=True,
                                 **_CLEARANCE_STYLE))
            kinds.append("clearance")
        ax.add_patch(Polygon(con.array, closed=True, facecolor="0.25", edgecolor="0.1",
                             alpha=0.85, zorder=2))
        kinds.append("obstacle")
        if duration is not None:
            kinds += _draw_window(ax, con, duration)
    return kinds


def _draw_window(ax: Axes, con: Any, duration: float) -> list[str]:
    """An obstacle's window ("2–5 s") at its centre, and a moving one's place at the
    window's end with an arrow from where it starts."""
    if con.start is None and con.end is None and not con.moving:
        return []
    lo, hi = con.window(duration)
    centre = con.array.mean(axis=0)
    ax.annotate(f"{lo:g}–{hi:g} s", tuple(centre), ha="center", va="center", fontsize=7,
                color="white", zorder=3)
    if not con.moving:
        return []
    shift = con.displacement(np.array([hi]), duration)[0]
    ax.add_patch(Polygon(con.array + shift, closed=True, **_MOVED_STYLE))
    ax.annotate("", tuple(centre + shift), xytext=tuple(centre),
                arrowprops={"arrowstyle": "->", "color": "0.25", "linewidth": 0.9})
    return ["obstacle at its window's end"]


_CLEARANCE_STYLE: dict[str, Any] = {"facecolor": "none", "edgecolor": "0.35", "linestyle": "--",
                                    "linewidth": 0.9, "zorder": 2}

_MOVED_STYLE: dict[str, Any] = {"facecolor": "none", "edgecolor": "0.25", "linestyle": ":",
                                "linewidth": 1.2, "zorder": 2}

#: Legend entries of the kinds :func:`_draw_areas` draws (made anew for each figure).
_AREA_KEYS: dict[str, Callable[[], Any]] = {
    "safe region": lambda: Patch(facecolor=(0, 0.5, 0, 0.1), edgecolor="green"),
    "obstacle": lambda: Patch(facecolor="0.25", edgecolor="0.1"),
    "clearance": lambda: Patch(**{k: v for k, v in _CLEARANCE_STYLE.items() if k != "zorder"}),
    "obstacle at its window's end": lambda: Patch(
        **{k: v for k, v in _MOVED_STYLE.items() if k != "zorder"}),
}


def _draw_scene(ax: Axes, plan: Trajectory) -> list[tuple[Any, str]]:
    """The static scene: regions, corridor regions, obstacles, centroid boxes and
    waypoints. Returns one legend entry (handle, label) per kind drawn."""
    keys: dict[str, Any] = {}
    for ground in getattr(plan, "terrain", ()):
        # Darker brown for dearer ground, green for ground cheaper than the rest.
        colour = (0.55, 0.35, 0.1) if ground.factor > 1 else (0.1, 0.55, 0.2)
        alpha = min(0.45, 0.12 * abs(math.log2(ground.factor)) + 0.08)
        ax.add_patch(Polygon(ground.array, closed=True, facecolor=colour, alpha=alpha,
                             edgecolor=colour, zorder=0.5))
        cx, cy = ground.array.mean(axis=0)
        ax.annotate(f"×{ground.factor:g}", (cx, cy), ha="center", va="center", fontsize=8,
                    color=colour)
        keys.setdefault("terrain (energy ×factor)",
                        Patch(facecolor=(0.55, 0.35, 0.1, 0.3), edgecolor=colour))
    for con in plan.constraints:
        for kind in _draw_areas(ax, con, plan.duration):
            keys.setdefault(kind, _AREA_KEYS[kind]())
        if isinstance(con, Waypoint) and con.centroid is not None:
            ax.plot(*con.centroid, **_WAYPOINT_STYLE)
            ax.annotate(f"t = {con.time:g} s", (con.centroid[0], con.centroid[1]), xytext=(6, 6),
                        textcoords="offset points", fontsize=8)
            keys.setdefault("waypoint (centroid)", Line2D([], [], **_WAYPOINT_STYLE))
    return list(zip(keys.values(), keys, strict=True))


def _draw_boxes(ax: Axes, plan: Trajectory) -> list[tuple[Any, str]]:
    """Centroid boxes, drawn once the view is known (a side may be at infinity)."""
    boxes = [c for c in plan.constraints if isinstance(c, CentroidBox)]
    if not boxes:
        return []
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    style = {k: v for k, v in _BOX_STYLE.items() if k != "facecolor"}
    style["colors"] = style.pop("edgecolor")
    style["linestyles"] = style.pop("linestyle")
    for box in boxes:
        # autolim off: the box, cut at the view, must not move the view.
        ax.add_collection(LineCollection(_box_edges(box, (x0, x1, y0, y1)), **style),
                          autolim=False)
    return [(Patch(**_BOX_STYLE), "centroid box")]


def _agent_key(ax: Axes, n: int) -> list[tuple[Any, str]]:
    """Legend entries for the agents' colours, or (many agents) a colour bar."""
    colors = _colors(n)
    if n <= _LEGEND_AGENTS:
        return [(Line2D([], [], marker="o", color=colors[i], linestyle=":", markersize=5),
                 f"agent {i}") for i in range(n)]
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable

    figure = ax.get_figure()
    assert figure is not None
    mappable = ScalarMappable(Normalize(0, n - 1), colormaps[_cmap_name(n)])
    bar = figure.colorbar(mappable, ax=ax, fraction=0.046, pad=0.02)
    bar.set_label("agent index")
    return []


def _window(con: Any, duration: float) -> tuple[float, float]:
    start = 0.0 if con.start is None else max(0.0, con.start)
    end = duration if con.end is None else min(duration, con.end)
    return start, end


def _trajectory_panel(ax: Axes, plan: Trajectory, snapshots: int) -> None:
    n = plan.formation.n_agents
    colors = _colors(n)
    many = n > _MANY_AGENTS
    keys = _draw_scene(ax, plan)
    times = np.linspace(0.0, plan.duration, snapshots)
    if plan.body is not None:
        for shape in shape_at(plan, times):
            ax.add_patch(Polygon(shape, closed=True, facecolor="none", edgecolor="tab:brown",
                                 linewidth=1.0, zorder=2))
        keys.append((Patch(facecolor="none", edgecolor="tab:brown"), "carried body"))
    shown = shown_agents(n)
    paths = plan.at(np.linspace(0.0, plan.duration, max(2, 4 * plan.steps + 1)))[:, shown]
    ax.add_collection(LineCollection(list(np.transpose(paths, (1, 0, 2))), colors=colors[shown],
                                     linestyles=":", linewidths=0.6 if many else 1.2))
    for j, t in enumerate(times):
        pts = plan.at(t)
        _draw_body(ax, pts, alpha=0.15 + 0.35 * j / max(1, snapshots - 1))
        ax.scatter(pts[:, 0], pts[:, 1], c=colors, s=_marker_size(n), zorder=3,
                   edgecolors="none")
    keys += _draw_ends(ax, plan, colors)
    (centroid,) = ax.plot(plan.centroid[:, 0], plan.centroid[:, 1], color="red", linewidth=1.8,
                          zorder=4)
    ax.autoscale_view()
    keys += draw_route_cells(ax, plan)
    ax.set_aspect("equal", adjustable="datalim")
    ax.apply_aspect()
    keys += _draw_boxes(ax, plan)
    keys.insert(0, (centroid, "centroid"))
    keys += _agent_key(ax, n)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    subset = f", paths of {len(shown)} of {n} agents" if len(shown) < n else ""
    ax.set_title(f"trajectory ({snapshots} snapshots{subset})", fontsize=10)
    handles, labels = zip(*keys, strict=True)
    ax.legend(handles, labels, loc="best", fontsize=7, ncols=2 if len(keys) > 6 else 1,
              framealpha=0.8)
    ax.grid(True, alpha=0.3)


def _draw_ends(ax: Axes, plan: Trajectory, colors: NDArray[np.float64]
               ) -> list[tuple[Any, str]]:
    """Every agent's start (hollow circle) and goal (cross), in its colour."""
    f = plan.formation
    size = 2.5 * _marker_size(f.n_agents)
    ax.scatter(f.start[:, 0], f.start[:, 1], s=size, facecolors="none",
               edgecolors=list(map(tuple, colors)), linewidths=1.0, zorder=3.5)
    ax.scatter(f.goal[:, 0], f.goal[:, 1], s=size, marker="x", c=colors, linewidths=1.2,
               zorder=3.5)
    return [(Line2D([], [], marker="o", markerfacecolor="none", markeredgecolor="0.2",
                    linestyle="none"), "start"),
            (Line2D([], [], marker="x", color="0.2", linestyle="none"), "goal")]


def _pose_panels(top: Axes, bottom: Axes, plan: Trajectory) -> None:
    """Centroid x and y (m) above, heading (degrees) below: separate axes, so neither
    line hides the other and each keeps its own units. Boxes, heading ranges and
    waypoints are drawn where they apply."""
    t = plan.times
    top.plot(t, plan.centroid[:, 0], color="tab:blue", label="centroid x")
    top.plot(t, plan.centroid[:, 1], color="tab:orange", label="centroid y")
    bottom.plot(t, np.degrees(plan.heading), color="black", label="heading")
    for con in plan.constraints:
        if isinstance(con, CentroidBox):
            t0, t1 = _window(con, plan.duration)
            for axis, color in ((0, "tab:blue"), (1, "tab:orange")):
                for bound in (con.lower[axis], con.upper[axis]):
                    if math.isfinite(bound):
                        top.hlines(bound, t0, t1, colors=color, linestyles="--", linewidth=1.0)
        elif isinstance(con, HeadingRange):
            t0, t1 = _window(con, plan.duration)
            bounds = [math.degrees(b) for b in (con.lower, con.upper) if math.isfinite(b)]
            # Dashed bounds, so that a range of zero width (a held heading) shows too.
            bottom.hlines(bounds, t0, t1, colors="tab:purple", linestyles="--", linewidth=1.2,
                          label="heading range")
        elif isinstance(con, Waypoint):
            if con.centroid is not None:
                top.plot([con.time] * 2, con.centroid, **_WAYPOINT_STYLE)
            if con.heading is not None:
                bottom.plot(con.time, math.degrees(con.heading), **_WAYPOINT_STYLE)
    top.set_ylabel("centroid (m)")
    top.set_title("centroid and heading", fontsize=10)
    top.legend(loc="best", fontsize=8)
    if bottom.get_legend_handles_labels()[0][1:]:
        bottom.legend(loc="best", fontsize=8)
    bottom.set_ylabel("heading (deg)\nfrom the start")
    bottom.set_xlabel("time (s)")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    top.tick_params(labelbottom=False)


def _figure(plan: Trajectory, title: str, size: tuple[float, float],
            layout: Literal["constrained"] | None = "constrained") -> Figure:
    fig = Figure(figsize=size, layout=layout)
    FigureCanvasAgg(fig)
    if title:
        cost = getattr(plan, "cost", None)
        fig.suptitle(title if cost is None else f"{title}: J = {cost:.6g}", fontsize=11)
    return fig


def to_png(fig: Figure, dpi: int = 100) -> bytes:
    """A figure's PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _snapshots(plan: Trajectory, snapshots: int | None) -> int:
    """Formation snapshots to draw: 5, or 3 above twelve agents, at least 2."""
    if snapshots is None:
        snapshots = 3 if plan.formation.n_agents > _MANY_AGENTS else 5
    return max(2, snapshots)


def draw_plan(ax: Axes, plan: Trajectory, *, snapshots: int | None = None) -> Axes:
    """Draw the trajectory panel of :func:`plan_figure` on ``ax`` (planar plans): the
    scene, the agents' paths, formation snapshots, start and goal, with a legend.
    Returns ``ax``."""
    _trajectory_panel(ax, plan, _snapshots(plan, snapshots))
    return ax


def draw_plan_3d(ax: Any, plan: Trajectory, *, snapshots: int | None = None) -> Any:
    """Draw a 3-D plan on ``ax``: the perspective view of :func:`plan_figure_3d` on 3-D
    axes, its top view on planar ones. Returns ``ax``."""
    count = 5 if snapshots is None else max(2, snapshots)
    if getattr(ax, "name", "") == "3d":
        _view_3d(ax, plan, count)
    else:
        _top_view(ax, plan, count)
    return ax


def plan_figure(plan: Trajectory, *, title: str = "", snapshots: int | None = None,
                size: tuple[float, float] = (11.0, 4.8)) -> Figure:
    """The paper-style figure of a planar plan as a matplotlib :class:`Figure` (on the
    Agg canvas, no pyplot): the trajectory beside the centroid and heading against
    time.

    Parameters
    ----------
    plan : Plan or Trajectory
    title : str
        Shown above the panels with the cost.
    snapshots : int, optional
        Formation snapshots drawn along the path (start and goal included); default 5,
        or 3 above twelve agents so that the snapshots do not run into each other.
    size : (float, float)
        Figure size in inches.
    """
    fig = _figure(plan, title, size)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.25, 1.0])
    left = fig.add_subplot(grid[:, 0])
    top = fig.add_subplot(grid[0, 1])
    bottom = fig.add_subplot(grid[1, 1], sharex=top)
    _trajectory_panel(left, plan, _snapshots(plan, snapshots))
    _pose_panels(top, bottom, plan)
    return fig


def deformable_figure(plan: Any, *, title: str = "", snapshots: int | None = None,
                      size: tuple[float, float] = (11.0, 4.8)) -> Figure:
    """The figure of a :class:`~formqp.recovery.affine.DeformablePlan` (a formation that
    scales and shears): the agents' straight-segment paths with the formation's hull at
    ``snapshots`` times, so the shape is seen changing, beside its scale against time
    (|z| for a similarity, both singular values for an affine map) with the bounds."""
    fig = _figure(plan, title, size)
    left, right = fig.subplots(1, 2, width_ratios=[1.25, 1.0])
    n = plan.formation.n_agents
    colors = _colors(n)
    keys = _draw_scene(left, plan)
    shown = shown_agents(n)
    paths = plan.positions[:, shown]
    left.add_collection(LineCollection(list(np.transpose(paths, (1, 0, 2))),
                                       colors=colors[shown], linestyles=":",
                                       linewidths=0.6 if n > _MANY_AGENTS else 1.2))
    count = _snapshots(plan, snapshots)
    for j, t in enumerate(np.linspace(0.0, plan.duration, count)):
        pts = plan.at(t)
        _draw_body(left, pts, alpha=0.15 + 0.35 * j / max(1, count - 1))
        left.scatter(pts[:, 0], pts[:, 1], c=colors, s=_marker_size(n), zorder=3,
                     edgecolors="none")
    (centroid,) = left.plot(plan.centroid[:, 0], plan.centroid[:, 1], color="red",
                            linewidth=1.8, zorder=4)
    left.autoscale_view()
    left.set_aspect("equal", adjustable="datalim")
    left.set_xlabel("x (m)")
    left.set_ylabel("y (m)")
    left.set_title(f"trajectory ({count} snapshots), closest pair "
                   f"{plan.min_distance:.3g} m", fontsize=10)
    keys.insert(0, (centroid, "centroid"))
    handles, labels = zip(*keys, strict=True)
    left.legend(handles, labels, loc="best", fontsize=7, framealpha=0.8)
    left.grid(True, alpha=0.3)
    sv = plan.singular_values
    if plan.transform == "similarity":
        right.plot(plan.times, sv[:, 0], color="tab:blue", label="scale |z|")
    else:
        right.plot(plan.times, sv[:, 0], color="tab:blue", label="σ_max")
        right.plot(plan.times, sv[:, 1], color="tab:green", label="σ_min")
    lo, hi = plan.formation.scale
    for bound, name in ((lo, "lower bound"), (hi, "upper bound")):
        if 0.0 < bound < np.inf:
            right.axhline(bound, color="0.4", linestyle="--", linewidth=0.9)
            right.annotate(name, (plan.times[0], bound), xytext=(2, 3),
                           textcoords="offset points", fontsize=7, color="0.3")
    right.set_xlabel("t (s)")
    right.set_ylabel("scale against the start")
    right.set_title("the formation's scale", fontsize=10)
    right.legend(loc="best", fontsize=7)
    right.grid(True, alpha=0.3)
    return fig


def render_figure(plan: Trajectory, *, title: str = "", snapshots: int | None = None,
                  size: tuple[float, float] = (11.0, 4.8), dpi: int = 100) -> bytes:
    """:func:`plan_figure` as PNG bytes, at ``dpi`` pixels per inch."""
    return to_png(plan_figure(plan, title=title, snapshots=snapshots, size=size), dpi)


def _animation(plan: Trajectory, title: str, frames: int, width: float
               ) -> tuple[Figure, Axes, Callable[[int], None], NDArray[np.float64]]:
    """The GIF's figure, its axes, the function that draws frame ``j`` and the frames'
    times (what :func:`render_animation` saves)."""
    n = plan.formation.n_agents
    colors = _colors(n)
    times = np.linspace(0.0, plan.duration, max(2, frames))
    paths = plan.at(times)
    shapes = shape_at(plan, times)  # the body (or the agents' hull) at each frame
    scene = np.concatenate([paths.reshape(-1, 2), shapes.reshape(-1, 2)]
                           + [c.array for c in plan.constraints
                              if isinstance(c, Obstacle | Region)]
                           + [r.array for c in plan.constraints if isinstance(c, Corridor)
                              for r in c.regions])
    lo, hi = scene.min(axis=0), scene.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    # The axes take 0.83 of the width and 0.78 of the height (subplots_adjust below).
    height = width * 0.83 * float(span[1] / span[0]) / 0.78
    size = (width, float(np.clip(height, 0.4 * width, 1.6 * width)))
    # A fixed layout: re-running the layout engine on every frame is what makes GIFs slow.
    fig = _figure(plan, title, size, layout=None)
    ax = fig.subplots()
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.12, top=0.9)
    keys = _draw_scene(ax, plan)
    shown = shown_agents(n)
    ax.add_collection(LineCollection(list(np.transpose(paths[:, shown], (1, 0, 2))),
                                     colors=colors[shown], linestyles=":", linewidths=0.8,
                                     alpha=0.6))
    pad = 0.05 * float(span.max())
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.apply_aspect()
    keys += _draw_boxes(ax, plan)
    if plan.body is not None:
        keys.append((Patch(facecolor="0.6", edgecolor="tab:brown"), "carried body"))
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)
    if keys:
        handles, labels = zip(*keys, strict=True)
        ax.legend(handles, labels, loc="lower right", fontsize=6, framealpha=0.8)
    solid = shapes.shape[1] >= 3
    body = Polygon(shapes[0] if solid else np.zeros((3, 2)), closed=True, facecolor="0.6",
                   edgecolor="tab:brown" if plan.body is not None else "0.2", alpha=0.5,
                   visible=solid, zorder=2.5)
    ax.add_patch(body)
    # Two agents: the body is the pipe between them, a segment.
    (pipe,) = ax.plot(shapes[0, :, 0], shapes[0, :, 1], color="0.2", linewidth=2.5,
                      visible=not solid, zorder=2.5)
    agents = ax.scatter(paths[0, :, 0], paths[0, :, 1], c=colors, s=_marker_size(n), zorder=3,
                        edgecolors="none")
    centroid, _ = plan.pose(times)
    (trail,) = ax.plot([], [], color="red", linewidth=1.8, zorder=4)
    clock = ax.text(0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize=9)

    def draw(j: int) -> None:
        if solid:
            body.set_xy(shapes[j])
        else:
            pipe.set_data(shapes[j, :, 0], shapes[j, :, 1])
        agents.set_offsets(paths[j])
        trail.set_data(centroid[: j + 1, 0], centroid[: j + 1, 1])
        clock.set_text(f"t = {times[j]:.2f} s")

    return fig, ax, draw, times


def render_animation(plan: Trajectory, *, title: str = "", frames: int = 40, fps: int = 10,
                     width: float = 5.0, dpi: int = 72) -> bytes:
    """A GIF of the formation moving along ``plan`` (Pillow writer), as bytes.

    The scene is that of :func:`render_figure` (regions, obstacles, boxes,
    waypoints); the faint dotted lines are the agent paths; the body, the agents
    and the centroid trail advance frame by frame, at times between the nodes too
    (agents move on arcs there, and :meth:`Plan.at` follows them). A 3-D plan is
    shown in perspective (axes in metres), its agents and centroid trail moving.
    """
    make = _animation_3d if _is_3d(plan) else _animation
    fig, _, draw, times = make(plan, title, frames, width)
    anim = FuncAnimation(fig, draw, frames=len(times), blit=False)
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "plan.gif"
        anim.save(str(target), writer=PillowWriter(fps=fps), dpi=dpi)
        return target.read_bytes()


def _is_3d(plan: Trajectory) -> bool:
    return bool(plan.formation.offsets.shape[1] == 3)


def _view_3d(ax: Any, plan: Trajectory, snapshots: int) -> None:
    """The perspective view of a 3-D plan: agent paths (dotted), the centroid (red),
    formation snapshots, start and goal, axes in metres, and the agents' colour key."""
    n = plan.formation.n_agents
    colors = _colors(n)
    dense = np.linspace(0.0, plan.duration, max(2, 4 * plan.steps + 1))
    paths = plan.at(dense)                                  # (T, N, 3)
    centre, _ = plan.pose(dense)
    width = 0.4 if n > _MANY_AGENTS else 1.0
    for i in shown_agents(n):
        ax.plot(paths[:, i, 0], paths[:, i, 1], paths[:, i, 2], ":", color=colors[i],
                linewidth=width)
    (line,) = ax.plot(centre[:, 0], centre[:, 1], centre[:, 2], color="red", linewidth=1.5)
    snaps = plan.at(np.linspace(0.0, plan.duration, snapshots))
    for k, snap in enumerate(snaps):
        ax.scatter(snap[:, 0], snap[:, 1], snap[:, 2], s=_marker_size(n), c=colors,
                   alpha=0.35 + 0.65 * k / max(1, len(snaps) - 1), depthshade=False)
    f = plan.formation
    size = 2.5 * _marker_size(n)
    ax.scatter(f.start[:, 0], f.start[:, 1], f.start[:, 2], s=size, facecolors="none",
               edgecolors=list(map(tuple, colors)), depthshade=False)
    ax.scatter(f.goal[:, 0], f.goal[:, 1], f.goal[:, 2], s=size, marker="x", c=colors,
               depthshade=False)
    if _draw_prisms(ax, plan, paths):
        keys_extra = [(Patch(facecolor="0.35", alpha=0.35), "obstacle")]
    else:
        keys_extra = []
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    # A smaller box inside the axes: the z label stays clear of the panel beside.
    ax.set_box_aspect(None, zoom=0.85)
    ax.set_title("3-D view", fontsize=10)
    keys = [(line, "centroid"),
            (Line2D([], [], marker="o", markerfacecolor="none", markeredgecolor="0.2",
                    linestyle="none"), "start"),
            (Line2D([], [], marker="x", color="0.2", linestyle="none"), "goal"),
            *keys_extra, *_agent_key(ax, n)]
    handles, labels = zip(*keys, strict=True)
    ax.legend(handles, labels, loc="upper left", fontsize=7, ncols=2 if len(keys) > 6 else 1,
              framealpha=0.8)


def _draw_prisms(ax: Any, plan: Trajectory, paths: NDArray[np.float64]) -> bool:
    """The obstacles of a 3-D plan as prisms between their altitudes, an end at the
    ground or the sky cut a little beyond the agents' heights; whether any was drawn."""
    obstacles = [c for c in plan.constraints if isinstance(c, Obstacle)]
    if not obstacles:
        return False
    z = paths[..., 2]
    pad = 0.25 * max(float(np.ptp(z)), 1.0)
    floor, ceiling = float(z.min()) - pad, float(z.max()) + pad
    for con in obstacles:
        lo, hi = (float(np.clip(v, floor, ceiling)) for v in con.levels)
        if hi <= lo:
            continue
        v = con.array
        low, high = np.c_[v, np.full(len(v), lo)], np.c_[v, np.full(len(v), hi)]
        nxt = np.roll(np.arange(len(v)), -1)
        faces = [np.array([low[i], low[j], high[j], high[i]])
                 for i, j in zip(range(len(v)), nxt, strict=True)] + [low, high]
        ax.add_collection3d(Poly3DCollection(faces, facecolor="0.35", edgecolor="0.15",
                                             linewidth=0.3, alpha=0.25))
    return True


def _top_view(ax: Axes, plan: Trajectory, snapshots: int) -> None:
    """The top view (x, y) of a 3-D plan, where the yaw shows."""
    n = plan.formation.n_agents
    colors = _colors(n)
    notes: dict[tuple[tuple[float, float], bool], list[str]] = {}
    for con in plan.constraints:
        _draw_areas(ax, con, plan.duration)
        z = getattr(con, "z", None)
        if isinstance(con, Obstacle | Region) and z is not None:
            # The altitude range the top view cannot show, as a note on the polygon
            # (one note per polygon: a window's prisms above and below share one).
            lo, hi = z
            mid = con.array.mean(axis=0)
            key = ((float(mid[0]), float(mid[1])), isinstance(con, Obstacle))
            notes.setdefault(key, []).append(
                f"z ≤ {hi:g} m" if lo is None else f"z ≥ {lo:g} m" if hi is None
                else f"z {lo:g}–{hi:g} m")
    for (at, solid), lines in notes.items():
        ax.annotate("\n".join(lines), at, ha="center", va="center", fontsize=7,
                    color="white" if solid else "green", zorder=3)
    paths = plan.at(np.linspace(0.0, plan.duration, max(2, 4 * plan.steps + 1)))
    shown = shown_agents(n)
    ax.add_collection(LineCollection(list(np.transpose(paths[:, shown, :2], (1, 0, 2))),
                                     colors=colors[shown], linestyles=":",
                                     linewidths=0.4 if n > _MANY_AGENTS else 1.0))
    ax.plot(plan.centroid[:, 0], plan.centroid[:, 1], color="red", linewidth=1.5)
    snaps = plan.at(np.linspace(0.0, plan.duration, snapshots))
    for k, snap in enumerate(snaps):
        _draw_body(ax, snap[:, :2], 0.15 + 0.35 * k / max(1, len(snaps) - 1))
        ax.scatter(snap[:, 0], snap[:, 1], s=_marker_size(n), c=colors, zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("top view", fontsize=10)
    ax.grid(True, alpha=0.3)


def _altitude_yaw_panels(axes: list[Axes], plan: Trajectory) -> None:
    """Centroid x and y, the altitude (centroid z) and the yaw against time."""
    t = np.linspace(0.0, plan.duration, max(2, 4 * plan.steps + 1))
    centre, yaw = plan.pose(t)
    xy, up, turn = axes
    xy.plot(t, centre[:, 0], color="tab:blue", label="centroid x")
    xy.plot(t, centre[:, 1], color="tab:orange", label="centroid y")
    up.plot(t, centre[:, 2], color="tab:green", label="centroid z")
    turn.plot(t, np.degrees(yaw), color="black", label="yaw")
    for con in plan.constraints:
        if isinstance(con, Waypoint) and con.centroid is not None:
            xy.plot([con.time] * 2, con.centroid[:2], **_WAYPOINT_STYLE)
            up.plot(con.time, con.centroid[2], **_WAYPOINT_STYLE)
        if isinstance(con, Waypoint) and con.heading is not None:
            turn.plot(con.time, math.degrees(con.heading), **_WAYPOINT_STYLE)
        elif isinstance(con, HeadingRange):
            t0, t1 = _window(con, plan.duration)
            bounds = [math.degrees(b) for b in (con.lower, con.upper) if math.isfinite(b)]
            turn.hlines(bounds, t0, t1, colors="tab:purple", linestyles="--", linewidth=1.2)
    xy.set_ylabel("centroid (m)")
    xy.set_title("centroid, altitude and yaw", fontsize=10)
    up.set_ylabel("altitude z (m)")
    turn.set_ylabel("yaw (deg)\nfrom the start")
    turn.set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)


def plan_figure_3d(plan: Trajectory, *, title: str = "", snapshots: int = 5,
                   size: tuple[float, float] = (14.0, 5.4)) -> Figure:
    """A 3-D formation's figure as a matplotlib :class:`Figure`: a perspective view of
    the agent paths (dotted), the centroid path (red), formation snapshots, starts and
    goals, with the agents' colour key; the top view (x, y), where the yaw shows; and
    the centroid, the altitude and the yaw against time. Lengths in metres, angles in
    degrees.

    Parameters
    ----------
    plan : Plan or Trajectory
        A plan of a 3-D formation (positions of shape (K+1, N, 3)).
    title, snapshots, size
        As :func:`plan_figure`.
    """
    fig = _figure(plan, title, size)
    grid = fig.add_gridspec(3, 3, width_ratios=[1.25, 1.0, 1.0])
    view = fig.add_subplot(grid[:, 0], projection="3d")
    top = fig.add_subplot(grid[:, 1])
    first = fig.add_subplot(grid[0, 2])
    panels = [first, fig.add_subplot(grid[1, 2], sharex=first),
              fig.add_subplot(grid[2, 2], sharex=first)]
    _view_3d(view, plan, max(2, snapshots))
    _top_view(top, plan, max(2, snapshots))
    _altitude_yaw_panels(panels, plan)
    return fig


def render_figure_3d(plan: Trajectory, *, title: str = "", snapshots: int = 5,
                     size: tuple[float, float] = (14.0, 5.4), dpi: int = 100) -> bytes:
    """:func:`plan_figure_3d` as PNG bytes."""
    return to_png(plan_figure_3d(plan, title=title, snapshots=snapshots, size=size), dpi)


def _animation_3d(plan: Trajectory, title: str, frames: int, width: float
                  ) -> tuple[Figure, Any, Callable[[int], None], NDArray[np.float64]]:
    """:func:`_animation` for a 3-D plan: a perspective view with the agents, the
    centroid trail and the clock advancing frame by frame."""
    n = plan.formation.n_agents
    colors = _colors(n)
    times = np.linspace(0.0, plan.duration, max(2, frames))
    paths = plan.at(times)
    centroid, _ = plan.pose(times)
    fig = _figure(plan, title, (width, 0.85 * width), layout=None)
    ax: Any = fig.add_subplot(projection="3d")
    fig.subplots_adjust(left=0.02, right=0.95, bottom=0.04, top=0.9)
    shown = shown_agents(n)
    for i in shown:
        ax.plot(paths[:, i, 0], paths[:, i, 1], paths[:, i, 2], ":", color=colors[i],
                linewidth=0.6, alpha=0.6)
    lo, hi = paths.reshape(-1, 3).min(axis=0), paths.reshape(-1, 3).max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1e-9)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.set_zlabel("z (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    agents = ax.scatter(paths[0, :, 0], paths[0, :, 1], paths[0, :, 2], c=colors,
                        s=_marker_size(n), depthshade=False)
    (trail,) = ax.plot([], [], [], color="red", linewidth=1.8)
    clock = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, va="top", fontsize=9)

    def draw(j: int) -> None:
        agents._offsets3d = (paths[j, :, 0], paths[j, :, 1], paths[j, :, 2])
        trail.set_data_3d(centroid[: j + 1, 0], centroid[: j + 1, 1], centroid[: j + 1, 2])
        clock.set_text(f"t = {times[j]:.2f} s")

    return fig, ax, draw, times


def draw_route_cells(ax: Axes, plan: Trajectory) -> list[tuple[Any, str]]:
    """The cells on a global plan's route, faintly, under everything else: each is the
    polygon of centroid positions that keep the body clear of the obstacles over one
    slice of headings, and the route passes through them in order. Nothing for other
    plans. They are added as plain artists, which leave the data limits alone: a cell
    may reach far past the trajectory. Returns the legend entry drawn, if any."""
    route = getattr(plan, "route", None)
    if route is None:
        return []
    for cell in route.route_cells:
        ax.add_artist(Polygon(np.asarray(cell), closed=True, **_CELL_STYLE))
    return [(Patch(**_CELL_STYLE), "route cell (centroid region)")]


_CELL_STYLE: dict[str, Any] = {"facecolor": (0.12, 0.47, 0.71, 0.06),
                               "edgecolor": (0.12, 0.47, 0.71, 0.5), "linewidth": 0.5,
                               "zorder": 0}
