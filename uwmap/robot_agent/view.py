"""The agent's live map: what its state holds after each step, as ``Viewer`` calls.

The agent itself knows nothing of the viewer. After each step the process calls this
adapter; it diffs the agent's state against what it logged before and logs only what is
new:

- every image the agent holds (its own frames, JPEG-encoded at the mission's quality;
  received images as the JPEG they came in, a half image as the frame it was enlarged
  to), ONCE, as a tile, as soon as its
  vertex has an estimate (an image waits here until then, so no tile sits at the origin);
- each step: its current pose, and events for inter-robot edges it found, images it sent
  and messages it rejected (from its counters and its accepted edges);
- every ``refresh_every`` steps, and at the end: the pose graph, the peers' trajectories
  and the new poses of the tiles whose estimate moved by more than ``MOVE_TOLERANCE_*``
  (transforms only, never the pixels again).

What it costs is measured by ``bench/viewer_mission.py`` (the budget: at most
20% more wall time); the refresh period and the move tolerance are the knobs.

Truth is never logged here: an agent does not see it (the source logs it).
"""

from __future__ import annotations

from collections import Counter
from itertools import islice

import numpy as np

from uwmap.common.frames import wrap_angle
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import codec as C
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.agent import RobotAgent
from uwmap.viewer.protocol import Edge as ViewEdge
from uwmap.viewer.protocol import EdgeKind as ViewEdgeKind
from uwmap.viewer.protocol import NullViewer, TilePose, Viewer

REFRESH_EVERY = 20  # steps between graph / tile-move / peer-trajectory logs (~1 s wall)
# A tile is moved only if its estimate moved more than this since it was last moved: a
# scene pixel is a quarter of a screen pixel in the whole-scene view, and most re-solves
# shift old tiles by less (the cost of the log is mostly these transforms).
MOVE_TOLERANCE_PX = 1.0
MOVE_TOLERANCE_RAD = 0.005  # ~0.3 px at a 128 px tile's corner
# the viewer draws the backbone as one kind: skip and bridge edges join the odometry chain
VIEW_KIND: dict[str, ViewEdgeKind] = {
    "incremental": "incremental",
    "skip": "incremental",
    "bridge": "incremental",
    "loop": "loop",
    "inter_robot": "inter_robot",
}


