"""Files a robot can load: a run's plan read back, resampled at a rate, as CSV files and a
ROS 2 bag; every number checked against the closed form or a numerical derivative of the
paths, not against the exporter's own formulas."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from solved_problems import EXAMPLE_GOAL, EXAMPLE_START

import formqp
from formqp.errors import FormqpError
from formqp.io.export import export, load_plan, sample_times
from formqp.io.scenario import run_scenario, write_files

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def _run_folder(tmp_path: Path, scenario: str) -> tuple[Path, formqp.Plan]:
    result = run_scenario(SCENARIOS / scenario)
    assert result.plan is not None, result.error
    folder = tmp_path / result.scenario.name
    write_files(folder, result.files(plot=False))
    return folder, result.plan


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def _example_closed_form(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Positions and velocities of the worked example (t_f = 1), by hand: the centroid at
    constant velocity, the heading at a constant rate, each agent on its arc."""
    c0, c1 = EXAMPLE_START.mean(axis=0), EXAMPLE_GOAL.mean(axis=0)
    d = EXAMPLE_START - c0
    e0, e1 = EXAMPLE_START[1] - EXAMPLE_START[0], EXAMPLE_GOAL[1] - EXAMPLE_GOAL[0]
    turn = np.arctan2(e0[0] * e1[1] - e0[1] * e1[0], e0 @ e1)
    th = turn * t
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]).transpose(2, 0, 1)
    arm = np.einsum("tab,nb->tna", rot, d)
    pos = c0 + t[:, None, None] * (c1 - c0) + arm
    vel = (c1 - c0) + turn * np.stack([-arm[..., 1], arm[..., 0]], axis=-1)
    return pos, vel, float(turn)


@pytest.mark.parametrize("scenario", ["paper_example1_pipe.toml", "smooth_turn_limits.toml",
                                      "drone_square_3d.toml", "door_pipe.toml"])
def test_load_plan_gives_the_run_back(tmp_path, scenario):
    folder, original = _run_folder(tmp_path, scenario)
    loaded = load_plan(folder / "plan.json")
    assert load_plan(folder).steps == original.steps  # the folder works too
    t = np.linspace(0.0, original.duration, 1001)
    np.testing.assert_array_equal(loaded.at(t), original.at(t))
    np.testing.assert_array_equal(loaded.velocity_at(t), original.velocity_at(t))
    assert loaded.dynamics == original.dynamics
    assert loaded.cost == pytest.approx(original.cost, rel=1e-12)
    assert loaded.solution.solver == original.solution.solver
    if original.body is not None:
        np.testing.assert_array_equal(loaded.body, original.body)


def test_load_plan_refuses_what_is_not_a_run(tmp_path):
    with pytest.raises(FormqpError, match="cannot read"):
        load_plan(tmp_path / "plan.json")
    (tmp_path / "plan.json").write_text("[1, 2]")
    with pytest.raises(FormqpError, match=r"not a plan\.json"):
        load_plan(tmp_path)
    folder = tmp_path / "fails"
    result = run_scenario(SCENARIOS / "infeasible_speed_limit.toml")
    write_files(folder, result.files(plot=False))
    with pytest.raises(FormqpError, match="no plan to load"):
        load_plan(folder)


def test_sample_times_keep_the_rate_and_end_at_the_goal():
    np.testing.assert_allclose(sample_times(1.0, 50.0), np.arange(51) / 50.0, atol=1e-15)
    t = sample_times(1.01, 50.0)
    assert t.size == 52 and t[-1] == 1.01 and t[-2] == pytest.approx(1.0)
    assert np.allclose(np.diff(t[:-1]), 0.02)
    for bad in (0.0, -1.0, float("inf"), float("nan"), True):
        with pytest.raises(FormqpError, match="rate"):
            sample_times(1.0, bad)


