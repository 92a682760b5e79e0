"""TUM trajectory files (``timestamp x y z qx qy qz qw``), as evo reads them.

Positions are scene pixels with z = 0; the heading is the rotation about z, written as
the quaternion (0, 0, sin(h/2), cos(h/2)) in x, y, z, w order. The timestamp is the
mission time of the frame in seconds, which names the vertex within one robot's path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from uwmap.common.errors import UwmapError
from uwmap.common.run_layout import vertex_at_time


def write_tum(path: Path, rows: Iterable[tuple[float, float, float, float]]) -> None:
    """Write (timestamp_s, x_px, y_px, heading_rad) rows, sorted by time."""
    lines = []
    for time_s, x_px, y_px, heading_rad in sorted(rows):
        half = heading_rad / 2.0
        lines.append(
            f"{time_s:.6f} {x_px:.6f} {y_px:.6f} 0.0 0.0 0.0 {math.sin(half):.9f} "
            f"{math.cos(half):.9f}\n"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(lines), encoding="utf-8")


def read_tum(path: Path) -> np.ndarray:
    """Rows of (timestamp_s, x_px, y_px, heading_rad) from a TUM file (comments skipped)."""
    try:
        table = np.loadtxt(path, comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise UwmapError(f"{path}: not a readable TUM trajectory: {exc}") from None
    if table.size == 0:
        return np.zeros((0, 4))
    if table.shape[1] != 8:
        raise UwmapError(f"{path}: TUM rows need 8 columns, found {table.shape[1]}")
    qx, qy, qz, qw = table[:, 4], table[:, 5], table[:, 6], table[:, 7]
    # yaw of a general quaternion: exact for rotations about z only
    heading = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    return np.column_stack([table[:, 0], table[:, 1], table[:, 2], heading])


def read_vertex_poses(
    files: Mapping[int, Path], start_steps: Mapping[int, int], step_s: float
) -> tuple[dict[tuple[int, int], tuple[float, float, float]], dict[tuple[int, int], float]]:
    """Each owner's TUM file read as vertex poses keyed (owner, vertex) (the timestamp names
    the vertex, ``run_layout.vertex_at_time``), and the mission time of each."""
    poses: dict[tuple[int, int], tuple[float, float, float]] = {}
    times: dict[tuple[int, int], float] = {}
    for owner, path in files.items():
        for time_s, x_px, y_px, heading_rad in read_tum(path):
            key = (owner, vertex_at_time(start_steps[owner], time_s, step_s))
            poses[key] = (x_px, y_px, heading_rad)
            times[key] = time_s
    return poses, times
