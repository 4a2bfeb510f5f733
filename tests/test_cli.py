"""The ``formqp`` command end to end, in a fresh interpreter as a user runs it."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import formqp

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "formqp.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def read_positions(path: Path, n_agents: int) -> np.ndarray:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["agent"]) for r in rows[:n_agents]] == list(range(n_agents))
    return np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, n_agents, 2)


@pytest.mark.subprocess
def test_plan_writes_csv_json_and_figure(tmp_path):
    out = tmp_path / "pipe"
    res = run("plan", "scenarios/table_speed_zone.toml", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "cost            16.14" in res.stdout
    assert "constraints bind" in res.stdout and "expect" in res.stdout
    assert "pass" in res.stdout

    # The CSV is the plan the library computes for the same scenario.
    s = formqp.load_scenario(SCENARIOS / "table_speed_zone.toml")
    p = formqp.plan(s.start, s.goal, s.duration, s.steps, constraints=s.constraints)
    np.testing.assert_allclose(read_positions(out / "trajectory.csv", 4), p.positions,
                               rtol=0, atol=1e-9)

    meta = json.loads((out / "plan.json").read_text())
    assert meta["result"]["ok"] is True and meta["result"]["check"] == "pass"
    assert meta["plan"]["cost"] == pytest.approx(p.cost, abs=1e-9)
    assert meta["plan"]["solver"] == "clarabel" and meta["plan"]["status"] == "optimal"
    assert meta["scenario"]["name"] == "table_speed_zone"
    assert meta["versions"]["formqp"] == formqp.__version__ and meta["versions"]["clarabel"]
    assert set(meta["files"]) == {"trajectory.csv", "plan.png"}
    # Constraints hold on the agent paths up to the solver's tolerance.
    assert all(v <= 1e-9 for v in meta["plan"]["violations"].values())

    with Image.open(out / "plan.png") as im:
        assert im.format == "PNG"
        width, height = im.size
        assert 800 <= width <= 2000 and 300 <= height <= 1000
        pixels = np.asarray(im.convert("RGB"), dtype=float)
    # Not a blank canvas: the red centroid path is drawn.
    red = (pixels[..., 0] > 200) & (pixels[..., 1] < 60) & (pixels[..., 2] < 60)
    assert red.sum() > 100
    assert not list(out.glob(".*.tmp"))


@pytest.mark.subprocess
def test_plan_options_no_plot_solver_steps_animate(tmp_path):
    out = tmp_path / "o"
    res = run("plan", "scenarios/paper_example1_pipe.toml", "--out", str(out), "--no-plot",
              "--solver", "osqp", "--steps", "20", "--animate")
    assert res.returncode == 0, res.stderr
    assert not (out / "plan.png").exists()
    meta = json.loads((out / "plan.json").read_text())
    assert meta["plan"]["solver"] == "osqp" and meta["plan"]["steps"] == 20
    assert meta["options"] == {"solver": "osqp", "steps": 20, "plot": False, "animate": True}
    assert read_positions(out / "trajectory.csv", 2).shape == (21, 2, 2)
    with Image.open(out / "plan.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames >= 20
        assert min(gif.size) >= 150


@pytest.mark.subprocess
def test_expected_infeasible_is_success_and_unmet_expect_is_failure(tmp_path):
    res = run("plan", "scenarios/infeasible_speed_limit.toml", "--out", str(tmp_path / "a"))
    assert res.returncode == 0, res.stderr
    assert "infeasible" in res.stdout and "expect          status infeasible: pass" in res.stdout

    wrong = tmp_path / "wrong.toml"
    wrong.write_text((SCENARIOS / "paper_example1_pipe.toml").read_text()
                     .replace("cost = 0.635526", "cost = 0.7"))
    res = run("plan", str(wrong), "--out", str(tmp_path / "b"), "--no-plot")
    assert res.returncode == 1
    assert "fail" in res.stdout and "[expect] not met" in res.stderr


@pytest.mark.subprocess
def test_user_errors_have_no_traceback_unless_debug(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration = 1.0\nstart = [[0, 0], [0, 1]]\n'
                   'goal = [[0, 0], [0, 2]]\n')
    res = run("plan", str(bad), "--out", str(tmp_path / "o"))
    assert res.returncode == 1
    assert f"{bad}: goal: not congruent" in res.stderr and "agents 0 and 1" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()  # validation fails before anything runs

    res = run("--debug", "plan", str(bad))
    assert res.returncode == 1 and "Traceback" in res.stderr and "ScenarioError" in res.stderr


@pytest.mark.subprocess
def test_usage_errors_exit_2(tmp_path):
    res = run("plan", str(tmp_path / "missing.toml"))
    assert res.returncode == 2 and "no such file" in res.stderr
    res = run("plan", "scenarios/paper_example1_pipe.toml", "--steps", "0")
    assert res.returncode == 2 and "--steps" in res.stderr
    res = run("plan", "scenarios/paper_example1_pipe.toml", "--solver", "nope")
    assert res.returncode == 2 and "unknown solver" in res.stderr
    res = run("frobnicate")
    assert res.returncode == 2
    res = run("batch", str(tmp_path / "nowhere"))
    assert res.returncode == 2 and "no such file or folder" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.subprocess
def test_solvers_lists_every_backend_through_the_installed_script():
    exe = shutil.which("formqp")
    assert exe is not None, "the formqp console script is not installed (pip install -e .)"
    res = subprocess.run([exe, "solvers"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    lines = res.stdout.splitlines()
    for name in ("piqp", "clarabel", "osqp", "cvxpy"):
        (line,) = [ln for ln in lines if ln.startswith(name)]
        assert ("installed, version" in line) == (name in formqp.available_solvers())
    # What auto (the default) picks, and why: the first backend that takes the QP exactly.
    assert any(ln.startswith("auto (default)") for ln in lines)
    picks = formqp.solvers.auto_choices()
    (linear,) = [ln for ln in lines if "linear rows only" in ln]
    (cones,) = [ln for ln in lines if "with norm cones" in ln]
    assert linear.endswith(f"-> {picks['linear rows only']}")
    assert cones.endswith(f"-> {picks['with norm cones']}")


def test_main_returns_codes_in_process(capsys):
    from formqp.cli import main

    assert main(["solvers"]) == 0
    assert main(["plan"]) == 2  # FILE missing: argparse's usage error
    assert "FILE" in capsys.readouterr().err


def test_the_drawn_body_is_the_convex_hull():
    from formqp.geometry import convex_hull as body_outline

    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.2, 0.7]])
    hull = body_outline(square)
    assert sorted(map(tuple, hull.tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    x, y = hull[:, 0], hull[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(1.0)  # ccw
    assert body_outline(np.array([[0, 0], [1, 1], [2, 2]])).tolist() == [[0, 0], [2, 2]]


@pytest.mark.subprocess
def test_plan_reports_the_convex_steps_of_an_exact_plan(tmp_path):
    res = run("plan", "scenarios/door_pipe.toml", "--out", str(tmp_path), "--no-plot")
    assert res.returncode == 0, res.stderr
    meta = json.loads((tmp_path / "plan.json").read_text())["plan"]
    assert meta["mode"] == "exact" and meta["converged"] is True
    # The first plan that meets the constraints comes within 30 steps; the search
    # over line patterns after it takes the rest.
    assert 1 < meta["first_plan_steps"] <= 30 < meta["convex_steps"]
    assert f"{meta['convex_steps']} convex steps, converged True" in res.stdout
