"""Files a robot can load: per-agent references resampled at a control rate.

A run's folder (``formqp plan`` or ``formqp batch``) holds ``plan.json`` and
``trajectory.csv``; :func:`load_plan` gives the :class:`~formqp.Plan` back from
them, exactly (the node values are written in full precision). :func:`export`
resamples a plan at a fixed rate with the plan's own parameterisation
(:meth:`~formqp.Plan.at`, :meth:`~formqp.Plan.velocity_at`,
:meth:`~formqp.Plan.acceleration_at`): agents move on arcs between nodes, so the
velocities are the exact derivatives of the paths, not finite differences.

Formats:

``"csv"``
    One file per agent, ``agent_<i>.csv``: ``time, x, y, vx, vy`` (and ``ax, ay``
    for smooth plans, ``dynamics = "acceleration"``), ``heading_rad`` and
    ``heading_rate_rad_s`` (and ``heading_acceleration_rad_s2``); a 3-D formation
    adds ``z, vz`` (``az``) and names its heading ``yaw``.
``"ros2"``
    A ROS 2 bag (rosbag2, SQLite storage) written with ``rosbags``: one
    ``nav_msgs/msg/Path`` per agent on ``/formqp/agent_<i>/path`` whose poses are
    stamped at the rate, and one ``trajectory_msgs/msg/MultiDOFJointTrajectory`` of
    all agents (joints ``agent_<i>``) on ``/formqp/trajectory`` with positions,
    velocities (and accelerations for smooth plans) at each sample; a twist's
    angular z is the turn rate (its acceleration). Both messages are recorded at
    ``start_stamp``.

The samples are at ``t = k / rate`` from 0; when the duration is not a multiple of
the period the last sample is at the duration itself, so the references end at the
goal. Orientations are the formation's turn since the start (the plan's heading, a
rotation about the vertical): an agent whose yaw is ψ at the start has yaw
ψ + heading at every sample.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.spatial import any_formation
from ..recovery.plan import Plan
from ..solvers.base import Solution, Status
from .outputs import atomic_write

__all__ = ["FORMATS", "Samples", "export", "load_plan", "sample", "write_csv", "write_ros2_bag"]

#: What :func:`export` writes.
FORMATS = ("csv", "ros2")

#: Names of the ROS 2 topics (``{agent}``: the agent's name, :func:`agent_names`).
PATH_TOPIC = "/formqp/{agent}/path"
TRAJECTORY_TOPIC = "/formqp/trajectory"


# ---------------------------------------------------------------------------
# Loading a run back


def load_plan(path: str | Path) -> Plan:
    """The :class:`~formqp.Plan` a run wrote: ``plan.json`` and the
    ``trajectory.csv`` beside it.

    Parameters
    ----------
    path : str or Path
        The run's ``plan.json``, or its folder.

    Returns
    -------
    Plan
        The nodes, the formation (start, goal, weights), the body and, for smooth
        plans, the node rates as the run computed them, so ``at``, ``velocity_at``
        and ``cost`` give the run's numbers. The solver's vector is not kept
        (``solution.x`` is None); the constraints are known by label only, in
        ``plan.json``, so ``violations`` is empty.

    Raises
    ------
    FormqpError
        No such file, a run that produced no plan, or a file that is not a run's.
    """
    p = Path(path)
    meta_path = p / "plan.json" if p.is_dir() else p
    try:
        meta = json.loads(meta_path.read_text("utf-8"))
    except OSError as exc:
        raise FormqpError(f"{meta_path}: cannot read the file ({exc.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormqpError(f"{meta_path}: not a plan.json ({exc})") from None
    if not isinstance(meta, dict) or "scenario" not in meta or "plan" not in meta:
        raise FormqpError(f"{meta_path}: not a plan.json written by formqp (no scenario and "
                          f"plan entries)")
    info, scen = meta["plan"], meta["scenario"]
    if info is None:
        status = (meta.get("result") or {}).get("status", "unknown")
        raise FormqpError(f"{meta_path}: the run has no plan to load (status {status})")
    table = meta_path.with_name("trajectory.csv")
    times, centroid, heading = _read_nodes(table, int(scen["agents"]))
    formation = any_formation(np.array(scen["start"], dtype=float),
                              np.array(scen["goal"], dtype=float),
                              None if scen.get("weights") is None else scen["weights"])
    rates: dict[str, Any] = {}
    if info.get("dynamics") == "acceleration":
        node_rates = info.get("node_rates")
        if node_rates is None:
            raise FormqpError(f"{meta_path}: a smooth plan written without its node rates "
                              f"(an older formqp); plan the scenario again")
        rates = {"centroid_rate": np.array(node_rates["centroid"], dtype=float),
                 "heading_rate": np.array(node_rates["heading"], dtype=float)}
    body = scen.get("body")
    solution = Solution(
        solver=str(info["solver"]), status=Status(info["status"]),
        native_status=f"loaded from {meta_path.name}", x=None, objective=float(info["cost"]),
        iterations=int(info["iterations"]), setup_time=float(info["setup_time"]),
        solve_time=float(info["solve_time"]), approximation=info.get("approximation"),
        settings=dict(info.get("settings") or {}))
    return Plan(formation=formation, times=times, centroid=centroid, heading=heading,
                body=None if body is None else np.array(body, dtype=float),
                solution=solution, mode=info.get("mode"), **rates)


def _read_nodes(table: Path, agents: int) -> tuple[NDArray, NDArray, NDArray]:
    """Times, centroids and headings of the nodes, from agent 0's rows of
    ``trajectory.csv`` (every row of a node repeats them)."""
    try:
        handle = table.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise FormqpError(f"{table}: cannot read the file ({exc.strerror}); load_plan needs "
                          f"the trajectory.csv beside plan.json") from None
    with handle:
        reader = csv.reader(handle)
        header = next(reader, [])
        spatial = "centroid_z" in header
        names = ["time", "centroid_x", "centroid_y", *(["centroid_z"] if spatial else []),
                 "heading_rad"]
        missing = [n for n in ["agent", *names] if n not in header]
        if missing:
            raise FormqpError(f"{table}: not a formqp trajectory.csv (no {', '.join(missing)} "
                              f"column)")
        agent = header.index("agent")
        cols = [header.index(n) for n in names]
        try:
            rows = [[float(row[c]) for c in cols] for row in reader if row[agent] == "0"]
        except (ValueError, IndexError) as exc:
            raise FormqpError(f"{table}: a row that is not numbers ({exc})") from None
    if len(rows) < 2:
        raise FormqpError(f"{table}: fewer than two nodes of agent 0 ({agents} agents)")
    data = np.array(rows)
    return data[:, 0].copy(), data[:, 1:-1].copy(), data[:, -1].copy()


# ---------------------------------------------------------------------------
# Resampling


@dataclass(frozen=True)
class Samples:
    """A plan resampled at a rate; arrays over the sample times.

    Attributes
    ----------
    times : ndarray, shape (T,)
    positions, velocities : ndarray, shape (T, N, D)
        D = 2, or 3 for a 3-D formation.
    accelerations : ndarray, shape (T, N, D), or None
        For smooth plans (None for velocity plans, whose velocities jump at nodes).
    heading, turn_rate : ndarray, shape (T,)
        The formation's turn since the start (radians) and its rate (rad/s).
    turn_acceleration : ndarray, shape (T,), or None
        The turn's acceleration (rad/s²) of a smooth plan.
    """

    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64] | None
    heading: NDArray[np.float64]
    turn_rate: NDArray[np.float64]
    turn_acceleration: NDArray[np.float64] | None = None


def sample_times(duration: float, rate: float) -> NDArray[np.float64]:
    """``k / rate`` for ``k / rate <= duration``, and the duration itself last when it
    is not on that grid (a relative 1e-9 of the period counts as on it)."""
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not (
            math.isfinite(rate) and rate > 0):
        raise FormqpError(f"rate: expected a positive number of samples per second, got "
                          f"{rate!r}")
    count = math.floor(duration * rate + 1e-9)
    times = np.arange(count + 1) / rate
    times[-1] = min(times[-1], duration)
    if duration - times[-1] > 1e-9 / rate:
        times = np.append(times, duration)
    return times


def sample(plan: Plan, rate: float) -> Samples:
    """Resample ``plan`` at ``rate`` samples per second (see :func:`sample_times`)."""
    t = sample_times(plan.duration, rate)
    _, heading = plan.pose(t)
    _, turn = plan.rates(t)
    smooth = plan.dynamics == "acceleration"
    return Samples(times=t, positions=plan.at(t), velocities=plan.velocity_at(t),
                   accelerations=plan.acceleration_at(t) if smooth else None,
                   heading=np.asarray(heading, dtype=float),
                   turn_rate=np.asarray(turn, dtype=float),
                   turn_acceleration=plan.second_rates(t)[1] if smooth else None)


# ---------------------------------------------------------------------------
# Writing


def export(plan: Plan, out: str | Path, *, format: str = "csv", rate: float = 50.0,
           frame_id: str = "map", start_stamp: int = 0) -> list[Path]:
    """Write ``plan`` resampled at ``rate`` for a robot to load.

    Parameters
    ----------
    plan : Plan
        A plan (from :func:`formqp.plan`, or a run's folder through :func:`load_plan`).
    out : str or Path
        ``"csv"``: a folder, created if needed, that receives ``agent_<i>.csv``.
        ``"ros2"``: the bag's folder, which must not exist yet.
    format : {"csv", "ros2"}
    rate : float
        Samples per second.
    frame_id : str
        ``"ros2"``: the frame of the poses.
    start_stamp : int
        ``"ros2"``: the stamp of t = 0, in nanoseconds since the epoch.

    Returns
    -------
    list of Path
        The files written (for ``"ros2"``, the bag's folder).

    Raises
    ------
    FormqpError
        An unknown format, a bad rate, an existing bag folder, a folder that cannot
        be written.
    """
    if format not in FORMATS:
        raise FormqpError(f"format: expected one of {', '.join(FORMATS)}, got {format!r}")
    samples = sample(plan, rate)
    if format == "csv":
        return write_csv(samples, out)
    return [write_ros2_bag(samples, out, frame_id=frame_id, start_stamp=start_stamp)]


def agent_names(n: int) -> list[str]:
    """``agent_<i>`` for i < n, numbers padded to one width (they sort in order): the
    CSV files' stems, the bag's joint names and topics."""
    width = len(str(n - 1))
    return [f"agent_{i:0{width}d}" for i in range(n)]


def csv_columns(dim: int, smooth: bool) -> tuple[str, ...]:
    """The columns of an agent's CSV file."""
    axes = "xyz"[:dim]
    angle = "heading" if dim == 2 else "yaw"
    return ("time", *axes, *(f"v{a}" for a in axes), *((f"a{a}" for a in axes) if smooth
                                                         else ()),
            f"{angle}_rad", f"{angle}_rate_rad_s",
            *((f"{angle}_acceleration_rad_s2",) if smooth else ()))


def write_csv(samples: Samples, out: str | Path) -> list[Path]:
    """One ``agent_<i>.csv`` per agent in the folder ``out`` (floats in full
    precision), each replaced atomically; returns the paths."""
    folder = Path(out)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FormqpError(f"out: cannot create {folder}: {exc.strerror or exc}") from None
    n, dim = samples.positions.shape[1:]
    columns = csv_columns(dim, samples.accelerations is not None)
    names = agent_names(n)
    written = []
    for i in range(n):
        parts = [samples.times[:, None], samples.positions[:, i], samples.velocities[:, i]]
        if samples.accelerations is not None:
            parts.append(samples.accelerations[:, i])
        parts += [samples.heading[:, None], samples.turn_rate[:, None]]
        if samples.turn_acceleration is not None:
            parts.append(samples.turn_acceleration[:, None])
        table = np.hstack(parts)
        text = io.StringIO()
        text.write(",".join(columns) + "\n")
        text.writelines(",".join(map(repr, row)) + "\n" for row in table.tolist())
        path = folder / f"{names[i]}.csv"
        try:
            atomic_write(path, text.getvalue().encode())
        except OSError as exc:
            raise FormqpError(f"out: cannot write {path}: {exc.strerror or exc}") from None
        written.append(path)
    return written


def _quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about the vertical."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def write_ros2_bag(samples: Samples, out: str | Path, *, frame_id: str = "map",
                   start_stamp: int = 0) -> Path:
    """A rosbag2 folder ``out`` with a ``nav_msgs/msg/Path`` per agent and one
    ``trajectory_msgs/msg/MultiDOFJointTrajectory`` (see the module docstring).
    Needs ``rosbags`` (``pip install "formqp[ros]"``); returns the bag's folder."""
    try:
        from rosbags.rosbag2 import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise FormqpError("format ros2: needs the rosbags package: pip install "
                          "\"formqp[ros]\"") from None
    folder = Path(out)
    if folder.exists():
        raise FormqpError(f"out: {folder} exists; a bag is written into a new folder (remove "
                          f"it or choose another)")
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = _RosTypes(store.types)
    msgs = _messages(samples, types, frame_id, int(start_stamp))
    try:
        with Writer(folder, version=8) as writer:
            for topic, msgtype, message in msgs:
                conn = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(conn, int(start_stamp), store.serialize_cdr(message, msgtype))
    except OSError as exc:
        raise FormqpError(f"out: cannot write the bag {folder}: {exc.strerror or exc}") from None
    return folder


class _RosTypes:
    """The message classes of a typestore, by short name."""

    def __init__(self, types: Mapping[str, Any]) -> None:
        self.Time = types["builtin_interfaces/msg/Time"]
        self.Duration = types["builtin_interfaces/msg/Duration"]
        self.Header = types["std_msgs/msg/Header"]
        self.Point = types["geometry_msgs/msg/Point"]
        self.Vector3 = types["geometry_msgs/msg/Vector3"]
        self.Quaternion = types["geometry_msgs/msg/Quaternion"]
        self.Pose = types["geometry_msgs/msg/Pose"]
        self.PoseStamped = types["geometry_msgs/msg/PoseStamped"]
        self.Transform = types["geometry_msgs/msg/Transform"]
        self.Twist = types["geometry_msgs/msg/Twist"]
        self.Path = types["nav_msgs/msg/Path"]
        self.Point_ = types["trajectory_msgs/msg/MultiDOFJointTrajectoryPoint"]
        self.Trajectory = types["trajectory_msgs/msg/MultiDOFJointTrajectory"]


def _split_ns(ns: int) -> tuple[int, int]:
    return ns // 1_000_000_000, ns % 1_000_000_000


def _messages(samples: Samples, ros: _RosTypes, frame_id: str,
              start_stamp: int) -> list[tuple[str, str, Any]]:
    """(topic, message type, message) of every message of the bag."""
    n = samples.positions.shape[1]
    names = agent_names(n)
    offsets = [round(t * 1e9) for t in samples.times.tolist()]
    stamps = [ros.Time(*_split_ns(start_stamp + o)) for o in offsets]

    def xyz(row: NDArray) -> tuple[float, float, float]:
        return float(row[0]), float(row[1]), float(row[2]) if row.size > 2 else 0.0

    quats = [ros.Quaternion(*_quaternion(h)) for h in samples.heading.tolist()]
    out: list[tuple[str, str, Any]] = []
    for i in range(n):
        poses = [ros.PoseStamped(header=ros.Header(stamp=stamps[k], frame_id=frame_id),
                                 pose=ros.Pose(position=ros.Point(*xyz(samples.positions[k, i])),
                                               orientation=quats[k]))
                 for k in range(len(offsets))]
        path = ros.Path(header=ros.Header(stamp=stamps[0], frame_id=frame_id), poses=poses)
        out.append((PATH_TOPIC.format(agent=names[i]), "nav_msgs/msg/Path", path))
    points = []
    for k, offset in enumerate(offsets):
        turn = float(samples.turn_rate[k])
        transforms = [ros.Transform(translation=ros.Vector3(*xyz(samples.positions[k, i])),
                                    rotation=quats[k]) for i in range(n)]
        velocities = [ros.Twist(linear=ros.Vector3(*xyz(samples.velocities[k, i])),
                                angular=ros.Vector3(0.0, 0.0, turn)) for i in range(n)]
        accelerations = []
        if samples.accelerations is not None and samples.turn_acceleration is not None:
            spin = float(samples.turn_acceleration[k])
            accelerations = [ros.Twist(linear=ros.Vector3(*xyz(samples.accelerations[k, i])),
                                       angular=ros.Vector3(0.0, 0.0, spin)) for i in range(n)]
        points.append(ros.Point_(transforms=transforms, velocities=velocities,
                                 accelerations=accelerations,
                                 time_from_start=ros.Duration(*_split_ns(offset))))
    trajectory = ros.Trajectory(header=ros.Header(stamp=stamps[0], frame_id=frame_id),
                                joint_names=names,
                                points=points)
    out.append((TRAJECTORY_TOPIC, "trajectory_msgs/msg/MultiDOFJointTrajectory", trajectory))
    return out
