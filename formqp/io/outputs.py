"""A run's output files: ``trajectory.csv`` in its three layouts, the versions
recorded in ``plan.json``, and writing a run's files into its folder atomically."""

from __future__ import annotations

import io
import math
import os
import platform
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from tqdm import tqdm

from ..recovery.affine import DeformablePlan
from ..recovery.plan import Plan
from ..solvers import split_name
from ..versions import package_version

__all__ = [
    "OUTPUT_FILES",
    "TRAJECTORY_COLUMNS",
    "TRAJECTORY_COLUMNS_3D",
    "TRAJECTORY_COLUMNS_DEFORMABLE",
    "TRAJECTORY_WARN_BYTES",
    "atomic_write",
    "deformable_trajectory_csv",
    "finite_json",
    "json_default",
    "replace_outputs",
    "trajectory_csv",
    "trajectory_csv_size",
    "versions",
    "write_files",
    "write_trajectory_csv",
]

#: Columns of ``trajectory.csv``.
TRAJECTORY_COLUMNS = ("node", "time", "agent", "x", "y", "centroid_x", "centroid_y",
                      "heading_rad")


#: Above this estimated size, writing ``trajectory.csv`` warns
#: (:class:`~formqp.LargeOutputWarning`) and ``formqp plan`` shows its progress.
TRAJECTORY_WARN_BYTES = 100 * 2**20


def trajectory_csv_size(p: Plan, samples: int = 64) -> int:
    """About how many bytes :func:`trajectory_csv` writes: the mean length of the rows
    of ``samples`` nodes spread over the plan, formatted as the file formats them,
    times the number of rows."""
    nodes = np.unique(np.linspace(0, p.steps, min(samples, p.steps + 1)).astype(int))
    chars, times = 0, p.times.tolist()
    for k in nodes.tolist():
        pos = p.formation.place(p.centroid[k], p.heading[k])
        tail = len(",".join(repr(float(v)) for v in (*p.centroid[k], p.heading[k])))
        chars += sum(len(f"{k},{times[k]!r},{i},") + len(",".join(map(repr, row.tolist())))
                     + tail + 2 for i, row in enumerate(pos))
    header = len(",".join(TRAJECTORY_COLUMNS_3D)) + 1
    return header + round(chars / nodes.size * (p.steps + 1))


def trajectory_csv(p: Plan, progress: bool = False) -> bytes:
    """One row per node and agent; floats in full precision (``repr``), so reading the
    file back gives the plan's positions exactly. ``heading_rad`` is in radians,
    relative to the start heading (the yaw of a 3-D formation, whose rows also have
    ``z`` and ``centroid_z``, see :data:`TRAJECTORY_COLUMNS_3D`).
    :func:`write_trajectory_csv` streams the same bytes to a file; ``progress`` shows
    a bar on standard error."""
    buffer = io.BytesIO()
    write_trajectory_csv(p, buffer, progress=progress)
    return buffer.getvalue()


def write_trajectory_csv(p: Plan, out: BinaryIO, points: int = 1 << 16,
                         progress: bool = False) -> int:
    """Write :func:`trajectory_csv`'s bytes to the binary file ``out`` block by block of
    nodes (about ``points`` rows at a time, from :meth:`Plan.node_blocks`), so that
    neither the positions nor the text of a large planar plan is ever held whole (a 3-D
    plan's are written at once). Returns the number of bytes written; ``progress``
    shows a bar of the nodes written on standard error."""
    if p.formation.start.shape[1] == 3:
        return out.write(_trajectory_csv_3d(p))
    written = out.write((",".join(TRAJECTORY_COLUMNS) + "\n").encode())
    n = p.formation.n_agents
    times = p.times.tolist()
    tails = [f",{cx!r},{cy!r},{h!r}" for (cx, cy), h in zip(p.centroid.tolist(),
                                                            p.heading.tolist(), strict=True)]
    bar = tqdm(total=p.steps + 1, unit="node", desc="trajectory.csv", file=sys.stderr,
               disable=not progress, leave=False, unit_scale=True)
    for nodes, x, y in p.node_blocks(points):
        bar.update(nodes.stop - nodes.start)
        # Formatting each float once and joining strings is several times faster than
        # csv.writer here, which matters for batches of many small plans.
        xs = list(map(repr, x.ravel().tolist()))
        ys = list(map(repr, y.ravel().tolist()))
        lines: list[str] = []
        for row, k in enumerate(range(nodes.start, nodes.stop)):
            head, tail = f"{k},{times[k]!r},", tails[k]
            base = row * n
            lines.extend(f"{head}{i},{xs[base + i]},{ys[base + i]}{tail}" for i in range(n))
        lines.append("")
        written += out.write("\n".join(lines).encode())
    bar.close()
    return written


