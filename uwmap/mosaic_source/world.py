"""The world the source renders from: the scene, the robots' paths as flown and the camera
(pure: no Zenoh; the source process and the in-process team both fly it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwmap.common import frames
from uwmap.common.wire import CameraFrame, TruthPose
from uwmap.mission.model import Mission, VehicleConfig
from uwmap.mission.paths import mission_paths, mission_steps
from uwmap.mosaic_source.camera import Camera, camera_from_config
from uwmap.mosaic_source.scene_cache import scene_from_config
from uwmap.mosaic_source.vehicle import FlownPath, check_flight_inside, fly


@dataclass(frozen=True)
class World:
    """What the source renders from: the scene, the robots' paths as flown and the camera."""

    scene: np.ndarray
    paths: list[FlownPath]  # the truth: the planned paths with the vehicle's wander
    camera: Camera
    steps: int  # of the mission clock: the steps with frames, then the drain
    frame_steps: int  # steps with frames (``clock.max_steps`` may end them early)

    @classmethod
    def from_mission(cls, mission: Mission, scene: np.ndarray | None = None) -> World:
        """The mission's world; ``scene`` replaces the mission's own (tests)."""
        if scene is None:
            scene = scene_from_config(mission.scene, frame_px=mission.camera.frame_px)
        size = (scene.shape[1], scene.shape[0])
        planned = list(mission_paths(mission, size).values())
        paths = [fly(path, mission.vehicle) for path in planned]
        if _wanders(mission.vehicle):
            focal = frames.focal_px(mission.camera.frame_px, mission.vehicle.opening_deg)
            for path in paths:
                check_flight_inside(
                    path,
                    width_px=size[0],
                    height_px=size[1],
                    frame_px=mission.camera.frame_px,
                    focal_length_px=focal,
                )
        frame_steps = mission_steps(planned, mission.clock.max_steps)
        steps = frame_steps + mission.clock.drain_steps
        camera = camera_from_config(mission.camera, mission.vehicle, step_s=mission.clock.step_s)
        return cls(scene, paths, camera, steps, frame_steps)

    def render(self, step: int, time_s: float) -> list[tuple[CameraFrame, TruthPose]]:
        """Every flying robot's frame and truth at ``step`` (none in the drain)."""
        out = []
        if step >= self.frame_steps:
            return out
        for path in self.paths:
            vertex = path.vertex_at(step)
            if vertex is None:
                continue
            pose = path.pose(vertex)
            vx, vy = path.velocity_px[vertex]
            image = self.camera.render(
                self.scene,
                pose,
                robot=path.robot,
                step=step,
                roll_rad=float(path.roll_rad[vertex]),
                pitch_rad=float(path.pitch_rad[vertex]),
                velocity_px=(float(vx), float(vy)),
            )
            truth = TruthPose(
                path.robot, step, vertex, pose.x_px, pose.y_px, pose.heading_rad, pose.scale
            )
            frame = CameraFrame(
                path.robot,
                step,
                time_s,
                image,
                altitude_scale=float(path.dvl_scale[vertex]),
                compass_rad=float(path.compass_rad[vertex]),
            )
            out.append((frame, truth))
        return out


def _wanders(vehicle: VehicleConfig) -> bool:
    """Whether the vehicle leaves its planned footprints (then they are checked again)."""
    return any(
        value > 0
        for value in (
            vehicle.altitude_std_m,
            vehicle.roll_std_deg,
            vehicle.pitch_std_deg,
            vehicle.heading_std_deg,
            vehicle.speed_std,
        )
    )