def test_csv_of_the_worked_example_is_the_closed_form(tmp_path):
    p = formqp.closed_form(EXAMPLE_START, EXAMPLE_GOAL, duration=1.0, steps=7)
    files = export(p, tmp_path, format="csv", rate=50)
    assert [f.name for f in files] == ["agent_0.csv", "agent_1.csv"]
    t = np.arange(51) / 50.0
    pos, vel, turn = _example_closed_form(t)
    for i, path in enumerate(files):
        header, data = _read_csv(path)
        assert header == ["time", "x", "y", "vx", "vy", "heading_rad", "heading_rate_rad_s"]
        np.testing.assert_allclose(data[:, 0], t, atol=1e-15)
        np.testing.assert_allclose(data[:, 1:3], pos[:, i], atol=1e-12)
        # On arcs the velocity turns between nodes: 7 intervals, 50 samples, exact anyway.
        np.testing.assert_allclose(data[:, 3:5], vel[:, i], atol=1e-12)
        np.testing.assert_allclose(data[:, 5], turn * t, atol=1e-12)
        np.testing.assert_allclose(data[:, 6], turn, atol=1e-12)


def _inside(plan: formqp.Plan, t: np.ndarray, margin: float) -> np.ndarray:
    """The sample times at least ``margin`` from every node (where rates may jump)."""
    gap = np.abs(t[:, None] - plan.times[None, :]).min(axis=1)
    return t[gap > margin]


def test_smooth_csv_velocities_and_accelerations_are_the_paths_derivatives(tmp_path):
    folder, original = _run_folder(tmp_path, "smooth_turn_limits.toml")
    files = export(load_plan(folder), tmp_path / "csv", rate=40)
    h = 1e-6
    for i, path in enumerate(files):
        header, data = _read_csv(path)
        assert header == ["time", "x", "y", "vx", "vy", "ax", "ay", "heading_rad",
                          "heading_rate_rad_s", "heading_acceleration_rad_s2"]
        t = data[:, 0]
        np.testing.assert_array_equal(data[:, 1:3], original.at(t)[:, i])
        keep = np.isin(t, _inside(original, t, 10 * h))
        tk = t[keep]
        # Central differences of the positions (velocity) and of the velocity
        # (acceleration): independent of the exporter's formulas.
        fd_v = (original.at(tk + h) - original.at(tk - h))[:, i] / (2 * h)
        np.testing.assert_allclose(data[keep, 3:5], fd_v, atol=1e-6)
        v_plus = (original.at(tk + 2 * h) - original.at(tk))[:, i] / (2 * h)
        v_minus = (original.at(tk) - original.at(tk - 2 * h))[:, i] / (2 * h)
        np.testing.assert_allclose(data[keep, 5:7], (v_plus - v_minus) / (2 * h), atol=2e-3)
        heading = original.pose(tk)[1]
        fd_w = (original.pose(tk + h)[1] - original.pose(tk - h)[1]) / (2 * h)
        np.testing.assert_allclose(data[keep, 7], heading, atol=1e-12)
        np.testing.assert_allclose(data[keep, 8], fd_w, atol=1e-6)


def test_3d_csv_has_altitude_and_yaw(tmp_path):
    folder, original = _run_folder(tmp_path, "drone_square_3d.toml")
    files = export(load_plan(folder), tmp_path / "csv", rate=25)
    header, data = _read_csv(files[2])
    assert header == ["time", "x", "y", "z", "vx", "vy", "vz", "yaw_rad", "yaw_rate_rad_s"]
    t = data[:, 0]
    np.testing.assert_array_equal(data[:, 1:4], original.at(t)[:, 2])
    tk = _inside(original, t, 1e-4)
    keep = np.isin(t, tk)
    h = 1e-6
    fd = (original.at(tk + h) - original.at(tk - h))[:, 2] / (2 * h)
    np.testing.assert_allclose(data[keep, 4:7], fd, atol=1e-6)


def test_velocity_plans_have_no_acceleration():
    p = formqp.closed_form(EXAMPLE_START, EXAMPLE_GOAL, steps=4)
    with pytest.raises(FormqpError, match="dynamics='acceleration'"):
        p.acceleration_at(0.5)


def _read_bag(path: Path) -> dict[str, list]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list] = {}
    with Reader(path) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append(
                (conn.msgtype, stamp, store.deserialize_cdr(raw, conn.msgtype)))
    return out


def _stamp(t) -> float:
    return t.sec + t.nanosec * 1e-9


