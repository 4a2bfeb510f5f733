"""The HTML view, in a real browser: Debian's Chromium, headless, driven by selenium.

The page interpolates the embedded nodes itself; these tests read back what it drew
(the agents' world and screen positions it exposes as ``window.formqpView.last``, and
the canvas pixels there) and compare them with :meth:`Plan.at`, after moving the time
slider with the mouse and the keyboard, and after play and pause.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import formqp
from formqp.io import view

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1200,900")


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """A headless Chromium (a fresh profile) under chromedriver, or a skip saying why."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).is_file()]
    if missing:
        pytest.skip(f"no browser to test the HTML view: {', '.join(missing)} missing "
                    f"(apt-get install chromium chromium-driver)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[dev]')")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


def _open(driver, plan: formqp.Plan, path: Path, title: str = "test plan") -> None:
    view.write_html(plan, path, title=title)
    driver.get(path.resolve().as_uri())
    deadline = time.monotonic() + 20
    while not driver.execute_script("return !!(window.formqpView && formqpView.ready)"):
        assert time.monotonic() < deadline, driver.get_log("browser")
        time.sleep(0.05)
    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors


def _last(driver) -> dict:
    return driver.execute_script("return formqpView.last")


_PIXELS = """
const c = document.getElementById('scene'), g = c.getContext('2d');
const r = window.devicePixelRatio || 1;
return arguments[0].map(p => Array.from(
    g.getImageData(Math.round(p[0] * r), Math.round(p[1] * r), 1, 1).data).slice(0, 3));
"""


