"""Write the example occupancy grid scenarios/maps/warehouse.{pgm,yaml}.

A ROS map_server map of a 12 m x 8 m warehouse at 5 cm per cell: outer walls, a wall
across the middle with a 1.2 m door, and shelves on both sides. Occupied cells are
black (0), free cells white (254) and an unexplored corner of the east room grey (205),
as map_server's own map_saver writes them (trinary, negate 0).

Run from the repository root: ``python scripts/make_warehouse_map.py``.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

RESOLUTION = 0.05  # metres per cell
ORIGIN = (-6.0, -4.0, 0.0)  # the lower-left cell's corner, and the map's yaw
WIDTH, HEIGHT = 12.0, 8.0  # metres
FREE, OCCUPIED, UNKNOWN = 254, 0, 205

#: Occupied rectangles in world coordinates: (x_min, y_min, x_max, y_max).
WALLS = [
    (-6.0, -4.0, 6.0, -3.8), (-6.0, 3.8, 6.0, 4.0),   # outer walls, south and north
    (-6.0, -4.0, -5.8, 4.0), (5.8, -4.0, 6.0, 4.0),   # west and east
    (-0.1, -4.0, 0.1, 0.4), (-0.1, 1.6, 0.1, 4.0),    # the middle wall, door y in [0.4, 1.6]
]
SHELVES = [
    (-4.6, -2.6, -1.6, -2.0), (-4.6, 1.8, -1.6, 2.4),  # west room
    (1.4, -2.4, 2.0, 0.0), (3.6, 0.6, 4.2, 3.0),       # east room
]
#: Cells never seen by the robot that made the map (unknown).
UNSEEN = [(4.8, -3.8, 5.8, -2.8)]


def raster() -> np.ndarray:
    """The map image, row 0 at the top (north), as map_server reads it."""
    cols, rows = round(WIDTH / RESOLUTION), round(HEIGHT / RESOLUTION)
    image = np.full((rows, cols), FREE, dtype=np.uint8)
    x0, y0, _ = ORIGIN
    for value, boxes in ((UNKNOWN, UNSEEN), (OCCUPIED, WALLS + SHELVES)):
        for x_min, y_min, x_max, y_max in boxes:
            c0, c1 = round((x_min - x0) / RESOLUTION), round((x_max - x0) / RESOLUTION)
            r_lo, r_hi = round((y_min - y0) / RESOLUTION), round((y_max - y0) / RESOLUTION)
            image[rows - r_hi:rows - r_lo, c0:c1] = value
    return image


def main() -> None:
    folder = Path(__file__).resolve().parents[1] / "scenarios" / "maps"
    folder.mkdir(parents=True, exist_ok=True)
    iio.imwrite(folder / "warehouse.pgm", raster(), extension=".pgm")
    (folder / "warehouse.yaml").write_text(
        "image: warehouse.pgm\n"
        "mode: trinary\n"
        f"resolution: {RESOLUTION}\n"
        f"origin: [{ORIGIN[0]}, {ORIGIN[1]}, {ORIGIN[2]}]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n")
    print(f"wrote {folder / 'warehouse.pgm'} and {folder / 'warehouse.yaml'}")


if __name__ == "__main__":
    main()