class AgentView:
    """Logs one agent's map into a ``Viewer``; with a ``NullViewer`` it does nothing."""

    def __init__(
        self, viewer: Viewer, agent: RobotAgent, *, refresh_every: int = REFRESH_EVERY
    ) -> None:
        self.viewer = viewer
        self.agent = agent
        # one check here so that logging off costs one call a step, not the diffing
        self.enabled = not isinstance(viewer, NullViewer)
        self.refresh_every = max(1, refresh_every)
        self.robot = agent.state.robot
        self.frame_px = int(agent.frame_shape[1])
        self.tiles: list[VertexRef] = []  # logged as tiles, in order
        self._tile_poses = np.zeros((0, 4))  # the pose each tile was last given, per row
        self._waiting: dict[VertexRef, bytes] = {}  # held, vertex not placed yet -> JPEG
        self._frames_seen = 0  # frontend.frames is insertion-ordered and never shrinks
        self._edges: list[ViewEdge] = []
        self._accepted_seen = 0  # same for graph.accepted
        self._bad: Counter[str] = Counter()
        self._last_own: VertexRef | None = None
        self._steps = 0
        self._step: tuple[int, float] | None = None

    # --- per step ---------------------------------------------------------------------

    def start(self) -> None:
        """Say the agent is up; called while it waits for the first tick, because the first
        log of a process pays a one-off set-up in rerun, better spent idle than in step 0."""
        if self.enabled:
            self.viewer.log_event(f"robot {self.robot}: agent up")

    def after_step(self, step: int, mission_time_s: float) -> None:
        """Log what step ``step`` changed."""
        if not self.enabled:
            return
        self._step = (step, mission_time_s)
        self.viewer.set_step(step, mission_time_s)
        self._hold_new_images()
        self._place_tiles()
        self._new_edges()
        self._sent_events()
        self._rejected_events()
        self._log_pose()
        if self._steps % self.refresh_every == 0:
            self.refresh()
        self._steps += 1

    def finish(self) -> None:
        """The final map (after the agent's final solve), at the last step's time."""
        if not self.enabled or self._step is None:
            return
        self.viewer.set_step(*self._step)
        self._place_tiles()
        self._new_edges()
        self._log_pose()
        self.refresh()

    # --- tiles ------------------------------------------------------------------------

    def _hold_new_images(self) -> None:
        s = self.agent.state
        frames = s.frontend.frames
        if len(frames) == self._frames_seen:
            return
        new = list(islice(frames, self._frames_seen, None))
        self._frames_seen = len(frames)
        came_in = self.agent.step_images_received  # whole JPEGs, as they arrived
        for ref in new:
            if ref.robot == s.robot:
                self._waiting[ref] = C.encode_jpeg(frames[ref], self.agent.jpeg_quality)
                self._last_own = ref
                continue
            jpeg = came_in.get(ref)
            if jpeg is None:  # not from this step (or a half image): encode what is held
                jpeg = C.encode_jpeg(frames[ref], self.agent.jpeg_quality)
            self._waiting[ref] = jpeg

    def _tile_pose(self, ref: VertexRef) -> TilePose | None:
        xyt = self.agent.state.graph.estimate(ref)
        if xyt is None:
            return None
        # the graph's theta is the camera angle of pose_world_from_frame, as a tile wants
        scale = self.agent.state.frontend.scale_of(ref.robot)
        return (float(xyt[0]), float(xyt[1]), float(xyt[2]), float(scale))

    def _place_tiles(self) -> None:
        for ref in list(self._waiting):
            pose = self._tile_pose(ref)
            if pose is None:
                continue
            jpeg = self._waiting.pop(ref)
            self.viewer.log_tile(self.robot, ref, jpeg, self.frame_px, pose)
            self.tiles.append(ref)
            self._tile_poses = np.vstack([self._tile_poses, pose])

    # --- graph, pose, peers -----------------------------------------------------------

    def _new_edges(self) -> None:
        """Accepted edges since the last call join the graph; own inter-robot ones are
        events."""
        s = self.agent.state
        accepted = s.graph.accepted
        if len(accepted) == self._accepted_seen:
            return
        for edge in islice(accepted.values(), self._accepted_seen, None):
            self._edges.append((edge.from_ref, edge.to_ref, VIEW_KIND.get(edge.kind, "loop")))
            if edge.kind == "inter_robot" and edge.key in s.found:
                a, b = edge.from_ref, edge.to_ref
                self.viewer.log_event(
                    f"robot {s.robot}: inter-robot edge {a.robot}/{a.vertex} -> "
                    f"{b.robot}/{b.vertex}"
                )
        self._accepted_seen = len(accepted)

    def _log_pose(self) -> None:
        if self._last_own is None:
            return
        xyt = self.agent.state.graph.estimate(self._last_own)
        if xyt is not None:
            heading = P.heading_from_camera_angle(float(xyt[2]))
            self.viewer.log_pose(self.robot, float(xyt[0]), float(xyt[1]), heading)

    def refresh(self) -> None:
        """The whole graph, the peers' trajectories and every tile's current pose."""
        s = self.agent.state
        graph = s.graph
        vertices: dict[VertexRef, tuple[float, float]] = {}
        peers: dict[int, np.ndarray] = {}
        for robot in (s.robot, *s.peers):
            ids, xy = graph.positions(robot)
            if not ids:
                continue
            vertices.update(
                (VertexRef(robot, v), (float(x), float(y)))
                for v, (x, y) in zip(ids, xy.tolist(), strict=True)
            )
            if robot != s.robot:
                peers[robot] = xy
        self.viewer.log_graph(self.robot, vertices, self._edges)
        if peers:
            self.viewer.log_peer_trajectories(self.robot, peers)
        self._move_tiles()

    def _move_tiles(self) -> None:
        """The tiles whose estimate moved by more than the tolerance, to their estimate."""
        if not self.tiles:
            return
        # a placed vertex keeps an estimate: every tile has a pose
        poses = np.array([self._tile_pose(ref) for ref in self.tiles], dtype=np.float64)
        delta = poses - self._tile_poses
        turn = np.abs(wrap_angle(delta[:, 2]))
        moved = np.flatnonzero(
            (np.abs(delta[:, :2]) > MOVE_TOLERANCE_PX).any(axis=1)
            | (turn > MOVE_TOLERANCE_RAD)
            | (np.abs(delta[:, 3]) > 1e-4)
        )
        if not len(moved):
            return
        rows = poses[moved].tolist()
        self.viewer.move_tiles(
            self.robot, {self.tiles[i]: tuple(row) for i, row in zip(moved, rows, strict=True)}
        )
        self._tile_poses[moved] = poses[moved]

    # --- events -----------------------------------------------------------------------

    def _sent_events(self) -> None:
        for ref, peer in self.agent.step_images_sent:
            self.viewer.log_event(
                f"robot {self.robot}: image {ref.robot}/{ref.vertex} sent to {peer}"
            )

    def _rejected_events(self) -> None:
        bad = self.agent.state.counters.bad_messages
        if bad == self._bad:
            return
        for reason, count in bad.items():
            new = count - self._bad.get(reason, 0)
            if new > 0:
                self.viewer.log_event(
                    f"robot {self.robot}: {new} message(s) rejected: {reason}", "WARN"
                )
        self._bad = Counter(bad)
