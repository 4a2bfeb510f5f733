"""Occupancy-grid maps: a ROS ``map_server`` map as obstacles and a region.

A map is a YAML file naming an image (PGM, PNG, ...) and how to read it::

    image: warehouse.pgm        # relative to the YAML file
    resolution: 0.05            # metres per cell
    origin: [-6.0, -4.0, 0.0]   # the lower-left cell's corner (x, y) and the map's yaw
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.25
    mode: trinary               # or scale; raw takes the pixel as the occupancy in %

As map_server reads it: a pixel ``p`` of an 8-bit image has occupancy
``(255 − p) / 255`` (``p / 255`` with ``negate: 1``); above ``occupied_thresh`` the
cell is occupied, below ``free_thresh`` free, in between unknown. Row 0 of the
image is the map's top (largest y).

:func:`load_map` turns the occupied cells (and by default the unknown ones) into
:class:`~formqp.Obstacle` constraints: the outlines of the connected blocks of
cells are traced by scikit-image's marching squares, simplified by shapely within
half a cell, and split into convex pieces (shapely's constrained Delaunay
triangulation, with neighbouring triangles merged while their union stays convex).
The outlines cut the corners of the cells a little and the simplification moves
them by up to half a cell; :attr:`OccupancyMap.margin` is the largest distance of
any occupied cell from the pieces (measured, with shapely), and every obstacle's
clearance is the requested clearance plus that margin, so a plan that keeps its
obstacles' clearance keeps at least the requested clearance from every occupied
cell of the raster itself. The map's bounds are a :class:`~formqp.Region`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from ..errors import FormqpError
from ..model.constraints import Constraint
from ..model.regions import Obstacle, Region

__all__ = ["UNKNOWN_AS", "OccupancyMap", "load_map"]

#: What :func:`load_map` may do with unknown cells.
UNKNOWN_AS = ("occupied", "free")

_MODES = ("trinary", "scale", "raw")
_REQUIRED = ("image", "resolution", "origin")
_KNOWN = frozenset({*_REQUIRED, "negate", "occupied_thresh", "free_thresh", "mode"})


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A loaded occupancy grid and the constraints made from it.

    Attributes
    ----------
    source : str
        The YAML file.
    occupied, unknown : ndarray of bool, shape (rows, cols)
        The cells as map_server classifies them, row 0 at the top of the image.
    resolution : float
        Metres per cell.
    origin : ndarray, shape (3,)
        The lower-left cell's corner (x, y) and the map's yaw (radians).
    clearance : float
        The clearance asked for.
    margin : float
        How far the obstacle pieces may miss an occupied cell (see the module
        docstring); each obstacle's clearance is ``clearance + margin``.
    obstacles : tuple of Obstacle
        Convex pieces covering the blocked cells.
    region : Region
        The map's bounds.
    """

    source: str
    occupied: NDArray[np.bool_]
    unknown: NDArray[np.bool_]
    resolution: float
    origin: NDArray[np.float64]
    clearance: float
    margin: float
    obstacles: tuple[Obstacle, ...]
    region: Region

    @property
    def constraints(self) -> tuple[Constraint, ...]:
        """The region, then the obstacles: what :func:`formqp.plan` takes."""
        return (self.region, *self.obstacles)

    def cells(self, points: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """The (row, column) of the cell holding each world point (..., 2); outside the
        map the indices fall outside ``[0, rows) × [0, cols)``."""
        p = np.asarray(points, dtype=float)
        x0, y0, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = p[..., 0] - x0, p[..., 1] - y0
        u, v = c * dx + s * dy, -s * dx + c * dy  # into the map's own frame
        col = np.floor(u / self.resolution).astype(np.intp)
        row = self.occupied.shape[0] - 1 - np.floor(v / self.resolution).astype(np.intp)
        return row, col

    def blocked(self, points: ArrayLike, unknown: str = "occupied") -> NDArray[np.bool_]:
        """Whether each world point (..., 2) lies in an occupied cell (or an unknown one,
        with ``unknown="occupied"``), or outside the map."""
        row, col = self.cells(points)
        rows, cols = self.occupied.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        grid = self.occupied | self.unknown if unknown == "occupied" else self.occupied
        out = np.ones(row.shape, dtype=bool)
        out[inside] = grid[row[inside], col[inside]]
        return out


def load_map(path: str | Path, clearance: float = 0.0, *,
             unknown: str = "occupied") -> OccupancyMap:
    """Read a ROS map_server occupancy grid (YAML and its image) as obstacles and a region.

    Parameters
    ----------
    path : str or Path
        The map's YAML file.
    clearance : float
        Distance to keep from every blocked cell, metres (>= 0).
    unknown : {"occupied", "free"}
        Whether unknown cells block (default) or not.

    Returns
    -------
    OccupancyMap
        ``.constraints`` goes to :func:`formqp.plan`.

    Raises
    ------
    FormqpError
        A file that cannot be read, a missing or bad field (named), an image that is
        not a grey-level raster.
    """
    import yaml

    src = Path(path)
    try:
        text = src.read_text("utf-8")
    except OSError as exc:
        raise FormqpError(f"{src}: cannot read the map ({exc.strerror})") from None
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise FormqpError(f"{src}: not valid YAML ({exc})") from None
    fields = _Fields(str(src), meta)
    if unknown not in UNKNOWN_AS:
        raise FormqpError(f"unknown: expected one of {', '.join(UNKNOWN_AS)}, got {unknown!r}")
    if isinstance(clearance, bool) or not isinstance(clearance, numbers.Real) or not (
            math.isfinite(clearance) and clearance >= 0):
        raise FormqpError(f"clearance: expected a finite number >= 0, got {clearance!r}")
    occupied, unseen = _classify(_read_image(src.parent / fields.image, str(src)), fields)
    blocked = occupied | unseen if unknown == "occupied" else occupied
    res, origin = fields.resolution, fields.origin
    shapes, margin = _pieces(blocked, res)
    obstacles = tuple(Obstacle(_to_world(np.asarray(p.exterior.coords)[:-1], origin,
                                         blocked.shape[0], res),
                               clearance=float(clearance) + margin) for p in shapes)
    rows, cols = blocked.shape
    bounds = np.array([[0.0, 0.0], [cols, 0.0], [cols, rows], [0.0, rows]]) * res
    return OccupancyMap(source=str(src), occupied=occupied, unknown=unseen, resolution=res,
                        origin=origin, clearance=float(clearance), margin=margin,
                        obstacles=obstacles,
                        region=Region(_frame(bounds, origin)))


class _Fields:
    """The YAML's fields, checked; every failure names the file and the field."""

    def __init__(self, source: str, meta: Any) -> None:
        self.source = source
        if not isinstance(meta, dict):
            raise FormqpError(f"{source}: expected a map_server YAML mapping "
                              f"(image, resolution, origin, ...)")
        for key in _REQUIRED:
            if key not in meta:
                raise FormqpError(f"{source}: {key}: missing field")
        for key in meta:
            if key not in _KNOWN:
                raise FormqpError(f"{source}: {key}: unknown field (known: "
                                  f"{', '.join(sorted(_KNOWN))})")
        if not isinstance(meta["image"], str):
            raise self.fail("image", f"expected a file name, got {meta['image']!r}")
        self.image = meta["image"]
        self.resolution = self.number("resolution", meta["resolution"], positive=True)
        origin = meta["origin"]
        if not isinstance(origin, list) or len(origin) != 3:
            raise self.fail("origin", f"expected [x, y, yaw], got {origin!r}")
        self.origin = np.array([self.number(f"origin[{i}]", v) for i, v in enumerate(origin)])
        self.negate = meta.get("negate", 0)
        if self.negate not in (0, 1) or isinstance(self.negate, float):
            raise self.fail("negate", f"expected 0 or 1, got {self.negate!r}")
        self.occupied_thresh = self.number("occupied_thresh", meta.get("occupied_thresh", 0.65))
        self.free_thresh = self.number("free_thresh", meta.get("free_thresh", 0.25))
        if not 0.0 <= self.free_thresh <= self.occupied_thresh <= 1.0:
            raise self.fail("free_thresh", f"expected 0 <= free_thresh <= occupied_thresh <= "
                                           f"1, got {self.free_thresh} and "
                                           f"{self.occupied_thresh}")
        self.mode = meta.get("mode", "trinary")
        if self.mode not in _MODES:
            raise self.fail("mode", f"expected one of {', '.join(_MODES)}, got {self.mode!r}")

    def fail(self, field: str, message: str) -> FormqpError:
        return FormqpError(f"{self.source}: {field}: {message}")

    def number(self, field: str, value: Any, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(
                value) or (positive and value <= 0):
            want = "a positive number" if positive else "a finite number"
            raise self.fail(field, f"expected {want}, got {value!r}")
        return float(value)


def _read_image(path: Path, source: str) -> NDArray[np.uint8]:
    import imageio.v3 as iio

    try:
        image = np.asarray(iio.imread(path))
    except (OSError, ValueError) as exc:
        raise FormqpError(f"{source}: image: cannot read {path} ({exc})") from None
    if image.ndim == 3:
        # map_server averages the colour channels (an alpha channel is left out).
        image = image[..., :3].mean(axis=-1) if image.shape[-1] >= 3 else image[..., 0]
    if image.ndim != 2 or image.size == 0:
        raise FormqpError(f"{source}: image: {path} is not a 2-D raster (shape {image.shape})")
    if image.dtype != np.uint8 and not np.issubdtype(image.dtype, np.floating):
        raise FormqpError(f"{source}: image: {path} has {image.dtype} pixels; map_server "
                          f"maps are 8-bit")
    return np.asarray(image, dtype=float)


def _classify(image: NDArray, fields: _Fields) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Occupied and unknown cells, as map_server's map_loader decides them."""
    if fields.mode == "raw":
        # The pixel is the occupancy in percent; anything above 100 is unknown.
        occ = image / 100.0
        unknown = image > 100.0
        return (occ > fields.occupied_thresh) & ~unknown, unknown
    occ = image / 255.0 if fields.negate else (255.0 - image) / 255.0
    occupied = occ > fields.occupied_thresh
    free = occ < fields.free_thresh
    return occupied, ~occupied & ~free


def _pieces(blocked: NDArray[np.bool_], res: float) -> tuple[list[shapely.Polygon], float]:
    """Convex pieces covering the blocked cells, in cell units (x = column, y = rows
    up from the bottom), and how far any blocked cell lies outside them (metres)."""
    from skimage import measure

    rows = blocked.shape[0]
    # A frame of free cells closes every outline, blocks on the map's edge too.
    padded = np.pad(blocked.astype(float), 1)
    outlines = []
    for contour in measure.find_contours(padded, 0.5):
        # (row, col) of pixel centres, padded -> cell-corner coordinates, y up.
        xy = np.column_stack([contour[:, 1] - 0.5, rows - (contour[:, 0] - 0.5)])
        ring = shapely.Polygon(xy)
        if ring.is_valid and ring.area > 0:
            outlines.append(ring)
    # Holes come out as outlines of their own: the symmetric difference keeps the
    # blocked side (marching squares separates touching blocks, so outlines never cross).
    shape = shapely.union_all([]) if not outlines else outlines[0]
    for ring in outlines[1:]:
        shape = shapely.symmetric_difference(shape, ring)
    shape = shapely.make_valid(shapely.simplify(shape, 0.5, preserve_topology=True))
    polygons = [g for g in getattr(shape, "geoms", [shape]) if isinstance(g, shapely.Polygon)
                and g.area > 0]
    pieces = [p for poly in polygons for p in _convex_pieces(poly)]
    return pieces, res * _margin(blocked, pieces)


def _convex_pieces(poly: shapely.Polygon) -> list[shapely.Polygon]:
    """Convex polygons whose union is ``poly``: its constrained Delaunay triangles,
    neighbours merged greedily while the union stays convex (Hertel–Mehlhorn)."""
    triangles = list(shapely.constrained_delaunay_triangles(poly).geoms)
    pieces = [t for t in triangles if t.area > 0]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                a, b = pieces[i], pieces[j]
                if not a.touches(b) or a.intersection(b).length <= 0:
                    continue  # not sharing an edge
                union = shapely.union(a, b)
                hull = union.convex_hull
                if isinstance(union, shapely.Polygon) and hull.area - union.area <= (
                        1e-9 * hull.area):
                    pieces[i] = hull
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    # Vertices where the boundary goes straight on are dropped (Obstacle refuses them).
    return [shapely.simplify(p, 1e-9 * math.sqrt(p.area)) for p in pieces]


def _margin(blocked: NDArray[np.bool_], pieces: list[shapely.Polygon]) -> float:
    """The largest distance, in cells, from a blocked cell to the union of ``pieces``:
    the farthest vertex of what the pieces leave uncovered."""
    rows = blocked.shape[0]
    r, c = np.nonzero(blocked)
    if r.size == 0:
        return 0.0
    cells = shapely.union_all(shapely.box(c, rows - 1 - r, c + 1, rows - r))
    covered = shapely.union_all(pieces) if pieces else shapely.Polygon()
    left = shapely.difference(cells, covered)
    if left.is_empty:
        return 0.0
    points = shapely.points(shapely.get_coordinates(left))
    return float(np.max(shapely.distance(covered, points))) if pieces else math.inf


def _frame(points: NDArray, origin: NDArray) -> NDArray[np.float64]:
    """Map-frame metres (from the lower-left corner) to world coordinates."""
    x0, y0, yaw = origin
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([x0 + c * points[:, 0] - s * points[:, 1],
                            y0 + s * points[:, 0] + c * points[:, 1]])


def _to_world(cell_xy: NDArray, origin: NDArray, rows: int, res: float) -> NDArray[np.float64]:
    del rows  # cell units already have y up from the bottom row
    return _frame(cell_xy * res, origin)
