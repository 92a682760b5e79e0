"""A restarted agent back where it was: its logged steps replayed, then the steps it
missed while down, from what the source and the shaper kept (no Zenoh here).

Replay runs every logged step through a fresh ``RobotAgent`` (deterministic, so the state
is exactly the one the killed process had) and drops the envelopes it returns: they went
out, and the reliable streams resend whatever a peer did not acknowledge. Only a last
step whose done mark is missing (killed while it ran) is handed back, to be sent now.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from uwmap.common.errors import WireError
from uwmap.common.wire import BacklogReport, Bundle, CameraFrame, ClockTick, Envelope
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.input_log import Frame, StepInputs, frame_of


@dataclass
class Replayed:
    steps: int = 0
    last_step: int = -1  # the last step replayed (-1: none)
    wall_s: float = 0.0
    unsent: list[Envelope] = field(default_factory=list)  # the unfinished step's outputs
    unfinished: int | None = None  # that step, to report done once they are out


def replay(agent: RobotAgent, steps: list[StepInputs]) -> Replayed:
    """Run the logged ``steps`` through ``agent`` (fresh) in order."""
    result = Replayed()
    t = time.perf_counter()
    for inputs in steps:
        backlog = BacklogReport.decode(inputs.backlog) if inputs.backlog else None
        out = agent.step(inputs.step, frame=inputs.frame, received=inputs.received, backlog=backlog)
        result.steps += 1
        result.last_step = inputs.step
        result.unsent, result.unfinished = ([], None) if inputs.done else (out, inputs.step)
    result.wall_s = time.perf_counter() - t
    return result


@dataclass
class MissedStep:
    """A step the agent did not run, as the source and the shaper kept it."""

    step: int
    mission_time_s: float
    frame: CameraFrame | None = None
    backlog: BacklogReport | None = None
    received: list[bytes] | None = None  # None: the shaper kept nothing of it

    def frame_tuple(self, vertex: int | None) -> Frame | None:
        if self.frame is None or vertex is None:
            return None
        return frame_of(vertex, self.frame)


def source_reply(data: bytes, robot: int) -> tuple[ClockTick, dict[int, CameraFrame]]:
    """The source's answer: its last tick, then the frames of ``robot`` it kept."""
    items = Bundle.decode(data).items
    if not items:
        raise WireError("bad_count", "source reply without its tick")
    frames = {}
    for item in items[1:]:
        frame = CameraFrame.decode(item)
        if frame.robot != robot:
            raise WireError("wrong_robot", f"frame of robot {frame.robot}")
        frames[frame.step] = frame
    return ClockTick.decode(items[0]), frames


def shaper_reply(data: bytes, robot: int) -> dict[int, tuple[BacklogReport, list[bytes]]]:
    """The shaper's answer: per step it kept, the backlog report and the envelopes it
    delivered to ``robot``."""
    kept = {}
    for item in Bundle.decode(data).items:
        parts = Bundle.decode(item).items
        if not parts:
            raise WireError("bad_count", "shaper reply step without its backlog report")
        report = BacklogReport.decode(parts[0])
        if report.robot != robot:
            raise WireError("wrong_robot", f"backlog of robot {report.robot}")
        kept[report.step] = (report, list(parts[1:]))
    return kept


def missed_steps(
    after: int,
    tick: ClockTick,
    step_s: float,
    frames: dict[int, CameraFrame],
    deliveries: dict[int, tuple[BacklogReport, list[bytes]]],
) -> list[MissedStep]:
    """Steps ``after + 1`` up to the source's ``tick`` (the final tick's step is none),
    with what was kept of each."""
    last = tick.step - 1 if tick.final else tick.step
    steps = []
    for k in range(after + 1, last + 1):
        missed = MissedStep(k, k * step_s, frames.get(k))
        if k in deliveries:
            missed.backlog, missed.received = deliveries[k]
        steps.append(missed)
    return steps


def envelope_id(data: bytes) -> tuple[int, int] | None:
    """(sender, sequence number) of an encoded envelope, which names it; None if bad."""
    try:
        envelope = Envelope.decode(data)
    except WireError:
        return None
    return envelope.src, envelope.seq
