r"""Half-plane rows of regions, corridors and obstacles, and the obstacles' lines.

Between nodes
    On an interval the centroid moves straight and the heading turns at a constant
    rate by ``φ_k = θ_{k+1} − θ_k``, so a vertex strays from the chord between its
    two node positions by at most ``|b_j| (1 − cos(φ_k / 2))`` (the arc's sagitta,
    :func:`formqp.geometry.sagitta`). Every half-plane condition is therefore imposed
    at both ends of each interval, on the same line, with that margin added:

    .. math:: u \cdot p_j(t_k) + |b_j| (1 - \cos(φ_k/2)) \le γ, \quad k \in \{i, i+1\},

    which is sufficient for the whole swept shape, not only the nodes. A region gives
    one such line per edge; an obstacle one line per interval, touching the obstacle
    (``γ = −max_o u·o − clearance`` in the form above).

Obstacle lines
    For every interval and obstacle a separating line starts as the direction between
    the obstacle and the hull of the shape at the interval's two ends (closest-point
    direction when apart; when they overlap, the direction from the obstacle's
    centroid to the shape's, which neighbouring intervals share). In conservative
    mode the shape is the centroid alone and the rows are pushed in by the shape's
    radius. After each exact step every line is kept as turned or picked afresh from
    the geometry, whichever the iterate violates less.

Corridors
    Each interval is assigned to one region, in order; a node between two intervals
    of different regions lies in both.

Smooth plans
    With the set-up's :class:`.setup.ControlPoses` the poses are a smooth plan's
    Bézier control points: each interval's rows stand at both ends of the three edges
    of its control triangle (segments of consecutive control poses), and its lines
    are picked from the shape at its three control poses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry import halfplanes, hull_separation, sagitta
from ..model.constraints import Constraint
from ..model.regions import Corridor, Obstacle, Region
from .setup import ControlPoses, Setup, setup_shape_at

__all__ = ["Lines", "Rows", "better_lines", "build_rows"]


@dataclass(frozen=True)
class Rows:
    node: NDArray[np.int64]
    interval: NDArray[np.int64]      # −1: no sagitta margin (an isolated node)
    offset: NDArray[np.float64]      # (R, 2): b
    normal: NDArray[np.float64]      # (R, 2): u
    bound: NDArray[np.float64]       # γ
    owner: NDArray[np.int64]         # index into the constraint labels
    line: NDArray[np.int64]          # index into the obstacle lines; −1: a region edge
    group: NDArray[np.int64]         # rows of one line on one interval share a slack

    @property
    def size(self) -> int:
        return int(self.node.size)

    @property
    def groups(self) -> int:
        return int(self.group.max(initial=-1)) + 1

    def violation(self, centroid: NDArray, heading: NDArray) -> float:
        """The penalised violation: per group, its rows' largest, summed."""
        worst = np.zeros(self.groups)
        np.maximum.at(worst, self.group, self.value(centroid, heading))
        return float(worst.sum())

    def subset(self, keep: NDArray[np.bool_]) -> Rows:
        """The rows where ``keep``, their groups numbered afresh."""
        _, group = np.unique(self.group[keep], return_inverse=True)
        return Rows(self.node[keep], self.interval[keep], self.offset[keep],
                     self.normal[keep], self.bound[keep], self.owner[keep], self.line[keep],
                     group.astype(np.int64))

    def value(self, centroid: NDArray, heading: NDArray) -> NDArray[np.float64]:
        """True left side minus γ (> 0: violated)."""
        # u·(c + R(θ)b) = u·c + cos θ (u·b) + sin θ (u × b), without forming R(θ) per row;
        # the trigonometry once per node and interval, not per row.
        c = centroid[self.node]
        ux, uy, bx, by = self.normal[:, 0], self.normal[:, 1], self.offset[:, 0], \
            self.offset[:, 1]
        out = (ux * c[:, 0] + uy * c[:, 1] + np.cos(heading)[self.node] * (ux * bx + uy * by)
               + np.sin(heading)[self.node] * (uy * bx - ux * by) - self.bound)
        has = np.flatnonzero(self.interval >= 0)
        out[has] += (np.hypot(bx[has], by[has])
                     * sagitta(np.diff(heading))[self.interval[has]])
        return out


def _concat(parts: Sequence[Rows]) -> Rows:
    if not parts:
        return Rows(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)),
                     np.zeros(0), np.zeros(0, int), np.zeros(0, int), np.zeros(0, int))
    first = np.cumsum([0] + [p.groups for p in parts[:-1]])
    node, interval, offset, normal, bound, owner, line = (
        np.concatenate([getattr(p, f) for p in parts])
        for f in ("node", "interval", "offset", "normal", "bound", "owner", "line"))
    group = np.concatenate([p.group + g for p, g in zip(parts, first, strict=True)])
    return Rows(node, interval, offset, normal, bound, owner, line, group)


