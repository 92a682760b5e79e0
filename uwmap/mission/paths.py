"""Robot paths: pattern generators, resampling at the robot's speed, heading, truth poses.

Conventions (the world frame is the scene image's pixel grid, see ``uwmap/common/frames.py``):
``x`` right, ``y`` down, origin at the centre of the top-left pixel. ``heading_rad`` is the
direction of travel, ``atan2(dy, dx)`` in these axes: 0 points along +x and positive angles
turn towards +y, i.e. clockwise as the image is seen on screen. ``PathConfig.rotation_rad``
turns a generated pattern about its centre with the same sign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uwmap.common.errors import MissionError
from uwmap.mission.model import Mission, PathConfig, RobotConfig
from uwmap.mission.patterns import pattern_polyline, round_corners

TURN_RADIUS_PX = 64.0  # robots turn on arcs, not on the spot: half a nominal footprint


@dataclass(frozen=True)
class Pose:
    """A frame centre in world pixels, its heading and its footprint scale."""

    x_px: float
    y_px: float
    heading_rad: float
    scale: float


@dataclass(frozen=True, eq=False)
class RobotPath:
    """One robot's frames: vertex ``i`` is taken at step ``start_step + i``."""

    robot: int
    start_step: int
    xy_px: np.ndarray  # (frames, 2) frame centres
    heading_rad: np.ndarray  # (frames,)
    scale: float

    @property
    def frames(self) -> int:
        return len(self.xy_px)

    @property
    def end_step(self) -> int:
        """The first step after the path's last frame."""
        return self.start_step + self.frames

    def vertex_at(self, step: int) -> int | None:
        """The vertex taken at ``step``, or None when the robot is not flying."""
        vertex = step - self.start_step
        return vertex if 0 <= vertex < self.frames else None

    def pose(self, vertex: int) -> Pose:
        x, y = self.xy_px[vertex]
        return Pose(float(x), float(y), float(self.heading_rad[vertex]), self.scale)


