"""What an agent leaves in its run folder at the end of the mission.

Into ``<out>/robot_<N>/`` (the folder the launcher reads):

- ``graph.g2o``: the final graph as VERTEX_SE2 / EDGE_SE2 (x_px, y_px, theta_rad), a ``FIX``
  line for each vertex placed by a known start pose. Vertex id = robot * 1_000_000 + index.
  Scale is dropped: it is not a graph variable (see ``pose``). The information matrix is
  the inverse of the covariance the optimizer used (after the noise floor), upper triangle
  I11 I12 I13 I22 I23 I33. Rejected edges are not written.
- ``trajectory_robot_<owner>.tum``: for every robot whose vertices this agent holds, its
  estimates as ``timestamp x y z qx qy qz qw``; timestamp = mission time of the frame
  (step * step_s, step = the owner's start step + vertex index), z = 0, the quaternion is
  the heading about z (the mission's direction-of-travel heading, not the camera angle).
- ``mosaic.png``: every image the agent holds (its own frames and the peers' images it
  received) placed at its final estimate, at a quarter of the scene's resolution.
- ``counters.json``: edges by kind, rejected edges by reason, images sent / received /
  useful, bad messages by reason, bytes sent, and timings.
- ``estimates_over_time.npz``: every ``HISTORY_EVERY_STEPS`` steps and at its last step,
  the position the agent then held for each of its vertices (arrays ``step``, ``owner``,
  ``vertex``, ``x_px``, ``y_px``), for the error against mission time. Kept in memory:
  an agent restarted from its input log has the snapshots from its restart on only (the
  replay takes none).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from uwmap.common.g2o import g2o_id
from uwmap.common.run_layout import (
    COUNTERS_FILE,
    ESTIMATE_HISTORY_FILE,
    GRAPH_FILE,
    MOSAIC_FILE,
    frame_time_s,
    robot_dir,
    trajectory_file,
)
from uwmap.common.tum import write_tum
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.mosaic import render_mosaic

HISTORY_EVERY_STEPS = 25  # a snapshot costs a read of the whole map; 40 in 1000 steps


class EstimateHistory:
    """The agent's current vertex positions every ``every`` steps and at the last step it
    ran (its iSAM2 estimate, not the outputs' final batch solve): enough to draw the map's
    error as the mission goes."""

    def __init__(self, agent: RobotAgent, every: int = HISTORY_EVERY_STEPS) -> None:
        self.agent = agent
        self.every = every
        # one block per owner and snapshot: (step, owner, vertices, xy), kept in the dtypes
        # the file has (12 bytes a row, not 40: a 1000-step mission of 16 takes 320k rows)
        self._blocks: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self._last_step: int | None = None
        self._taken: int | None = None  # the step of the latest snapshot

    def after_step(self, step: int, mission_time_s: float = 0.0) -> None:
        """Take a snapshot at every ``every``-th step (the StepLoop's ``on_step``)."""
        self._last_step = step
        if step % self.every == 0:
            self._snapshot(step)

    def finish(self) -> None:
        """A snapshot of the last step run, unless it has one: the series ends where the
        agent did. Call it before the final solve changes the estimate."""
        if self._last_step is not None and self._taken != self._last_step:
            self._snapshot(self._last_step)

    def _snapshot(self, step: int) -> None:
        state = self.agent.state
        for owner in sorted({state.robot, *state.peers}):
            vertices, xy = state.graph.positions(owner)
            if not len(vertices):
                continue
            ids = np.asarray(vertices, dtype=np.int32)
            self._blocks.append((step, owner, ids, np.asarray(xy, dtype=np.float32)))
        self._taken = step

    def arrays(self) -> dict[str, np.ndarray]:
        none = (0, 0, np.zeros(0, np.int32), np.zeros((0, 2), np.float32))
        blocks = self._blocks or [none]
        sizes = [len(ids) for _, _, ids, _ in blocks]
        xy = np.concatenate([b[3] for b in blocks])
        return {
            "step": np.repeat(np.array([b[0] for b in blocks], np.int32), sizes),
            "owner": np.repeat(np.array([b[1] for b in blocks], np.int32), sizes),
            "vertex": np.concatenate([b[2] for b in blocks]),
            "x_px": np.ascontiguousarray(xy[:, 0]),
            "y_px": np.ascontiguousarray(xy[:, 1]),
        }

    def write(self, path: Path) -> None:
        np.savez_compressed(path, **self.arrays())


def write_g2o(path: Path, agent: RobotAgent, estimate: dict[VertexRef, np.ndarray]) -> None:
    graph = agent.state.graph
    lines = []
    for ref in sorted(estimate):
        x, y, theta = estimate[ref]
        lines.append(f"VERTEX_SE2 {g2o_id(ref)} {x:.6f} {y:.6f} {theta:.9f}")
    for ref in sorted(graph.priors):
        if ref in estimate:
            lines.append(f"FIX {g2o_id(ref)}")
    for key in sorted(graph.accepted):
        edge = graph.accepted[key]
        info = np.linalg.inv(graph.noise_covariance(edge.covariance))
        upper = " ".join(f"{info[i, j]:.9g}" for i, j in zip(*np.triu_indices(3), strict=True))
        dx, dy, dtheta = edge.measurement
        lines.append(
            f"EDGE_SE2 {g2o_id(edge.from_ref)} {g2o_id(edge.to_ref)} "
            f"{dx:.6f} {dy:.6f} {dtheta:.9f} {upper}"
        )
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def counters_of(agent: RobotAgent) -> dict:
    """Every counter of the agent, as plain JSON values."""
    s = agent.state
    g, f, o, c = s.graph.counters, s.frontend.counters, s.outbox.counters, s.counters
    times = s.times
    received_inter = {e.to_ref for e in s.graph.accepted.values() if e.kind == "inter_robot"} | {
        e.from_ref for e in s.graph.accepted.values() if e.kind == "inter_robot"
    }

    def mean(values: list[float]) -> float | None:
        return float(np.mean(values)) if values else None

    return {
        "robot": s.robot,
        "steps": c.steps,
        "frames": c.frames,
        "vertices_held": len(s.graph.vertices()),
        "graph_at_last_frame": c.at_last_frame,
        "graph_at_end": agent.graph_holdings(),
        "edges_by_kind": dict(g.accepted),
        "edges_found_by_kind": dict(c.found_edges),
        "inter_robot_edges_found": c.found_edges.get("inter_robot", 0),
        "rejected_edges_by_reason": dict(g.rejected),
        "edges_pending": len(s.graph.pending),
        "duplicate_messages": g.duplicates,
        "conflicting_edges": g.conflicts,
        "optimizer_restarts": g.optimizer_restarts,
        "registrations": f.registrations,
        "registrations_guided": f.guided,
        "registrations_trusted_by_search": dict(f.trusted_by_search),
        "skip_edges": f.skip_edges,
        "bridge_edges": f.bridge_edges,
        "gap_bridges": f.gap_bridges,
        "candidates_without_frame": f.no_frame,
        "frames_conditioned": agent.conditioner.counters.frames if agent.conditioner else 0,
        "pixels_masked": agent.conditioner.counters.masked_px if agent.conditioner else 0,
        "pixels_saturated": agent.conditioner.counters.saturated_px if agent.conditioner else 0,
        "images_sent": o.images_sent,
        "images_sent_useful": len(s.sent_images & received_inter),
        "images_received": c.images_received,
        "images_useful": c.images_useful,
        "composed_updates": c.composed_updates,
        "headings_sent": c.headings_sent,
        "headings_received": c.headings_received,
        "headings_in_graph": g.headings,
        "updates_deferred": c.updates_deferred,
        "loops_in_told_poses": c.loops_in_told_poses,
        "pairs_near_ties": c.pairs_near_ties,
        "anchors_sent": c.anchors_sent,
        "revisions_sent": c.revisions_sent,
        "corrections_unsent": c.corrections_unsent,
        "anchors_received": c.anchors_received,
        "revisions_received": c.revisions_received,
        "anchors_in_graph": g.anchors,
        "revisions_in_graph": g.revisions,
        "images_expired": c.images_expired,
        "images_too_long": c.images_too_long,
        "starts_received": c.starts_received,
        "updates_received": c.updates_received,
        "bad_messages_by_reason": dict(c.bad_messages),
        "graph_messages_sent": o.graph_messages_sent,
        "envelopes_sent": o.envelopes_sent,
        "bytes_sent": o.bytes_sent,
        "segments_sent": o.segments_sent,
        "resent_msgs": o.resent_msgs,
        "acks_sent": o.acks_sent,
        "recovery_bytes": o.recovery_bytes,
        "bytes_sent_by_peer": {str(k): v for k, v in sorted(o.bytes_by_peer.items())},
        "ms_per_step_mean": mean(times.step_ms),
        "ms_per_step_p95": float(np.percentile(times.step_ms, 95)) if times.step_ms else None,
        "isam2_ms_mean": mean(times.isam2_ms),
        "registrations_per_step": mean([float(r) for r in times.registrations]),
    }


def write_outputs(
    out_dir: Path,
    agent: RobotAgent,
    *,
    start_steps: dict[int, int],
    step_s: float,
    history: EstimateHistory | None = None,
) -> Path:
    """Write the final graph, trajectories and counters (and the ``history`` of the
    estimates, if one was kept); returns the folder."""
    folder = robot_dir(out_dir, agent.state.robot)
    folder.mkdir(parents=True, exist_ok=True)
    if history is not None:
        history.finish()
    # the agent steps no more: its iSAM2 makes room for the final solve
    estimate = agent.state.graph.final_estimate(release_solver=True)
    write_g2o(folder / GRAPH_FILE, agent, estimate)
    for robot in sorted({ref.robot for ref in estimate}):
        rows = [
            (
                frame_time_s(start_steps.get(robot, 0), ref.vertex, step_s),
                float(xyt[0]),
                float(xyt[1]),
                P.heading_from_camera_angle(float(xyt[2])),
            )
            for ref, xyt in estimate.items()
            if ref.robot == robot
        ]
        write_tum(trajectory_file(folder, robot), rows)
    frontend = agent.state.frontend
    mosaic = render_mosaic(frontend.frames, estimate, scales=frontend.scales)
    cv2.imwrite(str(folder / MOSAIC_FILE), mosaic)
    if history is not None:
        history.write(folder / ESTIMATE_HISTORY_FILE)
    counters = counters_of(agent)
    (folder / COUNTERS_FILE).write_text(json.dumps(counters, indent=2) + "\n", encoding="utf-8")
    return folder
