"""Map accuracy against the truth, as docs/design.md defines it ("Evaluation").

Position error of a vertex: Euclidean distance between its estimated and true position
in scene pixels. Heading error: absolute wrapped heading difference in rad. Per robot:
mean and standard deviation over every vertex its final map holds (its own and its
peers'); the run's figure is the mean over robots.

A false inter-robot edge: an accepted edge between two robots' vertices whose measured
translation is off the truth's by more than ``FALSE_EDGE_FOOTPRINT_SHARE`` of the
reference frame's footprint (``false_inter_robot_edges``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass

import numpy as np

from uwmap.common.frames import wrap_angle
from uwmap.common.g2o import G2oEdge
from uwmap.robot_agent.pose import camera_angle_from_heading

# (owner robot, vertex index) -> (x_px, y_px, heading_rad)
VertexKey = tuple[int, int]
Poses = Mapping[VertexKey, tuple[float, float, float]]

# A correct registration is off by well under a pixel of its frame (0.2 px at most on the
# paper mission); a false one (aliased texture, the wrong patch) by a good part of the
# frame. 5% of the footprint (6.4 px for 128 px frames at altitude 1) lies between them
# and scales with the size of a frame pixel on the floor.
FALSE_EDGE_FOOTPRINT_SHARE = 0.05
FALSE_EDGES_LISTED = 50  # the worst ones named in metrics.json, for a look at them


@dataclass(frozen=True)
class MapErrors:
    """Errors of one robot's final map."""

    vertices: int
    missing_truth: int
    # None when the map holds no vertex with a truth (metrics.json then says null)
    position_mean_px: float | None
    position_std_px: float | None
    heading_mean_rad: float | None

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
        return MapErrors(0, len(estimate), None, None, None)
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


def edge_translation_error_px(
    measurement: tuple[float, float, float],
    truth_from: tuple[float, float, float],
    truth_to: tuple[float, float, float],
) -> float:
    """How far an edge's measured translation is from the truth's, in scene pixels. The
    edge is ``pose_from^-1 * pose_to`` with theta the camera angle, so the true translation
    is the truth's offset turned into the from-frame: R(-theta_from) (p_to - p_from); the
    truth's heading is the direction of travel, turned into the camera angle here."""
    theta = camera_angle_from_heading(float(truth_from[2]))
    dx, dy = truth_to[0] - truth_from[0], truth_to[1] - truth_from[1]
    c, s = np.cos(theta), np.sin(theta)
    true_x, true_y = c * dx + s * dy, -s * dx + c * dy
    return float(np.hypot(measurement[0] - true_x, measurement[1] - true_y))


def false_inter_robot_edges(
    graphs: Iterable[Iterable[G2oEdge]],
    truth: Poses,
    footprint_px: Mapping[int, float],
    share: float = FALSE_EDGE_FOOTPRINT_SHARE,
) -> dict:
    """The distinct inter-robot edges of every robot's final graph (by (from, to) vertex,
    as the graph keys them), judged against the truth: false when the measured translation
    is off by more than ``share`` of the footprint of the from-vertex's robot
    (``footprint_px``, robot -> px). An edge held by several robots is false if any of its
    copies is; one whose vertices have no truth is counted in ``unjudged``."""
    errors: dict[tuple[VertexKey, VertexKey], float] = {}
    unjudged: set[tuple[VertexKey, VertexKey]] = set()
    for graph in graphs:
        for edge in graph:
            if not edge.inter_robot:
                continue
            a = (edge.from_ref.robot, edge.from_ref.vertex)
            b = (edge.to_ref.robot, edge.to_ref.vertex)
            if a not in truth or b not in truth:
                unjudged.add((a, b))
                continue
            error = edge_translation_error_px(edge.measurement, truth[a], truth[b])
            errors[(a, b)] = max(error, errors.get((a, b), 0.0))
    thresholds = {robot: share * px for robot, px in footprint_px.items()}
    false = sorted(
        ((error, key) for key, error in errors.items() if error > thresholds[key[0][0]]),
        reverse=True,
    )
    values = np.array(list(errors.values()))
    return {
        "count": len(false),
        "total": len(errors),
        "unjudged": len(unjudged),
        "threshold": f"translation off the truth by more than {share:g} x the footprint",
        "threshold_px": {str(r): px for r, px in sorted(thresholds.items())},
        "error_px_median": float(np.median(values)) if values.size else None,
        "error_px_max": float(values.max()) if values.size else None,
        "worst": [
            {"from": list(a), "to": list(b), "error_px": error}
            for error, (a, b) in false[:FALSE_EDGES_LISTED]
        ],
    }


def team_errors_over_time(
    histories: Mapping[int, Mapping[str, np.ndarray]], truth: Poses, step_s: float
) -> dict:
    """The team's mean position error as the mission went, from each agent's snapshots
    (``robot_agent.outputs.EstimateHistory``'s arrays): at each snapshot step, each robot's
    mean error over the vertices it then held (with a truth), averaged over the robots
    that held any. Empty lists without snapshots."""
    per_step: dict[int, list[float]] = {}
    for arrays in histories.values():
        steps = np.asarray(arrays["step"])
        owners, vertices = np.asarray(arrays["owner"]), np.asarray(arrays["vertex"])
        xy = np.column_stack([arrays["x_px"], arrays["y_px"]]).astype(float)
        known = np.array(
            [(int(o), int(v)) in truth for o, v in zip(owners, vertices, strict=True)], dtype=bool
        )
        if not known.any():
            continue
        ref = np.array(
            [
                truth[(int(o), int(v))][:2]
                for o, v in zip(owners[known], vertices[known], strict=True)
            ]
        )
        error = np.hypot(*(xy[known] - ref).T)
        for step in np.unique(steps[known]):
            per_step.setdefault(int(step), []).append(float(error[steps[known] == step].mean()))
    steps = sorted(per_step)
    return {
        "steps": steps,
        "mission_s": [step * step_s for step in steps],
        "position_error_mean_px": [float(np.mean(per_step[step])) for step in steps],
        "robots": [len(per_step[step]) for step in steps],
    }