@dataclass(frozen=True)
class Lines:
    """The separating lines of obstacles, one per obstacle and interval (or lone node).

    Line ℓ has unit normal ``n(ψ_ℓ) = (cos ψ_ℓ, sin ψ_ℓ)``, pointing from the
    obstacle to the shape, and touches the obstacle pushed out by its clearance: the
    shape must satisfy ``n·p >= max_o n·o + clearance``.
    """

    angle: NDArray[np.float64]       # (L,) ψ
    ref: NDArray[np.float64]         # (L, 2) a point of the obstacle (its centroid)
    verts: NDArray[np.float64]       # (L, V, 2) obstacle vertices relative to ref
    clearance: NDArray[np.float64]   # (L,)
    interval: NDArray[np.int64]      # (L,) the line's interval, or −(k+1) for node k alone
    obstacle: NDArray[np.int64]      # (L,) which obstacle (0, 1, … in constraint order)

    @property
    def size(self) -> int:
        return int(self.angle.size)

    def normal(self) -> NDArray[np.float64]:
        return np.stack([np.cos(self.angle), np.sin(self.angle)], axis=1)

    def support(self) -> NDArray[np.float64]:
        """``max_o n·(o − ref)`` per line."""
        return np.einsum("la,lva->lv", self.normal(), self.verts).max(axis=1, initial=-np.inf)

    def turned(self, angle: NDArray[np.float64]) -> Lines:
        return Lines(angle, self.ref, self.verts, self.clearance, self.interval,
                      self.obstacle)

    def shifted(self, obstacle: int, by: int) -> NDArray[np.float64]:
        """Angles with the lines of one obstacle moved ``by`` intervals later: each
        interval takes the angle of the one ``by`` before it (the first or last
        repeated at the ends)."""
        angle = self.angle.copy()
        pick = np.flatnonzero((self.obstacle == obstacle) & (self.interval >= 0))
        order = pick[np.argsort(self.interval[pick])]
        source = np.clip(np.arange(order.size) - by, 0, max(order.size - 1, 0))
        angle[order] = self.angle[order[source]]
        return angle

    def apply(self, rows: Rows) -> Rows:
        """``rows`` with every obstacle row on these lines."""
        on = np.flatnonzero(rows.line >= 0)
        line = rows.line[on]
        n = self.normal()
        normal, bound = rows.normal.copy(), rows.bound.copy()
        normal[on] = -n[line]
        bound[on] = -(np.einsum("la,la->l", n, self.ref) + self.support()
                      + self.clearance)[line]
        return Rows(rows.node, rows.interval, rows.offset, normal, bound, rows.owner,
                     rows.line, rows.group)

    def violation(self, rows: Rows, centroid: NDArray, heading: NDArray) -> NDArray:
        """Per line, the largest true violation of its rows (as in the penalty)."""
        on = rows.line >= 0
        worst = np.zeros(self.size)
        np.maximum.at(worst, rows.line[on], self.apply(rows).value(centroid, heading)[on])
        return worst


