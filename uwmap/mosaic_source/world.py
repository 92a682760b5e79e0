"""The world the source renders from: the scene, the robots' paths and the camera (pure:
no Zenoh; the source process and the in-process team both fly it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwmap.common.wire import CameraFrame, TruthPose
from uwmap.mission.model import Mission
from uwmap.mission.paths import RobotPath, mission_paths, mission_steps
from uwmap.mosaic_source.camera import Camera, camera_from_config
from uwmap.mosaic_source.scene_cache import scene_from_config


@dataclass(frozen=True)
class World:
    """What the source renders from: the scene, the robots' paths and the camera."""

    scene: np.ndarray
    paths: list[RobotPath]
    camera: Camera
    steps: int  # of the mission clock: the steps with frames, then the drain
    frame_steps: int  # steps with frames (``clock.max_steps`` may end them early)

    @classmethod
    def from_mission(cls, mission: Mission) -> World:
        scene = scene_from_config(mission.scene, frame_px=mission.camera.frame_px)
        paths = list(mission_paths(mission, (scene.shape[1], scene.shape[0])).values())
        frame_steps = mission_steps(paths, mission.clock.max_steps)
        steps = frame_steps + mission.clock.drain_steps
        return cls(scene, paths, camera_from_config(mission.camera), steps, frame_steps)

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
            image = self.camera.render(self.scene, pose, robot=path.robot, step=step)
            truth = TruthPose(
                path.robot, step, vertex, pose.x_px, pose.y_px, pose.heading_rad, pose.scale
            )
            out.append((CameraFrame(path.robot, step, time_s, image), truth))
        return out