@pytest.mark.parametrize("scenario", ["door_pipe.toml", "smooth_turn_limits.toml"])
def test_ros2_bag_read_back_with_rosbags_matches_the_plan(tmp_path, scenario):
    pytest.importorskip("rosbags", reason="the ros extra (rosbags) is not installed")
    folder, original = _run_folder(tmp_path, scenario)
    start = 1_700_000_000_000_000_000
    bag = export(load_plan(folder), tmp_path / "bag", format="ros2", rate=20, frame_id="world",
                 start_stamp=start)[0]
    topics = _read_bag(bag)
    n = original.formation.n_agents
    assert sorted(topics) == sorted([f"/formqp/agent_{i}/path" for i in range(n)]
                                    + ["/formqp/trajectory"])
    expected_t = np.arange(int(np.floor(original.duration * 20 + 1e-9)) + 1) / 20
    for i in range(n):
        [(msgtype, stamp, path)] = topics[f"/formqp/agent_{i}/path"]
        assert msgtype == "nav_msgs/msg/Path" and stamp == start
        t = np.array([_stamp(ps.header.stamp) for ps in path.poses]) - start * 1e-9
        np.testing.assert_allclose(t, expected_t, atol=1e-6)
        assert {ps.header.frame_id for ps in path.poses} == {"world"}
        xy = np.array([[ps.pose.position.x, ps.pose.position.y] for ps in path.poses])
        np.testing.assert_allclose(xy, original.at(expected_t)[:, i], atol=1e-12)
        # The orientation is the turn since the start, about the vertical.
        q = np.array([[ps.pose.orientation.z, ps.pose.orientation.w] for ps in path.poses])
        np.testing.assert_allclose(2 * np.arctan2(q[:, 0], q[:, 1]),
                                   original.pose(expected_t)[1], atol=1e-12)
    [(msgtype, stamp, traj)] = topics["/formqp/trajectory"]
    assert msgtype == "trajectory_msgs/msg/MultiDOFJointTrajectory"
    assert traj.joint_names == [f"agent_{i}" for i in range(n)]
    assert len(traj.points) == expected_t.size
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in traj.points])
    np.testing.assert_allclose(t, expected_t, atol=1e-9)
    pos = np.array([[[tf.translation.x, tf.translation.y] for tf in p.transforms]
                    for p in traj.points])
    np.testing.assert_allclose(pos, original.at(expected_t), atol=1e-12)
    vel = np.array([[[tw.linear.x, tw.linear.y] for tw in p.velocities] for p in traj.points])
    inner = np.isin(expected_t, _inside(original, expected_t, 1e-4))
    h = 1e-6
    tk = expected_t[inner]
    fd = (original.at(tk + h) - original.at(tk - h)) / (2 * h)
    np.testing.assert_allclose(vel[inner], fd, atol=1e-6)
    smooth = original.dynamics == "acceleration"
    assert all(len(p.accelerations) == (n if smooth else 0) for p in traj.points)


def test_ros2_bag_refuses_an_existing_folder(tmp_path):
    pytest.importorskip("rosbags", reason="the ros extra (rosbags) is not installed")
    p = formqp.closed_form(EXAMPLE_START, EXAMPLE_GOAL, steps=4)
    with pytest.raises(FormqpError, match="exists"):
        export(p, tmp_path, format="ros2")
    with pytest.raises(FormqpError, match="format"):
        export(p, tmp_path, format="bag")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "formqp.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_export_command_writes_one_csv_per_agent(tmp_path):
    folder, original = _run_folder(tmp_path, "door_pipe.toml")
    res = _cli("export", str(folder / "plan.json"), "--rate", "50", "--format", "csv",
               "--out", str(tmp_path / "csv"))
    assert res.returncode == 0, res.stderr
    names = sorted(p.name for p in (tmp_path / "csv").iterdir())
    assert names == ["agent_0.csv", "agent_1.csv"]
    assert all(str(tmp_path / "csv" / n) in res.stdout for n in names)
    _, data = _read_csv(tmp_path / "csv" / "agent_1.csv")
    assert data[-1, 0] == original.duration and data.shape[0] == int(original.duration * 50) + 1
    np.testing.assert_allclose(data[-1, 1:3], original.formation.goal[1], atol=1e-9)
    again = _cli("export", str(folder), "--format", "ros2", "--out", str(tmp_path / "csv"))
    assert again.returncode == 1 and "exists" in again.stderr and "Traceback" not in again.stderr
    missing = _cli("export", str(tmp_path / "nope.json"), "--out", str(tmp_path / "x"))
    assert missing.returncode == 2 and "no such file" in missing.stderr
    bad = _cli("export", str(folder), "--rate", "0", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "--rate" in bad.stderr