def resample_by_chord(points: np.ndarray, step_px: float, max_frames: int | None) -> np.ndarray:
    """Points along ``points`` exactly ``step_px`` apart in a straight line (the chord), so the
    travel per step is the speed even in turns."""
    out = [points[0].astype(float)]
    seg, u0 = 0, 0.0  # current position: points[seg] + u0 * (points[seg+1] - points[seg])
    last = len(points) - 1
    while (max_frames is None or len(out) < max_frames) and seg < last:
        cur = out[-1]
        # first vertex ahead of the current position at least one step away
        k = seg + 1
        while k <= last:
            window = points[k : k + 256]
            far = np.flatnonzero(np.hypot(*(window - cur).T) >= step_px)
            if far.size:
                k += int(far[0])
                break
            k += len(window)
        if k > last:
            break
        # the circle of radius step_px about cur crosses segment (k-1, k): take the exit root
        a, b = points[k - 1], points[k]
        d, f = b - a, a - cur
        qa, qb, qc = d @ d, 2 * (f @ d), f @ f - step_px**2
        u = (-qb + math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
        u = max(u, u0) if k - 1 == seg else u
        out.append(a + u * d)
        seg, u0 = k - 1, u
    return np.array(out)


def headings_along(xy: np.ndarray) -> np.ndarray:
    """Heading of travel at each point: the direction of the chord through its neighbours."""
    if len(xy) < 2:
        return np.zeros(len(xy))
    ahead = np.vstack([xy[1:], xy[-1:]])
    behind = np.vstack([xy[:1], xy[:-1]])
    delta = ahead - behind
    return np.arctan2(delta[:, 1], delta[:, 0])


def check_inside(path: RobotPath, *, width_px: int, height_px: int, frame_px: int) -> None:
    """Raise a MissionError naming the robot if any frame's footprint leaves the scene."""
    half = 0.5 * (frame_px - 1) * path.scale
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * half
    cos, sin = np.cos(path.heading_rad), np.sin(path.heading_rad)
    xs = path.xy_px[:, :1] + cos[:, None] * corners[:, 0] - sin[:, None] * corners[:, 1]
    ys = path.xy_px[:, 1:] + sin[:, None] * corners[:, 0] + cos[:, None] * corners[:, 1]
    # the warp samples between pixel centres 0 and size-1 (world origin at a pixel centre)
    bad = (xs.min(1) < 0) | (ys.min(1) < 0) | (xs.max(1) > width_px - 1)
    bad |= ys.max(1) > height_px - 1
    if bad.any():
        vertex = int(np.argmax(bad))
        x, y = path.xy_px[vertex]
        raise MissionError(
            f"robot {path.robot}: path leaves the {width_px}x{height_px} px scene at frame "
            f"{vertex} (centre {x:.0f}, {y:.0f}; footprint {frame_px * path.scale:.0f} px)"
        )


def path_from_config(
    robot: int, config: PathConfig, *, width_px: int, height_px: int, frame_px: int
) -> RobotPath:
    """The robot's path from its mission section, checked to stay inside the scene."""
    config = config.in_pixels((width_px, height_px))
    xy = _frame_centres(config)
    if config.frames is not None and len(xy) < config.frames:
        raise MissionError(
            f"robot {robot}: path holds {len(xy)} frames at {config.speed_px_per_step} px per "
            f"step, fewer than frames = {config.frames}"
        )
    path = RobotPath(
        robot=robot,
        start_step=config.start_step,
        xy_px=xy,
        heading_rad=headings_along(xy),
        scale=config.altitude,  # altitude is the footprint's scale (1.0 = frame_px wide)
    )
    check_inside(path, width_px=width_px, height_px=height_px, frame_px=frame_px)
    return path


def _frame_centres(config: PathConfig) -> np.ndarray:
    """The centres of the path's frames, ``speed_px_per_step`` apart (at most ``frames``)."""
    dense = pattern_polyline(
        kind=config.kind,
        waypoints_px=config.waypoints_px,
        center_px=config.center_px,
        size_px=config.size_px,
        lanes=config.lanes,
        turns=config.turns,
        laps=config.laps,
        rotation_rad=config.rotation_rad,
    )
    if config.kind in ("waypoints", "lawnmower"):
        dense = round_corners(dense, TURN_RADIUS_PX)
    return resample_by_chord(dense, config.speed_px_per_step, config.frames)


def mission_steps(paths: list[RobotPath], max_steps: int | None = None) -> int:
    """Steps with frames: until the last frame of any robot (or ``max_steps``). The mission
    runs ``clock.drain_steps`` more (``clock_steps``)."""
    steps = max(path.end_step for path in paths)
    return min(steps, max_steps) if max_steps is not None else steps


def clock_steps(mission: Mission, paths: list[RobotPath]) -> int:
    """Steps the mission clock runs: the steps with frames, then the drain."""
    return mission_steps(paths, mission.clock.max_steps) + mission.clock.drain_steps


def team_paths(
    robots: list[RobotConfig], *, width_px: int, height_px: int, frame_px: int
) -> list[RobotPath]:
    """Every robot's path, in mission order."""
    return [
        path_from_config(r.id, r.path, width_px=width_px, height_px=height_px, frame_px=frame_px)
        for r in robots
    ]


def mission_paths(
    mission: Mission, scene_size_px: tuple[int, int] | None = None
) -> dict[int, RobotPath]:
    """Every robot's path over the mission's scene, by robot id, in mission order.
    ``scene_size_px`` is the (width, height) of the scene as loaded (the source knows it);
    without it, the scene's own size (a photo's, read from the file)."""
    from uwmap.mission.scene_size import scene_size_px as size_of

    width, height = scene_size_px or size_of(mission.scene)
    robots = fitted_robots(mission, (width, height))
    paths = team_paths(robots, width_px=width, height_px=height, frame_px=mission.camera.frame_px)
    return {path.robot: path for path in paths}


def fitted_robots(
    mission: Mission,
    scene_size_px: tuple[int, int],
    *,
    from_px: tuple[int, int] | None = None,
) -> list[RobotConfig]:
    """The robots with their paths fitted to a scene of ``scene_size_px`` when they are
    written for another size (``from_px``, else the mission's ``scene.paths_fit_from_px``):
    each coordinate mapped from [m, W - m] to [m, w - m], m half the widest footprint's
    diagonal, so that a path inside the one scene stays inside the other; pattern sizes
    scaled alike (a rotated pattern by the smaller factor, keeping its shape); speeds kept,
    so frames overlap as before, and ``frames`` cut to what a shorter path holds."""
    source = from_px or mission.scene.paths_fit_from_px
    if source is None or tuple(source) == tuple(scene_size_px):
        return list(mission.robots)
    # half the footprint's diagonal: a frame turned any way stays inside
    widest = max(r.path.altitude for r in mission.robots)
    margin = mission.camera.frame_px * widest / math.sqrt(2.0)
    sizes = zip(source, scene_size_px, strict=True)
    factors = [(to - 2 * margin) / (frm - 2 * margin) for frm, to in sizes]
    if min(factors) <= 0:
        raise MissionError(
            f"scene {scene_size_px[0]}x{scene_size_px[1]} px is too small for these paths: "
            f"they need more than {2 * margin:.0f} px a side"
        )

    def point(xy: tuple[float, float]) -> tuple[float, float]:
        return tuple(margin + (v - margin) * f for v, f in zip(xy, factors, strict=True))

    fitted = []
    for robot in mission.robots:
        config = robot.path
        if config.in_pixels(scene_size_px) is not config:
            fitted.append(robot)  # in fractions of the scene: fits any size as it is
            continue
        changes: dict = {"waypoints_px": [point(xy) for xy in config.waypoints_px]}
        if config.center_px is not None:
            changes["center_px"] = point(config.center_px)
        if config.size_px is not None:
            keep_shape = abs(math.remainder(config.rotation_rad, math.pi / 2)) > 1e-9
            sx, sy = (min(factors),) * 2 if keep_shape else factors
            changes["size_px"] = (config.size_px[0] * sx, config.size_px[1] * sy)
        if config.frames is not None:
            shorter = config.model_copy(update={**changes, "frames": None})
            holds = len(_frame_centres(shorter))
            changes["frames"] = min(config.frames, holds)
        fitted.append(robot.model_copy(update={"path": config.model_copy(update=changes)}))
    return fitted
