"""Occupancy-grid maps: the obstacles cover every blocked cell of the raster (read here
with Pillow and classified by hand, as map_server does), stay off free cells far from
them, and a plan through the shipped warehouse keeps every agent out of the raster's
occupied cells."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
import yaml
from PIL import Image
from scipy import ndimage

import formqp
from formqp.errors import FormqpError, ScenarioError
from formqp.io.maps import load_map
from formqp.io.scenario import parse_scenario, run_scenario

ROOT = Path(__file__).resolve().parents[1]
WAREHOUSE = ROOT / "scenarios" / "maps" / "warehouse.yaml"


def _write_map(folder: Path, pixels: np.ndarray, name: str = "m", **fields) -> Path:
    Image.fromarray(pixels.astype(np.uint8)).save(folder / f"{name}.pgm")
    meta = {"image": f"{name}.pgm", "resolution": 0.1, "origin": [0.0, 0.0, 0.0],
            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, **fields}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(meta))
    return path


def _raster(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Occupied and unknown cells as map_server's trinary mode reads them."""
    meta = yaml.safe_load(path.read_text())
    with Image.open(path.parent / meta["image"]) as im:
        pixels = np.asarray(im.convert("L"), dtype=float)
    occ = pixels / 255.0 if meta.get("negate", 0) else (255.0 - pixels) / 255.0
    occupied = occ > meta["occupied_thresh"]
    free = occ < meta["free_thresh"]
    return occupied, ~occupied & ~free, meta


