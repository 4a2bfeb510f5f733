"""Figures of a plan, drawn like the paper's: agent paths dotted, the centroid path in
red, snapshots of the formation as the rigid body, and a second panel with the
centroid coordinates and the heading against time; plus a GIF of the motion.

Only the Agg canvas is used (no pyplot, no display), so figures can be drawn in
worker processes and threads.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from numpy.typing import NDArray

from ..geometry import convex_hull
from ..recovery.plan import Plan

__all__ = ["render_animation", "render_figure"]

# Above this many agents the paths are drawn thin, so that they do not hide the picture.
_MANY_AGENTS = 12


def _marker_size(n: int) -> float:
    """Agent marker area: large for a few agents, shrinking so many do not merge."""
    return max(2.0, min(28.0, 400.0 / n))


def _colors(n: int) -> NDArray[np.float64]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "viridis"]
    return np.asarray(cmap(np.linspace(0, 1, n) if n > 10 else np.arange(n)))


def _draw_body(ax: Axes, points: NDArray[np.float64], alpha: float) -> None:
    outline = convex_hull(points)
    if len(outline) >= 3:
        ax.add_patch(Polygon(outline, closed=True, facecolor="0.6", edgecolor="0.2",
                             alpha=alpha, linewidth=0.8))
    elif len(outline) == 2:
        ax.plot(outline[:, 0], outline[:, 1], color="0.2", linewidth=2.0, alpha=min(1, 2 * alpha))


def _trajectory_panel(ax: Axes, plan: Plan, snapshots: int) -> None:
    n = plan.formation.n_agents
    colors = _colors(n)
    _draw_geometry(ax, plan, np.linspace(0.0, plan.duration, snapshots))
    paths = plan.at(np.linspace(0.0, plan.duration, max(2, 4 * plan.steps + 1)))
    lines = LineCollection(list(np.transpose(paths, (1, 0, 2))), colors=colors, linestyles=":",
                           linewidths=1.2 if n <= _MANY_AGENTS else 0.4)
    ax.add_collection(lines)
    for j, t in enumerate(np.linspace(0.0, plan.duration, snapshots)):
        pts = plan.at(t)
        _draw_body(ax, pts, alpha=0.15 + 0.35 * j / max(1, snapshots - 1))
        ax.scatter(pts[:, 0], pts[:, 1], c=colors, s=_marker_size(n), zorder=3,
                   edgecolors="none")
    ax.plot(plan.centroid[:, 0], plan.centroid[:, 1], color="red", linewidth=1.8,
            label="centroid", zorder=4)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title("trajectory")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)


def _pose_panel(ax: Axes, plan: Plan) -> None:
    ax.plot(plan.times, plan.centroid[:, 0], label="centroid x")
    ax.plot(plan.times, plan.centroid[:, 1], label="centroid y")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position")
    ax.grid(True, alpha=0.3)
    twin = ax.twinx()
    twin.plot(plan.times, np.degrees(plan.heading), color="black", linestyle="--",
              label="heading")
    twin.set_ylabel("heading relative to start (deg)")
    handles = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(handles[0] + more[0], handles[1] + more[1], loc="best", fontsize=8)
    ax.set_title("centroid and heading")


def _figure(plan: Plan, title: str, size: tuple[float, float],
            layout: Literal["constrained"] | None = "constrained") -> Figure:
    fig = Figure(figsize=size, layout=layout)
    FigureCanvasAgg(fig)
    if title:
        fig.suptitle(f"{title}: J = {plan.cost:.6g}", fontsize=11)
    return fig


def render_figure(plan: Plan, *, title: str = "", snapshots: int = 5,
                  size: tuple[float, float] = (10.0, 4.2), dpi: int = 100) -> bytes:
    """The paper-style figure of ``plan`` as PNG bytes.

    Parameters
    ----------
    plan : Plan
    title : str
        Shown above the panels with the cost.
    snapshots : int
        Formation snapshots drawn along the path (start and goal included).
    size : (float, float)
        Figure size in inches.
    dpi : int
        Pixels per inch.
    """
    fig = _figure(plan, title, size)
    left, right = fig.subplots(1, 2, width_ratios=[1.2, 1.0])
    _trajectory_panel(left, plan, max(2, snapshots))
    _pose_panel(right, plan)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def render_animation(plan: Plan, *, title: str = "", frames: int = 40, fps: int = 10,
                     width: float = 5.0, dpi: int = 72) -> bytes:
    """A GIF of the formation moving along ``plan`` (Pillow writer), as bytes.

    The faint dotted lines are the whole agent paths; the body, the agents and the
    centroid trail advance frame by frame, at times between the nodes too (agents
    move on arcs there, and :meth:`Plan.at` follows them).
    """
    n = plan.formation.n_agents
    colors = _colors(n)
    times = np.linspace(0.0, plan.duration, max(2, frames))
    paths = plan.at(times)
    span_x = max(1e-9, float(np.ptp(paths[..., 0])))
    span_y = max(1e-9, float(np.ptp(paths[..., 1])))
    size = (width, float(np.clip(width * span_y / span_x, 0.3 * width, 1.2 * width)) + 0.8)
    # A fixed layout: re-running the layout engine on every frame is what makes GIFs slow.
    fig = _figure(plan, title, size, layout=None)
    ax = fig.subplots()
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.08, top=0.9)
    ax.add_collection(LineCollection(list(np.transpose(paths, (1, 0, 2))), colors=colors,
                                     linestyles=":", linewidths=0.8, alpha=0.6))
    pad = 0.05 * max(span_x, span_y)
    ax.set_xlim(paths[..., 0].min() - pad, paths[..., 0].max() + pad)
    ax.set_ylim(paths[..., 1].min() - pad, paths[..., 1].max() + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)
    body = Polygon(np.zeros((3, 2)), closed=True, facecolor="0.6", edgecolor="0.2", alpha=0.4)
    ax.add_patch(body)
    agents = ax.scatter(paths[0, :, 0], paths[0, :, 1], c=colors,
                        s=_marker_size(n), zorder=3, edgecolors="none")
    centroid, _ = plan.pose(times)
    (trail,) = ax.plot([], [], color="red", linewidth=1.8)
    clock = ax.text(0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize=9)

    def draw(j: int) -> None:
        outline = convex_hull(paths[j])
        body.set_visible(len(outline) >= 3)
        if len(outline) >= 3:
            body.set_xy(outline)
        agents.set_offsets(paths[j])
        trail.set_data(centroid[: j + 1, 0], centroid[: j + 1, 1])
        clock.set_text(f"t = {times[j]:.2f} s")

    anim = FuncAnimation(fig, draw, frames=len(times), blit=False)
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "plan.gif"
        anim.save(str(target), writer=PillowWriter(fps=fps), dpi=dpi)
        return target.read_bytes()



def _draw_geometry(ax: Axes, plan: Plan, times: NDArray[np.float64]) -> None:
    """Regions and corridor regions (green outlines), obstacles (dark grey) and, when the
    plan carries a body polygon, that body at ``times``."""
    from ..model.regions import Corridor, Obstacle, Region
    from ..recovery.checks import shape_at

    for con in plan.constraints:
        regions = con.regions if isinstance(con, Corridor) else (
            (con,) if isinstance(con, Region) else ())
        for region in regions:
            ax.add_patch(Polygon(region.array, closed=True, facecolor="green", alpha=0.06,
                                 edgecolor="green", linewidth=1.0))
        if isinstance(con, Obstacle):
            ax.add_patch(Polygon(con.array, closed=True, facecolor="0.25", edgecolor="0.1",
                                 alpha=0.85, zorder=2))
    if plan.body is not None:
        for shape in shape_at(plan, times):
            ax.add_patch(Polygon(shape, closed=True, facecolor="none", edgecolor="tab:brown",
                                 linewidth=1.0, zorder=2))
