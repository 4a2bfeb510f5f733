"""An interactive view of a plan: one self-contained HTML page (no network, nothing
fetched), with the plan's data embedded as JSON and drawn by plain JavaScript on
canvases.

The page shows the scene (safe regions, obstacles with their clearance, the route
cells of a global plan, centroid boxes, waypoints, every agent's start and goal),
the agents' paths, and the moving formation with its body; play/pause, a time
slider, and the centroid and heading (altitude and yaw in 3-D) against time with a
cursor at the current time.

The page embeds the nodes, not sampled positions: the centroid and heading at the
time nodes (with the node rates of a smooth plan) and the agents' offsets, and it
interpolates them as :meth:`Trajectory.pose` does (linear c and θ between nodes, or
the piecewise quadratics of a minimum-acceleration plan), placing every agent at
``c + R(θ) d_i``: between nodes the agents move on the same arcs as in
:meth:`Plan.at`. Above :data:`MAX_NODES` nodes the page gets the pose sampled at
that many even times instead (and says so).

:func:`formqp.io.saved.plan_again` makes the plan of a ``plan.json`` again.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from ..geometry import body_hull
from ..model.constraints import CentroidBox, HeadingRange, Waypoint
from ..model.regions import Corridor, Obstacle, Region
from ..recovery.plan import Plan
from .figures import agent_colors, shown_agents

__all__ = ["MAX_NODES", "render_html", "view_data", "write_html"]

#: The most time nodes a page embeds (3 or 4 numbers each, 3 MB of JSON); above it,
#: the pose sampled at this many even times (a time slider has 1000 steps).
MAX_NODES = 50_000


def _finite_or_none(values: Any) -> list[float | None]:
    """JSON has no infinity: a side at infinity is no side (None)."""
    return [float(v) if math.isfinite(v) else None for v in values]


def _window(con: Any, duration: float) -> tuple[float, float]:
    start = 0.0 if con.start is None else max(0.0, float(con.start))
    end = duration if con.end is None else min(duration, float(con.end))
    return start, end


def _scene(plan: Plan) -> dict[str, Any]:
    """The static scene as plain lists: regions (corridors' too), obstacles with the
    outline of their clearance, centroid boxes, heading ranges (degrees), waypoints and
    a global plan's route cells."""
    regions: list[dict[str, Any]] = []
    obstacles: list[dict[str, Any]] = []
    boxes: list[dict[str, Any]] = []
    ranges: list[dict[str, Any]] = []
    waypoints: list[dict[str, Any]] = []
    for con in plan.constraints:
        if isinstance(con, Region):
            regions.append({"vertices": con.array.tolist()})
        elif isinstance(con, Corridor):
            regions.extend({"vertices": r.array.tolist()} for r in con.regions)
        elif isinstance(con, Obstacle):
            outline = None
            if con.clearance > 0.0:
                grown = shapely.Polygon(con.array).buffer(con.clearance, quad_segs=8)
                outline = np.asarray(grown.exterior.coords)[:-1].tolist()
            # An obstacle that comes and goes is drawn in each frame of its window,
            # where it is then (a moving one: its velocity from the window's start).
            start, end = _window(con, plan.duration)
            obstacles.append({"vertices": con.array.tolist(), "clearance": con.clearance,
                              "outline": outline, "start": start, "end": end,
                              "velocity": list(con.velocity)
                              if con.moving and con.velocity is not None else None,
                              "always": con.start is None and con.end is None
                              and not con.moving})
        elif isinstance(con, CentroidBox):
            start, end = _window(con, plan.duration)
            boxes.append({"lower": _finite_or_none(con.lower), "upper": _finite_or_none(con.upper),
                          "start": start, "end": end})
        elif isinstance(con, HeadingRange):
            start, end = _window(con, plan.duration)
            ranges.append({"lower": _finite_or_none([math.degrees(con.lower)])[0],
                           "upper": _finite_or_none([math.degrees(con.upper)])[0],
                           "start": start, "end": end})
        elif isinstance(con, Waypoint):
            waypoints.append({"time": con.time, "heading": con.heading,
                              "centroid": None if con.centroid is None else list(con.centroid)})
    cells = [] if plan.route is None else [list(map(list, c)) for c in plan.route.route_cells]
    return {"regions": regions, "obstacles": obstacles, "boxes": boxes,
            "heading_ranges": ranges, "waypoints": waypoints, "route_cells": cells}


def _nodes(plan: Plan) -> tuple[dict[str, Any], str]:
    """The nodes the page interpolates (or, above MAX_NODES, even samples of the pose)
    and a note saying which."""
    if plan.times.size <= MAX_NODES:
        v, w = plan.centroid_rate, plan.heading_rate
        smooth = v is not None and w is not None
        return {"times": plan.times.tolist(), "centroid": plan.centroid.tolist(),
                "heading": plan.heading.tolist(),
                "centroid_rate": v.tolist() if v is not None and smooth else None,
                "heading_rate": w.tolist() if w is not None and smooth else None}, ""
    times = np.linspace(0.0, plan.duration, MAX_NODES)
    centroid, heading = plan.pose(times)
    note = (f"The plan has {plan.times.size} nodes; this page holds its pose at "
            f"{MAX_NODES} even times and moves linearly between them.")
    return {"times": times.tolist(), "centroid": centroid.tolist(), "heading": heading.tolist(),
            "centroid_rate": None, "heading_rate": None}, note


def _summary(plan: Plan) -> str:
    f = plan.formation
    dim = "3-D " if f.offsets.shape[1] == 3 else ""
    parts = [f"{f.n_agents} agents ({dim}formation)", f"{plan.steps} steps",
             f"duration {plan.duration:g} s", f"cost J = {plan.cost:.6g}",
             f"{plan.solution.solver}, {plan.solution.status.value}"]
    if plan.mode is not None:
        parts.append(f"{plan.mode} mode")
    if plan.dynamics != "velocity":
        parts.append(f"{plan.dynamics} dynamics")
    return "; ".join(parts)


def view_data(plan: Plan, title: str = "") -> dict[str, Any]:
    """What the page embeds, as plain JSON values.

    Keys: ``times``, ``centroid``, ``heading`` (radians from the start heading) and
    for smooth plans ``centroid_rate``, ``heading_rate`` (else None): the nodes;
    ``offsets`` (the agents' d_i), ``shape`` (the body's outline in the body frame:
    the hull of the agents and the carried body), ``colors``, ``shown`` (agents whose
    paths are drawn), ``start``, ``goal``, ``scene`` (see :func:`_scene`), ``dim``,
    ``title``, ``summary`` and ``note``.
    """
    f = plan.formation
    n = f.n_agents
    nodes, note = _nodes(plan)
    shape = body_hull(f.offsets[:, :2], plan.body, f.start_centroid[:2])
    return {
        "title": title or "formqp plan", "summary": _summary(plan), "note": note,
        "dim": int(f.offsets.shape[1]), "dynamics": plan.dynamics, **nodes,
        "offsets": f.offsets.tolist(), "shape": shape.tolist(), "carried": plan.body is not None,
        "colors": agent_colors(n), "shown": shown_agents(n).tolist(),
        "start": f.start[:, :2].tolist(), "goal": f.goal[:, :2].tolist(),
        "scene": _scene(plan),
    }


def render_html(plan: Plan, title: str = "") -> str:
    """The self-contained HTML page of ``plan`` (see the module's description)."""
    data = json.dumps(view_data(plan, title), allow_nan=False, separators=(",", ":"))
    # Inside <script>, "</" could end the element early.
    data = data.replace("</", "<\\/")
    page = resources.files(__package__).joinpath("view_page.html").read_text("utf-8")
    safe = (title or "formqp plan").replace("&", "&amp;").replace("<", "&lt;")
    return page.replace("__TITLE__", safe).replace("__DATA__", data)


def write_html(plan: Plan, path: str | Path, title: str = "") -> Path:
    """Write :func:`render_html`'s page to ``path``; returns the path."""
    target = Path(path)
    target.write_text(render_html(plan, title), "utf-8")
    return target