def _cell_of(points: np.ndarray, meta: dict, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of world points, yaw 0: column from x, rows counted from the top."""
    res, (x0, y0, _) = meta["resolution"], meta["origin"]
    col = np.floor((points[..., 0] - x0) / res).astype(int)
    row = rows - 1 - np.floor((points[..., 1] - y0) / res).astype(int)
    return row, col


def _within(points: np.ndarray, grid) -> np.ndarray:
    """For each point, whether some obstacle (with its clearance) reaches it."""
    pts = shapely.points(points)
    near = np.zeros(len(points), dtype=bool)
    for ob in grid.obstacles:
        near |= shapely.distance(shapely.Polygon(ob.vertices), pts) <= ob.clearance + 1e-9
    return near


def _cell_samples(mask: np.ndarray, res: float, origin=(0.0, 0.0)) -> np.ndarray:
    """3 x 3 points inside each cell of ``mask`` (strictly inside, yaw 0)."""
    rows = mask.shape[0]
    r, c = np.nonzero(mask)
    f = np.array([0.1, 0.5, 0.9])
    fx, fy = np.meshgrid(f, f)
    x = origin[0] + (c[:, None] + fx.ravel()) * res
    y = origin[1] + (rows - 1 - r[:, None] + fy.ravel()) * res
    return np.stack([x.ravel(), y.ravel()], axis=-1)


def _blocks() -> np.ndarray:
    """A 30 x 40 map: a rectangle, an L, a single cell, an unknown patch, free elsewhere."""
    image = np.full((30, 40), 254)
    image[3:8, 4:20] = 0            # rectangle
    image[12:26, 25:29] = 0         # the L's upright
    image[22:26, 29:37] = 0         # the L's foot
    image[15, 8] = 0                # one cell
    image[20:24, 5:10] = 205        # unknown
    return image


@pytest.mark.parametrize("clearance", [0.0, 0.15])
def test_obstacles_cover_every_blocked_cell_and_leave_far_cells_free(tmp_path, clearance):
    path = _write_map(tmp_path, _blocks())
    grid = load_map(path, clearance=clearance)
    occupied, unknown, meta = _raster(path)
    assert occupied.sum() == 5 * 16 + 14 * 4 + 4 * 8 + 1 and unknown.sum() == 20
    blocked = occupied | unknown
    res = meta["resolution"]
    assert _within(_cell_samples(blocked, res), grid).all()
    # Free cells well away from every blocked one are not taken.
    far = ndimage.distance_transform_edt(~blocked) * res > (clearance + grid.margin
                                                            + 2 * res)
    assert far.sum() > 300
    assert not _within(_cell_samples(far, res), grid).any()
    assert all(ob.clearance == pytest.approx(clearance + grid.margin) for ob in grid.obstacles)
    assert 0 < grid.margin <= res  # within the half-cell simplification and the corner cuts
    # The L is not convex: it takes more than one piece; the rectangle one.
    assert 5 <= len(grid.obstacles) <= 8
    np.testing.assert_allclose(sorted(map(tuple, grid.region.array)),
                               [(0, 0), (0, 3), (4, 0), (4, 3)], atol=1e-12)


def test_unknown_cells_block_unless_asked(tmp_path):
    path = _write_map(tmp_path, _blocks())
    occupied, unknown, meta = _raster(path)
    grid = load_map(path, unknown="free")
    inside_unknown = _cell_samples(unknown, meta["resolution"])
    far_from_occupied = ndimage.distance_transform_edt(~occupied)[unknown].min() > 2
    assert far_from_occupied and not _within(inside_unknown, grid).any()
    assert _within(inside_unknown, load_map(path)).all()


def test_negate_and_raw_modes_read_as_map_server_does(tmp_path):
    image = np.full((10, 12), 254)
    image[2:5, 3:9] = 0
    plain = load_map(_write_map(tmp_path, image, "plain"))
    negated = load_map(_write_map(tmp_path, 254 - image, "neg", negate=1))
    for grid in (plain, negated):
        np.testing.assert_array_equal(grid.occupied, image == 0)
    raw = np.zeros((10, 12))
    raw[2:5, 3:9] = 100
    raw[7, 7] = 255  # unknown in raw mode
    grid = load_map(_write_map(tmp_path, raw, "raw", mode="raw"))
    np.testing.assert_array_equal(grid.occupied, raw == 100)
    assert grid.unknown.sum() == 1 and grid.unknown[7, 7]


def test_origin_and_yaw_place_the_map(tmp_path):
    image = np.full((10, 20), 254)
    image[0, 0] = 0  # the top-left cell
    x0, y0, yaw = 5.0, -2.0, math.pi / 2
    grid = load_map(_write_map(tmp_path, image, origin=[x0, y0, yaw]))
    res = 0.1
    # The cell's centre in the map's frame, (0.5, 9.5) cells, turned by the yaw.
    u, v = 0.5 * res, 9.5 * res
    centre = np.array([x0 + math.cos(yaw) * u - math.sin(yaw) * v,
                       y0 + math.sin(yaw) * u + math.cos(yaw) * v])
    assert grid.blocked(centre[None])[0] and _within(centre[None], grid).all()
    assert grid.cells(centre[None]) == (np.array([0]), np.array([0]))
    corners = np.array([[x0, y0], [x0, y0 + 20 * res], [x0 - 10 * res, y0 + 20 * res],
                        [x0 - 10 * res, y0]])
    region = shapely.Polygon(grid.region.vertices)
    assert region.symmetric_difference(shapely.Polygon(corners)).area < 1e-12
    assert region.area == pytest.approx(2.0)


@pytest.mark.parametrize(("fields", "message"), [
    ({"resolution": None}, "resolution"),
    ({"mode": "fancy"}, "mode"),
    ({"origin": [0, 0]}, "origin"),
    ({"negate": 2}, "negate"),
    ({"free_thresh": 0.9}, "free_thresh"),
    ({"image": "missing.pgm"}, "image"),
    ({"colour": 1}, "colour"),
])
def test_bad_map_files_name_the_field(tmp_path, fields, message):
    path = _write_map(tmp_path, _blocks(), **fields)
    with pytest.raises(FormqpError, match=message):
        load_map(path)
    with pytest.raises(FormqpError, match="clearance"):
        load_map(WAREHOUSE, clearance=-1.0)


def test_scenario_files_take_a_map(tmp_path):
    path = _write_map(tmp_path, _blocks())
    text = f"""
name = "m"
duration = 5.0
steps = 10
start = [[0.5, 0.5], [1.0, 0.5]]
goal = [[3.0, 0.5], [3.5, 0.5]]
map = {{ file = "{path.name}", clearance = 0.05 }}
[[constraints]]
type = "CentroidSpeed"
max = 5.0
"""
    (tmp_path / "s.toml").write_text(text)
    s = formqp.load_scenario(tmp_path / "s.toml")
    grid = load_map(path, clearance=0.05)
    assert s.constraints[0] == formqp.CentroidSpeed(5.0)  # the file's own come first
    assert s.constraints[1:] == grid.constraints
    with pytest.raises(ScenarioError, match=r"map: .*cannot read the map"):
        parse_scenario(text.replace(path.name, "nowhere.yaml"), source=str(tmp_path / "x.toml"))
    with pytest.raises(ScenarioError, match=r"map\.colour"):
        parse_scenario(text.replace("clearance = 0.05", "colour = 1"),
                       source=str(tmp_path / "x.toml"))


@pytest.fixture(scope="module")
def warehouse():
    result = run_scenario(ROOT / "scenarios" / "warehouse_map.toml")
    assert result.ok, result.error
    return result


def test_warehouse_plan_keeps_every_agent_out_of_the_rasters_occupied_cells(warehouse):
    p = warehouse.plan
    occupied, unknown, meta = _raster(WAREHOUSE)
    blocked = occupied | unknown
    rows, cols = blocked.shape
    t = np.linspace(0.0, p.duration, 40 * p.steps + 1)  # 40 samples per interval
    agents = p.at(t)
    # The pipe between the agents too, and points the clearance (5 cm) away from them.
    s = np.linspace(0.0, 1.0, 21)[None, :, None]
    pipe = agents[:, :1] * (1 - s) + agents[:, 1:] * s
    angles = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    ring = 0.049 * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    around = (pipe[:, :, None, :] + ring[None, None]).reshape(-1, 2)
    for points in (agents.reshape(-1, 2), pipe.reshape(-1, 2), around):
        row, col = _cell_of(points, meta, rows)
        assert ((row >= 0) & (row < rows) & (col >= 0) & (col < cols)).all()
        assert not blocked[row, col].any()
    # The route goes through the door: some sample lies in the middle wall's column.
    wall_x = agents[..., 0]
    assert (np.abs(wall_x) < 0.1).any()
