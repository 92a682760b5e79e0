"""The mosaic_source process: flies the robots, publishes the clock, the frames and the truth
(docs/step-protocol.md, steps 1 and 4).

Before step 0 it waits for the mission's other processes (their liveliness tokens
``alive/agent/<robot>`` and ``alive/shaper``) so nobody misses the first tick. Then, each
step k: every flying robot's ``TruthPose`` on ``truth/<robot>``, ``ClockTick(k)`` on
``clock``, and every flying robot's ``CameraFrame`` on ``camera/<robot>``; in lockstep it
waits for every member's ``DoneReport(robot, k)`` (one silent for a bounded time is left
out until it reports again), in realtime for the wall-clock slot of step k+1. After the
last step (or when stopped), ``ClockTick(K, final=True)``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import zenoh

from uwmap.common.connection import ConnectionOptions
from uwmap.common.errors import WaitTimeout, WireError
from uwmap.common.keys import SHAPER, SOURCE, agent_process, waited_processes
from uwmap.common.process import ProcessLink, process_link
from uwmap.common.wire import KEPT_STEPS, Bundle, ClockTick, DoneReport, since_parameter
from uwmap.mission.model import SOURCE_WAIT_FACTOR, Mission
from uwmap.mission.paths import RobotPath
from uwmap.mosaic_source.clock import DoneTracker, RealtimePacer
from uwmap.mosaic_source.truth_log import TruthLog
from uwmap.mosaic_source.world import World
from uwmap.viewer import NullViewer, Viewer

log = logging.getLogger("uwmap.mosaic_source")
SCENE_DOWNSAMPLE = 4  # the backdrop: 1104 x 828 px for the default scene
OUTPUTS_WAIT_S = 120.0  # after the final tick, for the others to write their outputs and go
TRUTH_EVERY = 10  # steps between truth trajectory logs (and at the end)


class SourceError(WaitTimeout):
    """The mission clock cannot go on; the message names who is missing."""


class MissionClock:
    """The source's Zenoh side: the start barrier, then each step's tick, frames and truth,
    paced by the agents' done reports (lockstep) or the wall clock (realtime)."""

    def __init__(
        self,
        link: ProcessLink,
        mission: Mission,
        world: World,
        participants: Sequence[str],
        viewer: Viewer,
        truth_log: TruthLog | None = None,
    ) -> None:
        self.link, self.mission, self.world, self.viewer = link, mission, world, viewer
        self.truth_log = truth_log
        self.started_wall_s: float | None = None
        self.open_team = mission.clock.team == "open"
        self.members = set(mission.robot_ids)  # the agents the lockstep clock waits for
        self.left_at: dict[int, int] = {}  # an agent's last report when it was left out
        self.config = mission.clock
        self.tracker = DoneTracker(mission.robot_ids)
        self.presence = link.presence(participants)
        self.bad_reports: dict[str, int] = {}
        self.last_published = -1
        self.gone_since: dict[int, float] = {}  # a member whose token dropped: since when
        # each robot's last frames and the last tick, for a restarted agent's catch-up
        self.kept: dict[int, deque[tuple[int, bytes]]] = {
            p.robot: deque(maxlen=KEPT_STEPS) for p in world.paths
        }
        self.last_tick = ClockTick(0, 0.0).encode()
        self.kept_lock = threading.Lock()
        keys = link.keys
        for path in world.paths:
            link.queryable(keys.camera_missed(path.robot), partial(self._answer_missed, path.robot))
        link.announce(SOURCE)
        link.on_sample(keys.agent_done_all, self._on_done)
        self.clock_pub = link.publisher(keys.clock)
        self.frame_pubs = {p.robot: link.publisher(keys.camera(p.robot)) for p in world.paths}
        self.truth_pubs = {p.robot: link.publisher(keys.truth(p.robot)) for p in world.paths}

    def _answer_missed(self, robot: int, query: zenoh.Query) -> None:
        """On Zenoh's thread: the last tick, then the frames of ``robot`` kept from step
        ``since`` on (a restarted agent runs the steps it missed with them)."""
        since = since_parameter(query)
        if since is None:
            query.reply_err(b"expected ?since=<step>")
            return
        with self.kept_lock:
            frames = [data for step, data in self.kept[robot] if step >= since]
            items = (self.last_tick, *frames)
        query.reply(query.key_expr, Bundle(items).encode())

    def _on_done(self, sample: zenoh.Sample) -> None:
        try:
            report = DoneReport.decode(sample.payload.to_bytes())
        except WireError as exc:
            self._count_bad(exc.reason)
            return
        if not self.tracker.report(report.robot, report.step):
            self._count_bad("unknown_robot")

    def _count_bad(self, reason: str) -> None:
        self.bad_reports[reason] = self.bad_reports.get(reason, 0) + 1

    def wait_for_participants(self) -> None:
        """Block until every expected process is up, so nobody misses step 0."""
        timeout_s = self.config.done_timeout_s
        absent = self.presence.wait(timeout_s, self.link.stop)
        if self.open_team and absent and SHAPER not in absent and not self.link.stop.is_set():
            log.warning("open team: starting without %s", ", ".join(absent))
            self.members = {r for r in self.mission.robot_ids if agent_process(r) not in absent}
            return
        if absent and not self.link.stop.is_set():
            raise SourceError(
                f"no sign of {', '.join(absent)} after {timeout_s:g} s "
                f"(clock.done_timeout_s); is every process of mission "
                f"{self.mission.name!r} running?"
            )

    def run(self) -> None:
        """Every step until the mission's end or a stop; the final tick however it ends."""
        log.info("%s, %d steps, %s", self.mission.name, self.world.steps, self.config.mode)
        self.started_wall_s = time.monotonic()
        pacer = RealtimePacer(
            step_s=self.config.step_s,
            speedup=self.config.realtime_speedup,
            start_wall_s=self.started_wall_s,
        )
        try:
            for step in range(self.world.steps):
                if self.link.stop.is_set():
                    break
                self._publish_step(step)
                if self.config.mode == "lockstep":
                    self._wait_for_agents(step)
                elif not pacer.wait_for(step + 1, self.link.stop):
                    break
        finally:
            self._close()

    def _publish_step(self, step: int) -> None:
        time_s = step * self.config.step_s
        frames = self.world.render(step, time_s)
        # the truth before the tick: whoever reads it at the tick has this step's
        for _, truth in frames:
            self.truth_pubs[truth.robot].put(truth.encode())
            if self.truth_log is not None:
                self.truth_log.add(truth)
        tick = ClockTick(step, time_s).encode()
        encoded = [(frame.robot, frame.encode()) for frame, _ in frames]
        with self.kept_lock:
            self.last_tick = tick
            for robot, data in encoded:
                self.kept[robot].append((step, data))
        self.clock_pub.put(tick)
        self.last_published = step
        for robot, data in encoded:
            self.frame_pubs[robot].put(data)
        # while the agents work on this step (lockstep waits for them next)
        if step == 0:
            self.viewer.log_scene(self.world.scene, downsample=SCENE_DOWNSAMPLE)
        if step % TRUTH_EVERY == 0 or step == self.world.steps - 1:
            log_truth(self.viewer, self.world.paths, step, time_s)

    def _note_gone(self, step: int, waited_s: float) -> None:
        """Say once when a member's token drops (its agent died: it may be restarted, and
        is waited for as long as a silent one) and when it is back."""
        for robot in sorted(self.members):
            alive = self.presence.alive(agent_process(robot))
            if not alive and robot not in self.gone_since:
                self.gone_since[robot] = time.monotonic()
                log.warning(
                    "agent %d is gone at step %d; waiting up to %g s for it to come back",
                    robot,
                    step,
                    waited_s,
                )
            elif alive and robot in self.gone_since:
                del self.gone_since[robot]
                log.info("agent %d is back at step %d", robot, step)

    def _wait_reports(
        self, step: int, waited_s: float, robots: set[int] | None = None
    ) -> list[int]:
        """``DoneTracker.wait`` in slices, saying meanwhile who has gone and come back."""
        deadline = time.monotonic() + waited_s
        while True:
            self._note_gone(step, waited_s)
            left = deadline - time.monotonic()
            missing = self.tracker.wait(step, min(max(left, 0.0), 1.0), self.link.stop, robots)
            if not missing or left <= 1.0 or self.link.stop.is_set():
                return missing

    def _wait_for_agents(self, step: int) -> None:
        """Wait for the agents that take part: members, and any that reported since it
        was last left out (a newcomer, or one back from a stall or a restart); one silent
        for ``SOURCE_WAIT_FACTOR x done_timeout_s`` (gone or not: a gone one may be
        restarting) is left out until it reports again, fixed team or open: the mission
        goes on without it rather than ending for all."""
        for robot in self.mission.robot_ids:
            if robot not in self.members and self.tracker.last_step(robot) > self.left_at.get(
                robot, -1
            ):
                log.info("agent %d takes part from step %d", robot, step)
                self.members.add(robot)
        waited_s = SOURCE_WAIT_FACTOR * self.config.done_timeout_s
        waited = set(self.members)
        for robot in self._wait_reports(step, waited_s, waited):
            log.warning(
                "agent %d did not report step %d within %g s (%g x clock.done_timeout_s); "
                "going on without it",
                robot,
                step,
                waited_s,
                SOURCE_WAIT_FACTOR,
            )
            self.members.discard(robot)
            self.left_at[robot] = self.tracker.last_step(robot)

    def _close(self) -> None:
        """The final tick, after the last published step, so every process can finish."""
        final_step = self.last_published + 1
        step_s = self.config.step_s
        if 0 < final_step < self.world.steps:  # stopped early: the truth up to where it got
            log_truth(self.viewer, self.world.paths, final_step - 1, (final_step - 1) * step_s)
        final = ClockTick(final_step, final_step * step_s, final=True).encode()
        with self.kept_lock:
            self.last_tick = final
        self.clock_pub.put(final)
        if self.truth_log is not None:
            wall_s = time.monotonic() - (self.started_wall_s or time.monotonic())
            # the summary says the run folder is complete: the others write theirs first
            still_up = self.presence.wait_gone(OUTPUTS_WAIT_S)
            if still_up:
                log.warning("still running %g s after the end: %s", OUTPUTS_WAIT_S, still_up)
            ended = final_step == self.world.steps
            self.truth_log.close(
                steps=final_step, wall_s=wall_s, ended=ended, still_running=still_up
            )
        left_out = sorted(set(self.left_at) - self.members)
        if left_out:
            names = ", ".join(f"agent {r} (last report: step {self.left_at[r]})" for r in left_out)
            log.warning("the mission went on without %s", names)
        if self.bad_reports:
            log.warning("malformed done reports by reason: %s", self.bad_reports)
        log.info("closed at step %d", final_step)


