"""The vehicle as it really flies its planned path: altitude-hold error, roll and pitch,
heading wander and speed variation, and what its DVL and compass tell it (docs/world.md).

Each wander is an AR(1) process x[k+1] = a x[k] + std sqrt(1 - a^2) e[k], a = exp(-1/tau),
the sampled Ornstein-Uhlenbeck process of correlation time ``tau`` steps (tau 0: white),
starting at zero on the robot's first frame, where its start pose is known. Every process
has its own generator, ``default_rng([vehicle.seed, robot, tag])``, so a flight repeats and
one option does not change the draws of another.

The truth pose of a frame is where the camera's optical axis meets the floor (the frame
centre, whatever the tilt), its heading (yaw) and scale = true altitude / nominal altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uwmap.common import frames
from uwmap.common.errors import MissionError
from uwmap.mission.model import VehicleConfig
from uwmap.mission.paths import Pose, RobotPath

_ALTITUDE, _ROLL, _PITCH, _HEADING, _SPEED, _DVL, _COMPASS = range(0xF1, 0xF8)
MIN_SPEED = 0.1  # of the planned one: the vehicle never stops nor backs up
MIN_ALTITUDE = 0.25  # of the planned one: the altitude-hold error never reaches the floor


@dataclass(frozen=True, eq=False)
class FlownPath(RobotPath):
    """A robot's path as flown: ``xy_px`` and ``heading_rad`` are the truth, and per vertex
    its scale, attitude, velocity and the sensors' readings. ``scale`` stays the planned
    altitude (what the robot's peers know)."""

    scales: np.ndarray  # (frames,) true altitude / nominal altitude
    roll_rad: np.ndarray  # (frames,)
    pitch_rad: np.ndarray  # (frames,)
    velocity_px: np.ndarray  # (frames, 2) world px per step
    dvl_scale: np.ndarray  # (frames,) the DVL's altitude / nominal altitude
    compass_rad: np.ndarray  # (frames,) NaN without a compass

    def pose(self, vertex: int) -> Pose:
        x, y = self.xy_px[vertex]
        heading, scale = float(self.heading_rad[vertex]), float(self.scales[vertex])
        return Pose(float(x), float(y), heading, scale)

    @property
    def tilted(self) -> bool:
        return bool(np.any(self.roll_rad) or np.any(self.pitch_rad))


def wander(rng: np.random.Generator, count: int, std: float, tau_steps: float) -> np.ndarray:
    """``count`` values of the AR(1) process above, the first one 0."""
    out = np.zeros(count)
    if std == 0 or count < 2:
        return out
    a = math.exp(-1.0 / tau_steps) if tau_steps > 0 else 0.0
    kicks = std * math.sqrt(1.0 - a * a) * rng.standard_normal(count - 1)
    for k in range(1, count):
        out[k] = a * out[k - 1] + kicks[k - 1]
    return out


def fly(path: RobotPath, vehicle: VehicleConfig) -> FlownPath:
    """The path as the vehicle flies it; exactly the plan when every std is 0."""
    count, robot = path.frames, path.robot

    def rng(tag: int) -> np.random.Generator:
        return np.random.default_rng([vehicle.seed, robot, tag])

    xy, heading = path.xy_px, path.heading_rad
    if vehicle.speed_std > 0 and count > 1:
        xy, heading = _along_track(
            path, wander(rng(_SPEED), count, vehicle.speed_std, vehicle.speed_tau_steps)
        )
    if vehicle.heading_std_deg > 0:
        drift = wander(
            rng(_HEADING), count, math.radians(vehicle.heading_std_deg), vehicle.heading_tau_steps
        )
        heading = _wrapped(heading + drift)
    scales = np.full(count, path.scale)
    if vehicle.altitude_std_m > 0:
        error = wander(rng(_ALTITUDE), count, vehicle.altitude_std_m, vehicle.altitude_tau_steps)
        scales = np.maximum(path.scale + error / vehicle.altitude_m, MIN_ALTITUDE * path.scale)
    tau = vehicle.attitude_tau_steps
    roll = wander(rng(_ROLL), count, math.radians(vehicle.roll_std_deg), tau)
    pitch = wander(rng(_PITCH), count, math.radians(vehicle.pitch_std_deg), tau)
    dvl = scales.copy()
    if vehicle.dvl_altitude_std > 0:
        reading = 1.0 + vehicle.dvl_altitude_std * rng(_DVL).standard_normal(count)
        dvl = scales * np.maximum(reading, MIN_ALTITUDE)  # a DVL never reads 0 nor below
    compass = np.full(count, math.nan)
    if vehicle.compass_std_deg is not None:
        noise = math.radians(vehicle.compass_std_deg) * rng(_COMPASS).standard_normal(count)
        compass = _wrapped(heading + math.radians(vehicle.compass_bias_deg) + noise)
    return FlownPath(
        robot=robot,
        start_step=path.start_step,
        xy_px=xy,
        heading_rad=heading,
        scale=path.scale,
        scales=scales,
        roll_rad=roll,
        pitch_rad=pitch,
        velocity_px=_velocity(xy),
        dvl_scale=dvl,
        compass_rad=compass,
    )


def _along_track(path: RobotPath, speed_error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame centres and headings at the along-track distance flown with the speed varying
    by ``speed_error`` (relative), interpolated on the planned frames by arclength. Flown
    faster than planned, the distances are shrunk to end at the path's last frame."""
    steps = np.hypot(*np.diff(path.xy_px, axis=0).T)  # planned distance of each step
    planned = np.concatenate([[0.0], np.cumsum(steps)])
    flown = np.concatenate([[0.0], np.cumsum(steps * np.maximum(1 + speed_error[:-1], MIN_SPEED))])
    if flown[-1] > planned[-1]:
        flown *= planned[-1] / flown[-1]
    xy = np.column_stack([np.interp(flown, planned, path.xy_px[:, i]) for i in (0, 1)])
    heading = _wrapped(np.interp(flown, planned, np.unwrap(path.heading_rad)))
    return xy, heading


def _wrapped(angle_rad: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi), those already there untouched (wrapping is not exact)."""
    outside = (angle_rad < -math.pi) | (angle_rad >= math.pi)
    return np.where(outside, frames.wrap_angle(angle_rad), angle_rad)


def _velocity(xy: np.ndarray) -> np.ndarray:
    """World px per step at each frame: the central difference (one-sided at the ends)."""
    if len(xy) < 2:
        return np.zeros_like(xy)
    return np.gradient(xy, axis=0)


def check_flight_inside(
    path: FlownPath, *, width_px: int, height_px: int, frame_px: int, focal_length_px: float
) -> None:
    """Raise a MissionError naming the robot if a flown frame's footprint leaves the scene."""
    n = frame_px - 1
    corners = np.array([[0, 0, 1], [n, 0, 1], [n, n, 1], [0, n, 1]], dtype=float).T
    for vertex in range(path.frames):
        pose = path.pose(vertex)
        homography = frames.floor_homography(
            pose.x_px,
            pose.y_px,
            pose.heading_rad,
            pose.scale,
            frame_px,
            roll_rad=float(path.roll_rad[vertex]),
            pitch_rad=float(path.pitch_rad[vertex]),
            focal_length_px=focal_length_px,
        )
        seen = homography @ corners
        xs, ys = seen[0] / seen[2], seen[1] / seen[2]
        if xs.min() < 0 or ys.min() < 0 or xs.max() > width_px - 1 or ys.max() > height_px - 1:
            roll, pitch = np.degrees((path.roll_rad[vertex], path.pitch_rad[vertex]))
            raise MissionError(
                f"robot {path.robot}: the flown path (vehicle wander) leaves the {width_px}x"
                f"{height_px} px scene at frame {vertex}: its footprint reaches x "
                f"{xs.min():.0f} to {xs.max():.0f}, y {ys.min():.0f} to {ys.max():.0f} (centre "
                f"{pose.x_px:.0f}, {pose.y_px:.0f}, scale {pose.scale:.2f}, roll {roll:.1f} "
                f"deg, pitch {pitch:.1f} deg)"
            )
