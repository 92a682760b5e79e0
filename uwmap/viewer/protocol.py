"""What the processes log about the live map: one small ``Viewer`` Protocol.

Two implementations share it (as kiss-icp's visualizer and its stub): ``RerunViewer``
(``rerun_viewer``) logs; ``NullViewer`` does nothing at about zero cost. A process builds
one with ``flags.viewer_from_args`` and never checks which it got.

Shapes used by the Protocol, in the world frame (scene pixels, x right, y down):

- ``TilePose`` = (x_px, y_px, angle_rad, scale): a vertex's ``pose_world_from_frame``
  (see ``robot_agent/pose.py``); the tile is a frame_px * scale square centred at (x, y),
  its x axis turned by angle_rad from world +x towards world +y. Converted in ONE place:
  ``rerun_viewer.tile_transform``.
- ``EdgeKind`` = "incremental" | "loop" | "inter_robot".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from uwmap.common.vertex import VertexRef

EdgeKind = Literal["incremental", "loop", "inter_robot"]
LogLevel = Literal["TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL"]
TilePose = tuple[float, float, float, float]  # x_px, y_px, angle_rad, scale
Edge = tuple["VertexRef", "VertexRef", EdgeKind]


@runtime_checkable
class Viewer(Protocol):
    """What the processes log. Every call is cheap to skip (``NullViewer``)."""

    def set_step(self, step: int, mission_time_s: float) -> None:
        """Stamp everything logged next with timelines ``step`` and ``mission_time``."""

    def log_scene(self, image_gray: np.ndarray, downsample: int = 8) -> None:
        """The source: the scene, reduced ``downsample`` times, as a static backdrop."""

    def log_tile(
        self,
        robot: int,
        owner_ref: VertexRef,
        jpeg_bytes: bytes,
        frame_px: int,
        pose: TilePose | None = None,
    ) -> None:
        """An image now held by ``robot`` (its own or received), logged once as JPEG."""

    def move_tiles(self, robot: int, poses: Mapping[VertexRef, TilePose]) -> None:
        """New pose estimates of ``robot``'s tiles: logs transforms only, never pixels."""

    def log_graph(
        self,
        robot: int,
        vertices: Mapping[VertexRef, tuple[float, float]],
        edges: Sequence[Edge],
    ) -> None:
        """``robot``'s pose graph: vertex positions and edges coloured by kind."""

    def log_pose(self, robot: int, x_px: float, y_px: float, heading_rad: float) -> None:
        """``robot``'s current pose estimate."""

    def log_peer_trajectories(self, robot: int, trajectories: Mapping[int, np.ndarray]) -> None:
        """``robot``'s view of each peer's trajectory (peer id -> N x 2 array, px)."""

    def log_truth(self, robot: int, trajectory: np.ndarray) -> None:
        """``robot``'s true trajectory (N x 2, px), for display only."""

    def log_link(
        self, channel: tuple[int, int], bytes_step: float, capacity: float, backlog: float
    ) -> None:
        """The shaper: bytes sent on ``channel`` this step, its capacity, its queue."""

    def log_event(self, text: str, level: LogLevel = "INFO") -> None:
        """One line in the event log (edge found, image sent, message rejected...)."""

    def send_blueprint(
        self, robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
    ) -> None:
        """The default layout; the launcher sends it once per run."""

    def close(self) -> None:
        """Flush and finish the recording (the .rrd gets its footer)."""


class NullViewer:
    """A viewer that logs nothing: logging off costs one method call per use."""

    def set_step(self, step: int, mission_time_s: float) -> None:
        pass

    def log_scene(self, image_gray: np.ndarray, downsample: int = 8) -> None:
        pass

    def log_tile(
        self,
        robot: int,
        owner_ref: VertexRef,
        jpeg_bytes: bytes,
        frame_px: int,
        pose: TilePose | None = None,
    ) -> None:
        pass

    def move_tiles(self, robot: int, poses: Mapping[VertexRef, TilePose]) -> None:
        pass

    def log_graph(
        self,
        robot: int,
        vertices: Mapping[VertexRef, tuple[float, float]],
        edges: Sequence[Edge],
    ) -> None:
        pass

    def log_pose(self, robot: int, x_px: float, y_px: float, heading_rad: float) -> None:
        pass

    def log_peer_trajectories(self, robot: int, trajectories: Mapping[int, np.ndarray]) -> None:
        pass

    def log_truth(self, robot: int, trajectory: np.ndarray) -> None:
        pass

    def log_link(
        self, channel: tuple[int, int], bytes_step: float, capacity: float, backlog: float
    ) -> None:
        pass

    def log_event(self, text: str, level: LogLevel = "INFO") -> None:
        pass

    def send_blueprint(
        self, robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
    ) -> None:
        pass

    def close(self) -> None:
        pass