def _expand(intervals: NDArray, normals: NDArray, bounds: NDArray, owner: int,
            offsets: NDArray, first_line: int = -1, poses: ControlPoses | None = None) -> Rows:
    """Rows for lines (one per entry of ``intervals``) at both ends of each of the
    interval's segments and every vertex; ``intervals`` may hold −(k+1) for a line at
    node k alone. With ``first_line`` the lines are obstacle lines ``first_line,
    first_line + 1, …``. The segments are the interval itself, or with ``poses`` the
    three edges of its control triangle (:class:`.setup.ControlPoses`)."""
    m = offsets.shape[0]
    alone = intervals < 0
    lone = np.where(alone, -intervals - 1, 0)
    if poses is None:
        seg = np.where(alone, 0, intervals)[:, None]
    else:
        seg = poses.segments(np.where(alone, 0, intervals))
        lone = poses.node_pose(lone)
    S = seg.shape[1]
    # Per line: its segments' two ends, or its lone pose once.
    ends = np.stack([seg, seg + 1], axis=2).reshape(intervals.size, 2 * S)   # (L, 2S)
    ends[alone] = lone[alone, None]
    keep = np.where(alone[:, None], np.arange(2 * S)[None, :] < 1, True)      # (L, 2S)
    line = np.repeat(np.arange(intervals.size), 2 * S)[keep.ravel()]
    node = ends.ravel()[keep.ravel()]
    segment = np.repeat(seg, 2, axis=1).ravel()[keep.ravel()]
    node, line, segment = np.repeat(node, m), np.repeat(line, m), np.repeat(segment, m)
    vert = np.tile(np.arange(m), node.size // m)
    return Rows(node=node, interval=np.where(alone[line], -1, segment),
                 offset=offsets[vert], normal=normals[line], bound=bounds[line],
                 owner=np.full(node.size, owner),
                 line=line + first_line if first_line >= 0 else np.full(node.size, -1),
                 group=line)


def _window(con: Constraint, times: NDArray) -> tuple[NDArray, NDArray]:
    """Intervals overlapping the window (so the whole of each is constrained) and the
    window's nodes that no such interval covers, as −(k+1)."""
    intervals = np.flatnonzero(con.overlap_mask(times))
    nodes = np.flatnonzero(con.node_mask(times))
    covered = np.zeros(times.size, bool)
    covered[intervals] = covered[intervals + 1] = True
    return intervals, -(nodes[~covered[nodes]] + 1)


def _line_poses(setup: Setup, ids: NDArray, alone: bool) -> NDArray[np.int64]:
    """The poses each line's shape is picked from: its lone node's, or its interval's
    two nodes (a smooth plan's control poses, :class:`.setup.ControlPoses`)."""
    if alone:
        nodes = -ids - 1
        return (nodes if setup.poses is None else setup.poses.node_pose(nodes))[:, None]
    if setup.poses is None:
        return np.stack([ids, ids + 1], axis=1)
    return setup.poses.segments(ids)


def _obstacle_lines(setup: Setup, con: Obstacle, centroid: NDArray, heading: NDArray,
                    intervals: NDArray, conservative: bool) -> tuple[NDArray, NDArray]:
    """Per line (interval, or −(k+1) for node k alone): normal u and bound γ, with the
    line touching the obstacle and the shape required on its far side."""
    obst = con.array
    normals = np.empty((intervals.size, 2))
    for alone in (False, True):
        pick = np.flatnonzero((intervals < 0) == alone)
        if not pick.size:
            continue
        ids = intervals[pick]
        ends = _line_poses(setup, ids, alone)
        if conservative:
            pts = centroid[ends]                                             # (L, e, 2)
        else:
            pts = setup_shape_at(setup, centroid[ends], heading[ends]).reshape(ids.size, -1, 2)
        normal, gap = hull_separation(pts, obst)
        inside = np.flatnonzero(gap < 0)
        if inside.size and not conservative:
            # Overlapping: push away from the obstacle's centroid. The axis of least
            # penetration can flip between neighbouring intervals and leave the
            # path wedged across the obstacle.
            away = pts[inside].mean(axis=1) - obst.mean(axis=0)
            size = np.linalg.norm(away, axis=1, keepdims=True)
            normal[inside] = np.where(size > 0, away / np.maximum(size, 1e-300),
                                      normal[inside])
        normals[pick] = normal
    support = (obst @ normals.T).max(axis=0)
    return -normals, -(support + con.clearance)


def build_rows(setup: Setup, centroid: NDArray, heading: NDArray, switches: Sequence[Sequence[int]],
          conservative: bool) -> tuple[Rows, Lines]:
    """All geometric rows at the current iterate, and the obstacles' lines (picked
    from it)."""
    layout, skeleton = _layout(setup, switches, conservative)
    if not skeleton.size:
        return layout, skeleton
    normals, bounds = _picked(setup, skeleton, np.arange(skeleton.size), centroid, heading,
                              conservative)
    on = np.flatnonzero(layout.line >= 0)
    normal, bound = layout.normal.copy(), layout.bound.copy()
    normal[on] = normals[layout.line[on]]
    bound[on] = bounds[layout.line[on]] - (setup.radius if conservative else 0.0)
    rows = Rows(layout.node, layout.interval, layout.offset, normal, bound, layout.owner,
                layout.line, layout.group)
    return rows, skeleton.turned(_angle(normals))


def better_lines(setup: Setup, centroid: NDArray, heading: NDArray,
                  switches: Sequence[Sequence[int]], kept: Lines) -> tuple[Rows, Lines]:
    """Rows at a new iterate, each obstacle line either kept from the step or picked
    afresh from the geometry, whichever the iterate violates less (kept on a tie: a
    line the step turned is where the step wanted it). A kept line the iterate does
    not violate is kept without picking its fresh one, which could only tie."""
    layout, skeleton = _layout(setup, switches, False)
    if not skeleton.size:
        return layout, skeleton
    violated = kept.violation(layout, centroid, heading)
    angle = kept.angle.copy()
    need = np.flatnonzero(~(violated <= 0.0))
    if need.size:
        fresh = angle.copy()
        fresh[need] = _angle(_picked(setup, skeleton, need, centroid, heading, False)[0])
        better = skeleton.turned(fresh).violation(layout, centroid, heading)
        take = need[~(violated[need] <= better[need])]
        angle[take] = fresh[take]
    lines = skeleton.turned(angle)
    return lines.apply(layout), lines


def _picked(setup: Setup, skeleton: Lines, lines: NDArray[np.int64], centroid: NDArray,
            heading: NDArray, conservative: bool) -> tuple[NDArray, NDArray]:
    """Normals and bounds (:func:`_obstacle_lines`) of the skeleton's ``lines`` picked
    from the geometry at the iterate, in the order of ``lines``."""
    obstacles = [c for c in setup.geometric if isinstance(c, Obstacle)]
    normals, bounds = np.empty((lines.size, 2)), np.empty(lines.size)
    of = skeleton.obstacle[lines]
    for o in np.unique(of):
        at = np.flatnonzero(of == o)
        normals[at], bounds[at] = _obstacle_lines(setup, obstacles[o], centroid, heading,
                                                  skeleton.interval[lines[at]], conservative)
    return normals, bounds


def _angle(normals: NDArray) -> NDArray[np.float64]:
    """The lines' angles ψ of the rows' normals u (which point the other way, n = −u)."""
    return np.arctan2(-normals[:, 1], -normals[:, 0])


#: Layouts kept per set-up (a polish meets a few corridor assignments; the switch
#: search may try many, and the oldest go first).
LAYOUTS = 32


def _layout(setup: Setup, switches: Sequence[Sequence[int]], conservative: bool
            ) -> tuple[Rows, Lines]:
    """The rows and lines of a set-up and corridor assignment, whatever the iterate:
    region rows in full, obstacle rows and lines with their angles still to pick (the
    obstacle rows' normals and bounds are zero until a set of lines is applied). Built
    once per assignment and kept with the set-up, read only."""
    key = (conservative, tuple(tuple(int(k) for k in sw) for sw in switches))
    kept = setup.layouts.get(key)
    if kept is None:
        kept = _build_layout(setup, switches, conservative)
        for array in (*vars(kept[0]).values(), *vars(kept[1]).values()):
            array.flags.writeable = False
        while len(setup.layouts) >= LAYOUTS:
            setup.layouts.pop(next(iter(setup.layouts)))
        setup.layouts[key] = kept
    return kept


def _build_layout(setup: Setup, switches: Sequence[Sequence[int]], conservative: bool
                  ) -> tuple[Rows, Lines]:
    times = setup.problem.times
    K = setup.problem.steps
    offsets = np.zeros((1, 2)) if conservative else setup.shape
    shrink = setup.radius if conservative else 0.0
    parts = []
    refs, verts, clearances, where, which = [], [], [], [], []
    n_lines = 0
    corridor_no = 0
    for con in setup.geometric:
        owner = setup.labels[id(con)]
        if isinstance(con, Obstacle):
            lines, alone = _window(con, times)
            ids = np.concatenate([lines, alone])
            parts.append(_expand(ids, np.zeros((ids.size, 2)), np.zeros(ids.size), owner,
                                 offsets, n_lines, setup.poses))
            n_lines += ids.size
            ref = con.array.mean(axis=0)
            refs.append(np.tile(ref, (ids.size, 1)))
            verts.append((con.array - ref, ids.size))
            clearances.append(np.full(ids.size, con.clearance))
            where.append(ids)
            which.append(np.full(ids.size, len(where) - 1))
            continue
        if isinstance(con, Region):
            lines, alone = _window(con, times)
            polys = [(np.concatenate([lines, alone]), con.array)]
        else:
            assert isinstance(con, Corridor)
            edges = [0, *switches[corridor_no], K]
            corridor_no += 1
            polys = [(np.arange(edges[r], edges[r + 1]), region.array)
                     for r, region in enumerate(con.regions)]
        for ids, poly in polys:
            if not ids.size:
                continue
            n, beta = halfplanes(poly)
            parts.append(_expand(np.repeat(ids, len(beta)), np.tile(n, (ids.size, 1)),
                                 np.tile(beta, ids.size) - shrink, owner, offsets,
                                 poses=setup.poses))
    # Obstacles with fewer vertices repeat their first one, which changes no maximum.
    most = max((len(v) for v, _ in verts), default=1)
    padded = [np.tile(np.concatenate([v, np.repeat(v[:1], most - len(v), axis=0)]), (m, 1, 1))
              for v, m in verts]
    skeleton = Lines(np.zeros(n_lines),
                     np.concatenate(refs) if refs else np.zeros((0, 2)),
                     np.concatenate(padded) if padded else np.zeros((0, most, 2)),
                     np.concatenate(clearances) if clearances else np.zeros(0),
                     np.concatenate(where) if where else np.zeros(0, int),
                     np.concatenate(which) if which else np.zeros(0, int))
    return _concat(parts), skeleton


