"""Map accuracy against the truth, as docs/design.md defines it ("Evaluation").

Position error of a vertex: Euclidean distance between its estimated and true position
in scene pixels. Heading error: absolute wrapped heading difference in rad. Per robot:
mean and standard deviation over every vertex its final map holds (its own and its
peers'); the run's figure is the mean over robots.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from uwmap.common.frames import wrap_angle

# (owner robot, vertex index) -> (x_px, y_px, heading_rad)
VertexKey = tuple[int, int]
Poses = Mapping[VertexKey, tuple[float, float, float]]


@dataclass(frozen=True)
class MapErrors:
    """Errors of one robot's final map."""

    vertices: int
    missing_truth: int
    position_mean_px: float
    position_std_px: float
    heading_mean_rad: float

    def as_dict(self) -> dict:
        return asdict(self)


def vertex_errors(estimate: Poses, truth: Poses) -> tuple[list[VertexKey], np.ndarray]:
    """Keys that have a truth, and their (position_px, heading_rad) errors."""
    keys = sorted(key for key in estimate if key in truth)
    if not keys:
        return keys, np.zeros((0, 2))
    est = np.array([estimate[key] for key in keys], dtype=float)
    ref = np.array([truth[key] for key in keys], dtype=float)
    position = np.hypot(est[:, 0] - ref[:, 0], est[:, 1] - ref[:, 1])
    heading = np.abs(wrap_angle(est[:, 2] - ref[:, 2]))
    return keys, np.column_stack([position, heading])


def map_errors(estimate: Poses, truth: Poses) -> MapErrors:
    """Mean and spread of one map's errors over the vertices it holds."""
    keys, errors = vertex_errors(estimate, truth)
    if not keys:
        return MapErrors(0, len(estimate), float("nan"), float("nan"), float("nan"))
    return MapErrors(
        vertices=len(keys),
        missing_truth=len(estimate) - len(keys),
        position_mean_px=float(errors[:, 0].mean()),
        position_std_px=float(errors[:, 0].std()),
        heading_mean_rad=float(errors[:, 1].mean()),
    )


def own_drift_percent(estimate: Poses, truth: Poses, robot: int) -> float | None:
    """Where ``robot``'s own last vertex ends up in its map, off the truth, as a
    percentage of the distance the robot travelled to it (the truth's path length): the
    drift a navigation figure is quoted in. None without two own vertices."""
    keys = sorted(key for key in estimate if key[0] == robot and key in truth)
    if len(keys) < 2:
        return None
    path = np.array([truth[key][:2] for key in keys], dtype=float)
    travelled = float(np.hypot(*np.diff(path, axis=0).T).sum())
    if travelled <= 0:
        return None
    last = keys[-1]
    error = float(np.hypot(*(np.subtract(estimate[last][:2], truth[last][:2]))))
    return 100.0 * error / travelled


def team_errors(maps: Mapping[int, MapErrors]) -> dict:
    """The run's figures: each robot map's mean and std, averaged over robots."""
    scored = [m for m in maps.values() if m.vertices > 0]
    if not scored:
        return {
            "position_error_px": {"mean": None, "std": None},
            "heading_error_rad": {"mean": None},
        }
    return {
        "position_error_px": {
            "mean": float(np.mean([m.position_mean_px for m in scored])),
            "std": float(np.mean([m.position_std_px for m in scored])),
        },
        "heading_error_rad": {"mean": float(np.mean([m.heading_mean_rad for m in scored]))},
    }
