"""The mosaic_source process: flies the robots, publishes the clock, the frames and the truth
(docs/step-protocol.md, steps 1 and 4).

Before step 0 it waits for the mission's other processes (their liveliness tokens
``alive/agent/<robot>`` and ``alive/shaper``) so nobody misses the first tick. Then, each
step k: ``ClockTick(k)`` on ``clock``, every flying robot's ``CameraFrame`` on
``camera/<robot>`` and its ``TruthPose`` on ``truth/<robot>``; in lockstep it waits for every
agent's ``DoneReport(robot, k)``, in realtime for the wall-clock slot of step k+1. After the
last step, ``ClockTick(K, final=True)``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh

from uwmap.common.errors import UwmapError, WireError
from uwmap.common.keys import MissionKeys
from uwmap.common.mission import SOURCE_WAIT_FACTOR, Mission
from uwmap.common.session import (
    ConnectionOptions,
    declare_lossless_publisher,
    open_session,
    stop_on_signals,
)
from uwmap.common.viewer import NullViewer, Viewer
from uwmap.common.wire import CameraFrame, ClockTick, DoneReport, TruthPose
from uwmap.mosaic_source.camera import Camera, camera_from_config
from uwmap.mosaic_source.clock import DoneTracker, Presence, RealtimePacer
from uwmap.mosaic_source.paths import RobotPath, mission_steps, team_paths
from uwmap.mosaic_source.scene_cache import scene_from_config

SCENE_DOWNSAMPLE = 4  # the backdrop: 1104 x 828 px for the default scene
TRUTH_EVERY = 10  # steps between truth trajectory logs (and at the end)


class SourceError(UwmapError):
    """The mission clock cannot go on; the message names who is missing."""


def default_participants(mission: Mission) -> list[str]:
    """The processes the source waits for before step 0: every agent and the shaper."""
    return [f"agent/{robot}" for robot in mission.robot_ids] + ["shaper"]


def main(
    mission: Mission,
    connection: ConnectionOptions,
    *,
    participants: Sequence[str] | None = None,
    stop: threading.Event | None = None,
    viewer: Viewer | None = None,
) -> int:
    """Run the mission clock to its end; 0 when done or stopped by SIGINT/SIGTERM. The
    scene and the robots' true trajectories go to ``viewer`` (display only)."""
    viewer = viewer if viewer is not None else NullViewer()
    scene = scene_from_config(mission.scene, frame_px=mission.camera.frame_px)
    paths = team_paths(
        mission.robots,
        width_px=scene.shape[1],
        height_px=scene.shape[0],
        frame_px=mission.camera.frame_px,
    )
    camera = camera_from_config(mission.camera)
    steps = mission_steps(paths, mission.clock.max_steps)
    stop = stop_on_signals() if stop is None else stop
    keys = MissionKeys(mission.name)
    clock = mission.clock
    tracker = DoneTracker(mission.robot_ids)
    presence = Presence(default_participants(mission) if participants is None else participants)
    bad_reports: dict[str, int] = {}
    alive_prefix = keys.alive("")

    def on_done(sample: zenoh.Sample) -> None:
        try:
            report = DoneReport.decode(sample.payload.to_bytes())
        except WireError as exc:
            bad_reports[exc.reason] = bad_reports.get(exc.reason, 0) + 1
            return
        if not tracker.report(report.robot, report.step):
            bad_reports["unknown_robot"] = bad_reports.get("unknown_robot", 0) + 1

    def on_alive(sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).removeprefix(alive_prefix)
        presence.update(name, sample.kind == zenoh.SampleKind.PUT)

    with open_session(connection) as session:
        # keep every declaration referenced: dropping one undeclares it
        token = session.liveliness().declare_token(keys.alive("source"))
        done_sub = session.declare_subscriber(keys.agent_done_all, on_done)
        alive_sub = session.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True)
        clock_pub = declare_lossless_publisher(session, keys.clock)
        frame_pubs = {
            p.robot: declare_lossless_publisher(session, keys.camera(p.robot)) for p in paths
        }
        truth_pubs = {
            p.robot: declare_lossless_publisher(session, keys.truth(p.robot)) for p in paths
        }

        absent = presence.wait(clock.done_timeout_s, stop)
        if absent and not stop.is_set():
            raise SourceError(
                f"no sign of {', '.join(absent)} after {clock.done_timeout_s:g} s "
                f"(clock.done_timeout_s); is every process of mission {mission.name!r} running?"
            )
        print(f"source: {mission.name}, {steps} steps, {clock.mode}", file=sys.stderr)
        pacer = RealtimePacer(
            step_s=clock.step_s, speedup=clock.realtime_speedup, start_wall_s=time.monotonic()
        )
        step = 0
        last_published = -1
        try:
            while step < steps and not stop.is_set():
                time_s = step * clock.step_s
                frames = _render_step(scene, paths, camera, step, time_s)
                # the truth before the tick: whoever reads it at the tick has this step's
                for _, truth in frames:
                    truth_pubs[truth.robot].put(truth.encode())
                clock_pub.put(ClockTick(step, time_s).encode())
                last_published = step
                for frame, _ in frames:
                    frame_pubs[frame.robot].put(frame.encode())
                # while the agents work on this step (lockstep waits for them next)
                if step == 0:
                    viewer.log_scene(scene, downsample=SCENE_DOWNSAMPLE)
                if step % TRUTH_EVERY == 0 or step == steps - 1:
                    log_truth(viewer, paths, step, time_s)
                if clock.mode == "lockstep":
                    waited_s = SOURCE_WAIT_FACTOR * clock.done_timeout_s
                    missing = tracker.wait(step, waited_s, stop)
                    if missing and not stop.is_set():
                        names = ", ".join(f"agent {robot}" for robot in missing)
                        raise SourceError(
                            f"lockstep: no done report for step {step} from {names} within "
                            f"{waited_s:g} s ({SOURCE_WAIT_FACTOR:g} x clock.done_timeout_s)"
                        )
                elif not pacer.wait_for(step + 1, stop):
                    break
                step += 1
        finally:
            # closed however it ends (also on an error), so every process can finish its
            # work; the final tick comes after the last published step
            final_step = last_published + 1
            if 0 < final_step < steps:  # stopped early: the truth up to where it got
                log_truth(viewer, paths, final_step - 1, (final_step - 1) * clock.step_s)
            clock_pub.put(ClockTick(final_step, final_step * clock.step_s, final=True).encode())
        step = final_step
        if bad_reports:
            print(f"source: malformed done reports by reason: {bad_reports}", file=sys.stderr)
        print(f"source: closed at step {step}", file=sys.stderr)
        del token, done_sub, alive_sub
    return 0


def log_truth(viewer: Viewer, paths: list[RobotPath], step: int, time_s: float) -> None:
    """Each robot's true trajectory up to ``step`` (robots not started yet: nothing)."""
    viewer.set_step(step, time_s)
    for path in paths:
        flown = min(step - path.start_step + 1, path.frames)
        if flown > 0:
            viewer.log_truth(path.robot, path.xy_px[:flown])


def _render_step(
    scene: np.ndarray, paths: list[RobotPath], camera: Camera, step: int, time_s: float
) -> list[tuple[CameraFrame, TruthPose]]:
    """Every flying robot's frame and truth at ``step``."""
    out = []
    for path in paths:
        vertex = path.vertex_at(step)
        if vertex is None:
            continue
        pose = path.pose(vertex)
        image = camera.render(scene, pose, robot=path.robot, step=step)
        truth = TruthPose(
            path.robot, step, vertex, pose.x_px, pose.y_px, pose.heading_rad, pose.scale
        )
        out.append((CameraFrame(path.robot, step, time_s, image), truth))
    return out
