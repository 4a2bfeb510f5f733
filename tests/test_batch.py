"""Batch runs: the shipped library, reruns, a Dask cluster, bad files, dying workers, Ctrl-C."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formqp.io import batch
from formqp.io.batch import RunOptions, run_batch

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
# Columns that depend on the machine's speed, not on the result.
TIMING = {"solve_time", "setup_time", "wall_time", "run"}


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "formqp.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=150)


def summary(folder: Path) -> list[dict[str, str]]:
    with (folder / "summary.csv").open() as f:
        return list(csv.DictReader(f))


NUMERIC = {"cost", "expected_cost", "closed_form_cost", "distance_error", "goal_error"}


def comparable(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def assert_same_rows(got: list[dict[str, str]], want: list[dict[str, str]]) -> None:
    """Equal rows: text exactly, numbers to the solvers' relative accuracy (1e-6).

    Another process may sum in another order (dask workers also run single-threaded
    BLAS), and an iterative non-convex solve can then stop at a slightly different
    point; what a run reports must not change beyond that.
    """
    assert [r["name"] for r in got] == [r["name"] for r in want]
    for a, b in zip(comparable(got), comparable(want), strict=True):
        assert {k: v for k, v in a.items() if k not in NUMERIC} == {
            k: v for k, v in b.items() if k not in NUMERIC}
        for k in NUMERIC:
            assert (a[k] == "") == (b[k] == ""), (a["name"], k)
            if a[k]:
                assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-6, abs=1e-12), (
                    a["name"], k)


@pytest.fixture(scope="module")
def library_run(tmp_path_factory):
    """``formqp batch scenarios/`` with local workers, as a user runs it."""
    out = tmp_path_factory.mktemp("library")
    res = run("batch", "scenarios", "--out", str(out), "--workers", "2")
    return res, out


def test_whole_library_passes(library_run):
    res, out = library_run
    assert res.returncode == 0, res.stdout + res.stderr
    rows = summary(out)
    assert len(rows) == len(list(SCENARIOS.glob("*.toml")))
    for row in rows:
        assert row["ok"] == "true", row
        assert row["check"] == "pass", row  # every shipped scenario has an [expect]
        folder = out / row["name"]
        meta = json.loads((folder / "plan.json").read_text())
        assert all((folder / f).is_file() for f in meta["files"])
        if row["status"] == "optimal" and meta["scenario"].get("transform", "rigid") != "rigid":
            # A shape that scales has no distance error; its pairs keep the lower bound.
            lo = meta["scenario"]["scale"][0]
            assert meta["plan"]["min_distance_ratio"] >= lo - 1e-7
            assert "trajectory.csv" in meta["files"]
        elif row["status"] == "optimal":
            assert float(row["distance_error"]) < 1e-9
            assert {"trajectory.csv", "plan.png"} <= set(meta["files"])
    md = (out / "summary.md").read_text()
    assert f"{len(rows)} scenarios: {len(rows)} ok, 0 failed" in md
    assert "| infeasible_speed_limit | infeasible |" in md


@pytest.mark.subprocess
@pytest.mark.dask
def test_same_summary_on_a_dask_cluster(library_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, local = library_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        res = run("batch", "scenarios", "--out", str(tmp_path), "--no-plot",
                  "--scheduler", cluster.scheduler_address)
    assert res.returncode == 0, res.stdout + res.stderr
    assert_same_rows(summary(tmp_path), summary(local))
    assert not list(tmp_path.glob("*/plan.png"))


def small_copies(tmp_path: Path, names: list[str]) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    for name in names:
        shutil.copy(SCENARIOS / f"{name}.toml", src)
    return src


def test_rerun_skips_complete_outputs_unless_forced_or_changed(tmp_path):
    src = small_copies(tmp_path, ["paper_example1_pipe", "unequal_weights"])
    out = tmp_path / "out"
    opts = RunOptions(plot=False)
    first = run_batch([src], out, workers=1, options=opts, progress=False)
    assert [r["run"] for r in first.rows] == ["ran", "ran"] and first.exit_code == 0
    stamp = (out / "unequal_weights" / "trajectory.csv").stat().st_mtime_ns

    again = run_batch([src], out, workers=1, options=opts, progress=False)
    assert [r["run"] for r in again.rows] == ["reused", "reused"]
    assert comparable(again.rows) == comparable(first.rows)  # the very same values
    assert (out / "unequal_weights" / "trajectory.csv").stat().st_mtime_ns == stamp

    # Other options, an edited file, or --force: run again.
    assert [r["run"] for r in run_batch([src], out, workers=1, options=RunOptions(steps=10),
                                        progress=False).rows] == ["ran", "ran"]
    edited = src / "unequal_weights.toml"
    edited.write_text(edited.read_text().replace("duration = 2.0", "duration = 3.0")
                      .replace("cost = 23.311258", "cost = 15.540839"))
    rows = run_batch([src], out, workers=1, options=RunOptions(steps=10), progress=False).rows
    assert [r["run"] for r in rows] == ["reused", "ran"]
    assert [r["run"] for r in run_batch([src], out, workers=1, options=RunOptions(steps=10),
                                        force=True, progress=False).rows] == ["ran", "ran"]
    # A missing output file makes the set incomplete.
    (out / "paper_example1_pipe" / "trajectory.csv").unlink()
    rows = run_batch([src], out, workers=1, options=RunOptions(steps=10), progress=False).rows
    assert [r["run"] for r in rows] == ["ran", "reused"]


MIRRORED = """name = "mirrored"
duration = 1.0
start = [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]]
goal = [[0.0, 0.0], [2.0, 0.0], [0.0, -1.0]]
"""
UNKNOWN_KEY = """name = "unknown_key"
duration = 1.0
speed = 3
start = [[0.0, 0.0], [0.0, 1.0]]
goal = [[1.0, 0.0], [1.0, 1.0]]
"""
INFEASIBLE = """name = "too_slow"
duration = 1.0
start = [[0.0, 0.0], [0.0, 1.0]]
goal = [[5.0, 0.0], [5.0, 1.0]]
[[constraints]]
type = "CentroidSpeed"
max = 1.0
"""


@pytest.mark.subprocess
def test_mixed_folder_saves_good_results_and_reports_each_bad_one(tmp_path):
    src = small_copies(tmp_path, ["paper_example1_pipe", "waypoints"])
    (src / "broken.toml").write_text('name = "broken"\nduration = [1.0\n')
    (src / "unknown_key.toml").write_text(UNKNOWN_KEY)
    (src / "mirrored.toml").write_text(MIRRORED)
    (src / "too_slow.toml").write_text(INFEASIBLE)
    (src / "zz_twin.toml").write_text((SCENARIOS / "waypoints.toml").read_text())
    out = tmp_path / "out"
    res = run("batch", str(src), "--out", str(out), "--workers", "2", "--no-plot")
    assert res.returncode == 1
    assert "Traceback" not in res.stderr
    rows = {Path(r["file"]).stem: r for r in summary(out)}
    assert set(rows) == {"paper_example1_pipe", "waypoints", "broken", "unknown_key",
                         "mirrored", "too_slow", "zz_twin"}
    for good in ("paper_example1_pipe", "waypoints"):
        assert rows[good]["ok"] == "true" and rows[good]["check"] == "pass"
        assert (out / good / "trajectory.csv").is_file()
    expected = {"broken": ("invalid", "invalid TOML"),
                "unknown_key": ("invalid", "speed: unknown key"),
                "mirrored": ("invalid", "mirror image"),
                "too_slow": ("infeasible", "CentroidSpeed")}
    for name, (status, reason) in expected.items():
        assert rows[name]["ok"] == "false" and rows[name]["status"] == status
        assert reason in rows[name]["error"], rows[name]
        assert f"FAILED {name}" in res.stdout
    # A later file (in sorted order) with a name already taken must not overwrite
    # the first one's outputs.
    twin = rows["zz_twin"]
    assert twin["name"] == "waypoints" and twin["status"] == "invalid"
    assert "already the name of" in twin["error"]
    assert (out / "too_slow" / "plan.json").is_file()  # the failure is on record too
    assert "7 scenarios: 2 ok, 5 failed" in res.stdout


REAL_RUN_JOB = batch.run_job


def crash_on_waypoints(scenario, options):
    """Stands in for batch.run_job: the worker process dies on one scenario."""
    if scenario.name == "waypoints":
        os._exit(13)
    return REAL_RUN_JOB(scenario, options)


def test_a_dying_worker_costs_only_its_scenario(tmp_path, monkeypatch):
    names = ["paper_example1_pipe", "paper_example2_three_agents", "waypoints",
             "unequal_weights", "paper_example3_four_agents", "table_speed_zone"]
    src = small_copies(tmp_path, names)
    monkeypatch.setattr(batch, "run_job", crash_on_waypoints)
    report = run_batch([src], tmp_path / "out", workers=2, options=RunOptions(plot=False),
                       progress=False)
    rows = {r["name"]: r for r in report.rows}
    assert rows["waypoints"]["status"] == "worker_died" and "died" in rows["waypoints"]["error"]
    assert all(rows[n]["ok"] for n in names if n != "waypoints")
    assert all((tmp_path / "out" / n / "plan.json").is_file() for n in names if n != "waypoints")
    assert report.exit_code == 1


CRASH_PRELOAD = """
import os
import formqp.io.batch as batch