def _check_drawn(driver, plan: formqp.Plan) -> dict:
    """The frame on screen is plan.at at the page's time: the world positions it
    computed, the screen positions it drew them at (the page's own map, checked
    against a map fitted here), and the canvas pixels there in the agent's colour."""
    last = _last(driver)
    t = last["t"]
    world = np.array(last["world"])
    assert np.abs(world - plan.at(t)).max() < 1e-9
    screen = np.array(last["screen"])
    pixels = np.array(driver.execute_script(_PIXELS, screen.tolist()))
    colors = np.array([[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in view.agent_colors(
        plan.formation.n_agents)])
    assert np.abs(pixels - colors).max() <= 2, (pixels, colors)
    return last


def _fit_screen_map(driver, plan: formqp.Plan) -> None:
    """Screen positions are an axis-aligned scaling of the world ones (y flipped), one
    scale for both axes: fitted over two frames far apart."""
    driver.execute_script("formqpView.setTime(0)")
    a = _last(driver)
    driver.execute_script("formqpView.setTime(arguments[0])", plan.duration)
    b = _last(driver)
    world = np.array(a["world"] + b["world"])[:, :2]
    screen = np.array(a["screen"] + b["screen"])
    sx = np.polyfit(world[:, 0], screen[:, 0], 1)
    sy = np.polyfit(world[:, 1], screen[:, 1], 1)
    assert sx[0] > 0 and sy[0] < 0 and sx[0] == pytest.approx(-sy[0], rel=1e-9)
    assert np.abs(np.polyval(sx, world[:, 0]) - screen[:, 0]).max() < 1e-6
    assert np.abs(np.polyval(sy, world[:, 1]) - screen[:, 1]).max() < 1e-6
    # The grid's labels sit where the same map puts their values, over the whole plot.
    ticks = driver.execute_script("return formqpView.ticks")
    left, top, width, height = ticks["plot"]
    for axis, fit, lo, size in (("x", sx, left, width), ("y", sy, top, height)):
        marks = np.array(ticks[axis])
        assert len(marks) >= 3
        assert np.abs(np.polyval(fit, marks[:, 0]) - marks[:, 1]).max() < 1e-6
        step = np.abs(np.diff(marks[:, 1])).max()
        assert marks[:, 1].min() - lo <= step and lo + size - marks[:, 1].max() <= step


@pytest.fixture(scope="module")
def turning_plan() -> formqp.Plan:
    # Three agents turn by 120° while moving: far from straight lines between nodes.
    start = [(0.0, 0.0), (1.0, 0.0), (0.5, 0.8)]
    angle = np.radians(120.0)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    goal = (np.array(start) - [0.5, 0.27]) @ rot.T + [4.0, 1.0]
    cons = [formqp.Obstacle([[1.5, 2.0], [2.5, 2.0], [2.5, 3.0], [1.5, 3.0]], clearance=0.2),
            formqp.Waypoint(1.0, centroid=(2.0, 1.0)), formqp.CentroidBox(upper=(5.0, 1.8))]
    return formqp.plan(start, goal, duration=2.0, steps=12, constraints=cons, mode="exact")


def test_the_page_draws_the_agents_where_the_plan_puts_them(browser, turning_plan, tmp_path):
    _open(browser, turning_plan, tmp_path / "view.html")
    last = _check_drawn(browser, turning_plan)
    assert last["t"] == 0.0
    _fit_screen_map(browser, turning_plan)
    # Between nodes, where the agents are on arcs: a quarter into an interval.
    h = turning_plan.times[1] - turning_plan.times[0]
    for t in (turning_plan.times[4] + 0.25 * h, turning_plan.times[9] + 0.6 * h):
        browser.execute_script("formqpView.setTime(arguments[0])", float(t))
        assert _check_drawn(browser, turning_plan)["t"] == pytest.approx(t, abs=1e-15)


def test_moving_the_slider_moves_the_agents(browser, turning_plan, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    _open(browser, turning_plan, tmp_path / "view.html")
    before = np.array(_last(browser)["world"])
    slider = browser.find_element(By.ID, "slider")
    # A click at 30 % of the slider's width from its centre: about 80 % of the time.
    ActionChains(browser).move_to_element_with_offset(
        slider, int(0.3 * slider.size["width"]), 0).click().perform()
    last = _check_drawn(browser, turning_plan)
    assert 0.6 * turning_plan.duration < last["t"] < turning_plan.duration
    assert float(slider.get_attribute("value")) == pytest.approx(
        1000 * last["t"] / turning_plan.duration, abs=1e-9)
    assert np.linalg.norm(np.array(last["world"]) - before, axis=1).min() > 0.5
    # The keyboard: three steps back, each 1/1000 of the duration.
    slider.send_keys(Keys.ARROW_LEFT * 3)
    again = _check_drawn(browser, turning_plan)
    assert again["t"] == pytest.approx(last["t"] - 3e-3 * turning_plan.duration, abs=1e-12)
    # The time panels' cursors follow, their dots on the centroid and the heading.
    cursor = browser.execute_script(
        "return formqpView.data && Array.from(document.querySelectorAll('#right canvas'))"
        ".map(c => c.id)")
    assert cursor == ["panel-centroid", "panel-heading"]
    centre, heading = turning_plan.pose(again["t"])
    assert np.abs(np.array(again["centroid"]) - centre).max() < 1e-12
    assert again["heading"] == pytest.approx(float(heading), abs=1e-12)
    assert browser.find_element(By.ID, "clock").text == f"t = {again['t']:.3f} s"


def test_play_and_pause(browser, turning_plan, tmp_path):
    from selenium.webdriver.common.by import By

    _open(browser, turning_plan, tmp_path / "view.html")
    button = browser.find_element(By.ID, "play")
    button.click()
    time.sleep(0.6)
    assert button.text == "Pause"
    button.click()
    paused = _check_drawn(browser, turning_plan)
    assert button.text == "Play" and 0.0 < paused["t"] <= turning_plan.duration
    time.sleep(0.3)
    assert _last(browser)["t"] == paused["t"]


def test_a_smooth_plan_moves_on_its_quadratics(browser, tmp_path):
    p = formqp.plan([(0, 0), (0, 1)], [(2, 0.5), (1.2, 1.1)], duration=3.0, steps=10,
                    dynamics="acceleration", constraints=[formqp.TurnRate(1.0)])
    assert p.dynamics == "acceleration"
    _open(browser, p, tmp_path / "smooth.html")
    times = np.linspace(0.0, p.duration, 37)
    drawn = browser.execute_script(
        "return arguments[0].map(t => formqpView.positionsAt(t))", times.tolist())
    assert np.abs(np.array(drawn) - p.at(times)).max() < 1e-9
    # Not linear in between: the midpoint of two nodes' positions is off the path.
    mid = 0.5 * (p.times[3] + p.times[4])
    assert np.abs(p.at(mid) - 0.5 * (p.positions[3] + p.positions[4])).max() > 1e-4
    browser.execute_script("formqpView.setTime(arguments[0])", float(mid))
    _check_drawn(browser, p)


def test_a_3d_plan_has_altitude_and_yaw_panels(browser, tmp_path):
    shape = [[-1, -1, 0], [1, -1, 1], [1, 1, 0], [-1, 1, 1]]
    start = np.array(shape, dtype=float) + [0, 0, 1]
    yaw = np.radians(90.0)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    goal = (start - start.mean(axis=0)) @ rot.T + [8, 0, 11.5]
    p = formqp.plan(start, goal, duration=10.0, steps=20)
    _open(browser, p, tmp_path / "drones.html")
    ids = browser.execute_script(
        "return Array.from(document.querySelectorAll('#right canvas')).map(c => c.id)")
    assert ids == ["panel-centroid", "panel-altitude", "panel-heading"]
    browser.execute_script("formqpView.setTime(3.3)")
    last = _check_drawn(browser, p)
    assert np.array(last["world"]).shape == (4, 3)
    centre, heading = p.pose(3.3)
    assert last["centroid"][2] == pytest.approx(centre[2], abs=1e-12)
    assert last["heading"] == pytest.approx(float(heading), abs=1e-12)


def test_the_page_needs_no_network(turning_plan, tmp_path):
    page = view.render_html(turning_plan, title="a </script> title")
    # No external resource of any kind: no src or href attribute, no URL, no import.
    assert not re.search(r"\b(src|href)\s*=", page)
    assert "http://" not in page and "https://" not in page and "import(" not in page
    assert "<link" not in page
    # The data are embedded, and a title cannot close the script early.
    raw = re.search(r'<script id="plan-data" type="application/json">(.*?)</script>', page,
                    re.S)
    assert raw is not None
    data = json.loads(raw.group(1))
    assert data["title"] == "a </script> title"
    assert np.array_equal(np.array(data["heading"]), turning_plan.heading)
    assert page.count("</script>") == 2


def test_the_scene_holds_the_clearance_route_cells_and_boxes(turning_plan):
    scene = view.view_data(turning_plan)["scene"]
    (obstacle,) = scene["obstacles"]
    outline = np.array(obstacle["outline"])
    # The clearance outline lies 0.2 m (within the polygon's chords) from the obstacle.
    assert outline[:, 0].min() == pytest.approx(1.3, abs=1e-9)
    assert outline[:, 1].max() == pytest.approx(3.2, abs=1e-9)
    assert scene["boxes"] == [{"lower": [None, None], "upper": [5.0, 1.8], "start": 0.0,
                               "end": 2.0}]
    assert scene["waypoints"][0]["centroid"] == [2.0, 1.0]
    box = formqp.Obstacle([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    glob = formqp.plan([[-2.5, -0.6], [-2.5, 0.6]], [[2.5, -0.6], [2.5, 0.6]], 4.0, 20,
                       constraints=[box])
    assert glob.route is not None
    cells = view.view_data(glob)["scene"]["route_cells"]
    assert len(cells) == len(glob.route.route_cells) >= 1
    assert np.allclose(np.array(cells[0]), np.array(glob.route.route_cells[0]))


# ---------------------------------------------------------------------------
# The command line: formqp plan --html, formqp view, --verbose and the progress bar

ROOT = Path(__file__).resolve().parents[1]


def test_plan_html_and_view_write_the_same_page(tmp_path, capsys):
    from formqp.cli import main

    out = tmp_path / "pipe"
    assert main(["plan", str(ROOT / "scenarios" / "paper_example1_pipe.toml"), "--out",
                 str(out), "--html", "--no-plot"]) == 0
    meta = json.loads((out / "plan.json").read_text())
    assert "plan.html" in meta["files"]
    page = (out / "plan.html").read_text()
    assert "wrote" in capsys.readouterr().out
    # `formqp view` makes the plan again from the recorded scenario and options.
    again = tmp_path / "view.html"
    assert main(["view", str(out / "plan.json"), "--out", str(again)]) == 0
    assert f"wrote {again}" in capsys.readouterr().out
    def data(text: str) -> dict:
        found = re.search(r'type="application/json">(.*?)</script>', text, re.S)
        assert found is not None
        return json.loads(found.group(1))

    assert data(again.read_text()) == data(page)
    # The default is plan.html beside plan.json.
    (out / "plan.html").unlink()
    assert main(["view", str(out / "plan.json")]) == 0
    assert (out / "plan.html").is_file()


def test_view_refuses_a_changed_scenario_and_missing_files(tmp_path, capsys):
    from formqp.cli import main

    scenario = tmp_path / "pipe.toml"
    shutil.copy(ROOT / "scenarios" / "paper_example1_pipe.toml", scenario)
    assert main(["plan", str(scenario), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    capsys.readouterr()
    scenario.write_text(scenario.read_text().replace("duration = 1.0", "duration = 2.0"))
    assert main(["view", str(tmp_path / "o" / "plan.json")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "changed since the plan was made" in err
    assert main(["view", str(tmp_path / "nothing.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("[1, 2]")
    assert main(["view", str(tmp_path / "bad.json")]) == 1
    assert "not a plan.json" in capsys.readouterr().err


def test_convex_steps_are_logged_under_verbose_only(tmp_path, capsys):
    from formqp.cli import main

    file = str(ROOT / "scenarios" / "between_obstacles.toml")
    assert main(["plan", file, "--out", str(tmp_path / "a"), "--no-plot"]) == 0
    quiet = capsys.readouterr()
    assert "convex step" not in quiet.err
    assert main(["plan", file, "--out", str(tmp_path / "b"), "--no-plot", "--verbose"]) == 0
    loud = capsys.readouterr()
    steps = json.loads((tmp_path / "b" / "plan.json").read_text())["plan"]["convex_steps"]
    lines = [line for line in loud.err.splitlines() if line.strip().startswith("convex step")]
    assert len(lines) == steps > 1


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_bar_counts_steps_and_names_stages(monkeypatch):
    import logging

    from formqp.io import progress

    screen = _Terminal()
    monkeypatch.setattr(sys, "stderr", screen)
    log = logging.getLogger("formqp.obstacles")
    with progress.Progress("formqp plan x", delay=0.0) as bar:
        for k in (1, 2, 3):
            log.info("convex step %d: %s %s, %d iterations, %.3g s (QP time so far %.3g s)",
                     k, "clarabel", "optimal", 12, 0.01, 0.03)
        time.sleep(1.5 * progress.TICK)
        assert "formqp plan x: planning, convex step 3 (clarabel optimal) [00:0" in (
            screen.getvalue())
        bar.stage("writing plan.png")
        assert "formqp plan x: writing plan.png (3 convex steps)" in screen.getvalue()
    assert screen.getvalue().endswith("\r")  # the bar is cleared at the end
    # A short plan shows nothing at all.
    screen.truncate(0)
    screen.seek(0)
    with progress.Progress("formqp plan y") as bar:
        bar.stage("writing plan.json")
    assert screen.getvalue() == ""


def test_a_long_plan_is_embedded_as_even_samples_of_its_pose(monkeypatch):
    p = formqp.plan([(0, 0), (0, 1)], [(3, 0), (2, 0)], duration=2.0, steps=40)
    assert view.view_data(p)["note"] == ""
    monkeypatch.setattr(view, "MAX_NODES", 11)
    data = view.view_data(p)
    times = np.linspace(0.0, 2.0, 11)
    assert np.array_equal(data["times"], times)
    centre, heading = p.pose(times)
    assert np.array_equal(data["centroid"], centre) and np.array_equal(data["heading"], heading)
    assert data["centroid_rate"] is None and "41 nodes" in data["note"]


def test_an_obstacle_is_drawn_where_it_is_in_its_window(browser, tmp_path):
    """A box that moves on at 1 m/s until 6 s: in the frame at 1 s it is 1 m on, after
    6 s it is gone; the scene says its window and velocity."""
    aisle = formqp.Region([[-1, -1], [13, -1], [13, 1], [-1, 1]])
    box = formqp.Obstacle([[2, -1.5], [3, -1.5], [3, 1.5], [2, 1.5]], end=6.0,
                          velocity=(1.0, 0.0))
    square = [[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]]
    plan = formqp.plan(square, [[x + 12, y] for x, y in square], 8.0, 40,
                       constraints=[aisle, box])
    (shown,) = view.view_data(plan)["scene"]["obstacles"]
    assert (shown["start"], shown["end"], shown["velocity"], shown["always"]) == (
        0.0, 6.0, [1.0, 0.0], False)
    _open(browser, plan, tmp_path / "view.html")
    browser.execute_script("formqpView.setTime(1.0)")
    (here,) = _last(browser)["obstacles"]
    assert np.allclose(np.sort(np.array(here)[:, 0])[[0, -1]], [3.0, 4.0])
    browser.execute_script("formqpView.setTime(7.0)")
    assert _last(browser)["obstacles"] == []