def main(
    mission: Mission,
    connection: ConnectionOptions,
    *,
    participants: Sequence[str] | None = None,
    stop: threading.Event | None = None,
    viewer: Viewer | None = None,
    out_dir: Path | None = None,
) -> int:
    """Run the mission clock to its end; 0 when done or stopped by SIGINT/SIGTERM. The
    scene and the robots' true trajectories go to ``viewer`` (display only); with
    ``out_dir``, the truth and the clock's summary are written there (``truth_log``)."""
    world = World.from_mission(mission)
    expected = waited_processes(mission.robot_ids) if participants is None else participants
    truth_log = TruthLog(out_dir, mission) if out_dir is not None else None
    with process_link(connection, mission.name, stop=stop) as link:
        clock = MissionClock(link, mission, world, expected, viewer or NullViewer(), truth_log)
        clock.wait_for_participants()
        clock.run()
    return 0


def log_truth(viewer: Viewer, paths: list[RobotPath], step: int, time_s: float) -> None:
    """Each robot's true trajectory up to ``step`` (robots not started yet: nothing)."""
    viewer.set_step(step, time_s)
    for path in paths:
        flown = min(step - path.start_step + 1, path.frames)
        if flown > 0:
            viewer.log_truth(path.robot, path.xy_px[:flown])
