"""A whole team in one process: the source's world, the link shaper and every agent,
stepped in lockstep by their own step code, with no transport between them. For tests that
run many missions (``tests/test_team_in_process.py``) and for quick what-ifs; ``uwmap run``
is the real thing.

One step k, as in docs/step-protocol.md: the shaper advances to tick k (deliveries and
backlog reports), the world renders the frames of step k, each agent steps with its frame,
what was delivered to it and its backlog, and the envelopes it sends are offered to the
shaper for the next tick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from uwmap.link_shaper.factory import shaper_from_link_config
from uwmap.mission.model import Mission
from uwmap.mission.paths import RobotPath
from uwmap.mosaic_source.world import World
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.build import build_agent


@dataclass
class TeamRun:
    """What an in-process run leaves: the agents as they ended, the paths they flew, and
    per robot the vertices whose frames it took."""

    agents: dict[int, RobotAgent]
    paths: list[RobotPath]
    frames_taken: dict[int, list[int]] = field(default_factory=dict)
    steps: int = 0

    def truth_poses(self) -> dict[tuple[int, int], tuple[float, float, float]]:
        """Every vertex's true (x_px, y_px, heading_rad), by (robot, vertex)."""
        truth = {}
        for path in self.paths:
            for vertex in range(len(path.xy_px)):
                pose = path.pose(vertex)
                truth[(path.robot, vertex)] = (pose.x_px, pose.y_px, pose.heading_rad)
        return truth


def run_team(
    mission: Mission,
    *,
    on_step: Callable[[int, dict[int, RobotAgent]], None] | None = None,
) -> TeamRun:
    """Run ``mission`` to its end in this process (lockstep, whatever its clock says)."""
    world = World.from_mission(mission)
    shaper = shaper_from_link_config(mission.link, mission.robot_ids, mission.clock.step_s)
    agents = {robot: build_agent(mission, robot) for robot in mission.robot_ids}
    run = TeamRun(agents, world.paths, {robot: [] for robot in mission.robot_ids})
    for step in range(world.steps):
        time_s = step * mission.clock.step_s
        output = shaper.advance(step, time_s)
        inbox: dict[int, list[bytes]] = {robot: [] for robot in agents}
        for dst, envelope in output.deliveries:
            inbox[dst].append(envelope)
        backlogs = {report.robot: report for report in output.backlogs}
        rendered = world.render(step, time_s)
        frames = {
            f.robot: (t.vertex, f.mission_time_s, f.image, f.altitude_scale, f.compass_rad)
            for f, t in rendered
        }
        for robot, agent in agents.items():
            frame = frames.get(robot)
            if frame is not None:
                run.frames_taken[robot].append(frame[0])
            sent = agent.step(step, frame=frame, received=inbox[robot], backlog=backlogs.get(robot))
            for envelope in sent:
                shaper.offer(robot, envelope.encode())
        if on_step is not None:
            on_step(step, agents)
    run.steps = world.steps
    return run
