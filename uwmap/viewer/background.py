"""A viewer whose Rerun calls run on a worker thread.

A process in lockstep spends much of a step waiting for the others; logging on a worker
lets the Rerun work (building archetypes, serialising) fill that wait instead of
lengthening the step. Calls keep their order, so the timelines stay right.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Mapping, Sequence

import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.viewer.protocol import Edge, LogLevel, TilePose, Viewer

log = logging.getLogger("uwmap.viewer")
_STOP = object()


class BackgroundViewer:
    """Forwards every call to ``inner`` on one worker thread, in call order."""

    def __init__(self, inner: Viewer) -> None:
        self.inner = inner
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._failed = False
        self._worker = threading.Thread(target=self._run, name="viewer", daemon=True)
        self._worker.start()

    def _run(self) -> None:
        while True:
            call = self._calls.get()
            if call is _STOP:
                return
            name, args = call
            try:
                getattr(self.inner, name)(*args)
            except Exception:  # a viewer failure must never stop the mission
                if not self._failed:
                    log.exception("viewer call %s failed; logging goes on", name)
                self._failed = True

    def _put(self, name: str, *args: object) -> None:
        self._calls.put((name, args))

    def set_step(self, step: int, mission_time_s: float) -> None:
        self._put("set_step", step, mission_time_s)

    def log_scene(self, image_gray: np.ndarray, downsample: int = 8) -> None:
        self._put("log_scene", image_gray, downsample)

    def log_tile(
        self,
        robot: int,
        owner_ref: VertexRef,
        jpeg_bytes: bytes,
        frame_px: int,
        pose: TilePose | None = None,
    ) -> None:
        self._put("log_tile", robot, owner_ref, jpeg_bytes, frame_px, pose)

    def move_tiles(self, robot: int, poses: Mapping[VertexRef, TilePose]) -> None:
        self._put("move_tiles", robot, dict(poses))

    def log_graph(
        self,
        robot: int,
        vertices: Mapping[VertexRef, tuple[float, float]],
        edges: Sequence[Edge],
    ) -> None:
        # copies: the caller may go on growing its own containers
        self._put("log_graph", robot, dict(vertices), list(edges))

    def log_pose(self, robot: int, x_px: float, y_px: float, heading_rad: float) -> None:
        self._put("log_pose", robot, x_px, y_px, heading_rad)

    def log_peer_trajectories(self, robot: int, trajectories: Mapping[int, np.ndarray]) -> None:
        self._put("log_peer_trajectories", robot, {k: np.array(v) for k, v in trajectories.items()})

    def log_truth(self, robot: int, trajectory: np.ndarray) -> None:
        self._put("log_truth", robot, np.array(trajectory))

    def log_link(
        self, channel: tuple[int, int], bytes_step: float, capacity: float, backlog: float
    ) -> None:
        self._put("log_link", channel, bytes_step, capacity, backlog)

    def log_event(self, text: str, level: LogLevel = "INFO") -> None:
        self._put("log_event", text, level)

    def send_blueprint(
        self, robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
    ) -> None:
        self._put("send_blueprint", list(robot_ids), scene_size_px)

    def close(self) -> None:
        """Finish every queued call, then close the inner viewer."""
        if self._worker.is_alive():
            self._calls.put(_STOP)
            self._worker.join()
        self.inner.close()