#: Columns of ``trajectory.csv`` for a formation that scales and shears: the rigid
#: columns, then the linear map ``A = [[a11, a12], [a21, a22]]`` at the node
#: (``heading_rad`` is its heading, the angle of its similarity part).
TRAJECTORY_COLUMNS_DEFORMABLE = (*TRAJECTORY_COLUMNS, "a11", "a12", "a21", "a22")


def deformable_trajectory_csv(p: DeformablePlan) -> bytes:
    """``trajectory.csv`` of a :class:`~formqp.recovery.affine.DeformablePlan`: one row
    per node and agent, floats in full precision (``repr``); agents move on straight
    segments between nodes."""
    n = p.formation.n_agents
    lines = [",".join(TRAJECTORY_COLUMNS_DEFORMABLE)]
    for k, t in enumerate(p.times.tolist()):
        tail = ",".join(map(repr, [*p.centroid[k].tolist(), float(p.heading[k]),
                                   *p.maps[k].ravel().tolist()]))
        lines.extend(f"{k},{t!r},{i},{x!r},{y!r},{tail}"
                     for i, (x, y) in zip(range(n), p.positions[k].tolist(), strict=True))
    lines.append("")
    return "\n".join(lines).encode()


#: Columns of ``trajectory.csv`` for a 3-D formation.
TRAJECTORY_COLUMNS_3D = ("node", "time", "agent", "x", "y", "z", "centroid_x", "centroid_y",
                         "centroid_z", "heading_rad")


def _trajectory_csv_3d(p: Plan) -> bytes:
    k1, n = p.positions.shape[:2]
    pos = [list(map(repr, p.positions[..., a].ravel().tolist())) for a in range(3)]
    heads = [f"{k},{t!r}," for k, t in enumerate(p.times.tolist())]
    tails = [f",{c[0]!r},{c[1]!r},{c[2]!r},{h!r}"
             for c, h in zip(p.centroid.tolist(), p.heading.tolist(), strict=True)]
    lines = [",".join(TRAJECTORY_COLUMNS_3D)]
    lines.extend(f"{heads[k]}{i},{pos[0][k * n + i]},{pos[1][k * n + i]},{pos[2][k * n + i]}"
                 f"{tails[k]}" for k in range(k1) for i in range(n))
    lines.append("")
    return "\n".join(lines).encode()


#: Every file a run may write into its folder.
OUTPUT_FILES = ("trajectory.csv", "plan.png", "plan.gif", "plan.html", "plan.json")


def replace_outputs(directory: str | Path, files: Mapping[str, bytes]) -> None:
    """Replace a run's outputs in ``directory`` by ``files``: the old ``plan.json`` goes
    first (it must not vouch for files being replaced), then any output of an earlier
    run that this one does not write (a stale trajectory beside a failed run's
    plan.json), then the new files, ``plan.json`` last."""
    d = Path(directory)
    (d / "plan.json").unlink(missing_ok=True)
    for name in OUTPUT_FILES:
        if name not in files:
            (d / name).unlink(missing_ok=True)
    write_files(d, files)


def write_files(directory: str | Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` into ``directory`` atomically, in the given order.

    Each file goes to a temporary name in the same folder and is then renamed
    over the target, so an interrupt never leaves a half-written file.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for name, content in files.items():
        atomic_write(d / name, content)


def atomic_write(path: Path, content: bytes) -> None:
    """Replace ``path`` by ``content`` in one rename (temporary file in the same folder)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(content)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def versions(solver: str) -> dict[str, str | None]:
    """Versions of Python, formqp and the numerical packages a run depends on."""
    names = ["formqp", "numpy", "scipy", split_name(solver)[0]]
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in dict.fromkeys(names):
        out[name] = package_version(name)
    return out


def finite_json(values: dict[str, Any]) -> dict[str, Any]:
    """JSON has no inf or nan: write them as strings."""
    def fix(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        return v
    return {k: fix(v) for k, v in values.items()}


def json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")