if not hasattr(batch, "real_run_job"):  # dask may run a preload more than once
    batch.real_run_job = batch.run_job

    def crash_on_waypoints(scenario, options):
        if scenario.name == "waypoints":
            os._exit(13)
        return batch.real_run_job(scenario, options)

    batch.run_job = crash_on_waypoints
"""


@pytest.mark.dask
def test_a_dying_dask_worker_costs_only_its_scenario(tmp_path):
    dask = pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    names = ["paper_example1_pipe", "waypoints", "unequal_weights", "table_speed_zone"]
    src = small_copies(tmp_path, names)
    preload = tmp_path / "crash_preload.py"
    preload.write_text(CRASH_PRELOAD)
    # The scheduler gives up on a task after this many dead workers (default 3).
    # Fetching a result from a worker that just died waits out the connect
    # timeout (30 s by default); loopback needs far less.
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.comm.timeouts.connect": "5s"}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     host="127.0.0.1", dashboard_address=None,
                                     preload=[str(preload)]) as cluster:
        report = run_batch([src], tmp_path / "out", scheduler=cluster.scheduler_address,
                           options=RunOptions(plot=False), progress=False)
        # Closing the cluster while a nanny is still restarting its worker fails
        # inside dask, so let both come back first.
        with distributed.Client(cluster) as client:
            client.wait_for_workers(2, timeout=60)
    rows = {r["name"]: r for r in report.rows}
    assert rows["waypoints"]["status"] == "worker_died"
    assert "alone" in rows["waypoints"]["error"]
    # Scenarios queued on the dying workers are run again, not reported as dead.
    assert all(rows[n]["ok"] for n in names if n != "waypoints"), rows
    assert all((tmp_path / "out" / n / "trajectory.csv").is_file()
               for n in names if n != "waypoints")


def _ctrl_c_default() -> None:
    # A suite started in the background inherits Ctrl-C ignored, and a Python child
    # keeps ignoring it: the batch under test must see Ctrl-C as a terminal sends it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.subprocess
def test_ctrl_c_stops_cleanly_and_keeps_what_finished(tmp_path):
    src = tmp_path / "many"
    src.mkdir()
    text = (SCENARIOS / "table_speed_zone.toml").read_text()
    for i in range(400):
        (src / f"s{i:03d}.toml").write_text(
            text.replace('name = "table_speed_zone"', f'name = "s{i:03d}"'))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "formqp.cli", "batch", str(src), "--out",
                             str(out), "--workers", "2", "--no-plot"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_ctrl_c_default)
    deadline = time.monotonic() + 60
    while len(list(out.glob("*/plan.json"))) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    rows = summary(out)
    assert len(rows) == 400
    done = [r for r in rows if r["ok"] == "true"]
    assert 5 <= len(done) < 400
    assert {r["status"] for r in rows if r["ok"] != "true"} == {"not_run"}
    for r in done:
        meta = json.loads((out / r["name"] / "plan.json").read_text())
        assert (out / r["name"] / "trajectory.csv").is_file() and meta["result"]["ok"]
    assert not list(out.rglob("*.tmp"))
