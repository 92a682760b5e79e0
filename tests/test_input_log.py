"""The agent's input log (``robot_agent/input_log.py``) and the replay that restores an
agent from it (``robot_agent/resume.py``): round trip, a torn tail cut off, another
mission's log refused, and a replayed agent that is the uninterrupted one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uwmap.common.wire import BacklogReport, Bundle, ChannelBacklog, ClockTick, Envelope
from uwmap.launch.in_process import run_team
from uwmap.mission.random_mission import random_mission
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.build import build_agent
from uwmap.robot_agent.input_log import (
    InputLog,
    InputLogError,
    StepInputs,
    log_length,
    mission_digest,
    read_log,
)
from uwmap.robot_agent.resume import missed_steps, replay, shaper_reply

DIGEST = mission_digest('{"name": "a"}')


def _inputs(step: int, rng: np.random.Generator) -> StepInputs:
    frame = None
    if step % 3:
        image = rng.integers(0, 256, (16, 12), dtype=np.uint8)
        frame = (step, step * 1.0, image, 1.0 + step / 100, math.nan if step % 2 else 0.5)
    backlog = BacklogReport(2, step, 1, (ChannelBacklog(1, 40, 600.0),)).encode()
    received = [Envelope(1, 2, step, 0, bytes([step]) * step).encode() for _ in range(step % 4)]
    return StepInputs(step, frame, received, backlog if step % 2 else None)


def _same(a: StepInputs, b: StepInputs) -> bool:
    if (a.step, a.received, a.backlog) != (b.step, b.received, b.backlog):
        return False
    if a.frame is None or b.frame is None:
        return a.frame is b.frame
    *head_a, image_a, sa, ca = a.frame
    *head_b, image_b, sb, cb = b.frame
    same_compass = ca == cb or (math.isnan(ca) and math.isnan(cb))
    return head_a == head_b and np.array_equal(image_a, image_b) and sa == sb and same_compass


def _write(path, steps, *, done_all: bool = True) -> None:
    journal = InputLog(path, robot=2, digest=DIGEST)
    for inputs in steps:
        journal.inputs(inputs)
        if done_all or inputs is not steps[-1]:
            journal.done(inputs.step)
    journal.close()


def test_round_trip_keeps_every_input_and_the_done_marks(tmp_path):
    rng = np.random.default_rng(1)
    steps = [_inputs(k, rng) for k in range(12)]
    path = tmp_path / "input.log"
    _write(path, steps, done_all=False)
    contents = read_log(path, robot=2, digest=DIGEST)
    assert len(contents.steps) == 12 and contents.torn_bytes == 0 and not contents.ended
    assert all(_same(a, b) for a, b in zip(steps, contents.steps, strict=True))
    assert [s.done for s in contents.steps] == [True] * 11 + [False]


@pytest.mark.parametrize("cut", [1, 7, 100, -1])
def test_a_torn_last_record_is_cut_off_and_the_log_goes_on(tmp_path, cut):
    rng = np.random.default_rng(2)
    steps = [_inputs(k, rng) for k in range(6)]
    path = tmp_path / "input.log"
    _write(path, steps)
    whole = path.read_bytes()
    journal = InputLog(path, robot=2, digest=DIGEST, keep_bytes=len(whole))
    journal.inputs(_inputs(7, rng))  # with a frame: longer than every cut
    journal.close()
    longer = path.read_bytes()
    torn = longer[: len(whole) + (cut if cut > 0 else len(longer) - len(whole) - 1)]
    path.write_bytes(torn)  # killed mid-write
    contents = read_log(path, robot=2, digest=DIGEST)
    assert [s.step for s in contents.steps] == list(range(6))
    assert contents.torn_bytes == len(torn) - len(whole)
    # appending again cuts the tail first: the next record is whole and read back
    journal = InputLog(path, robot=2, digest=DIGEST, keep_bytes=log_length(path, contents))
    journal.inputs(StepInputs(6, None, [], None))
    journal.close()
    assert [s.step for s in read_log(path, robot=2, digest=DIGEST).steps] == list(range(7))


def test_a_flipped_byte_ends_the_log_there(tmp_path):
    rng = np.random.default_rng(3)
    path = tmp_path / "input.log"
    _write(path, [_inputs(k, rng) for k in range(5)])
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF  # inside the last record (the done mark of step 4)
    path.write_bytes(bytes(data))
    contents = read_log(path, robot=2, digest=DIGEST)
    assert len(contents.steps) == 5 and not contents.steps[-1].done and contents.torn_bytes > 0


def test_another_missions_or_robots_log_is_refused_with_a_clear_message(tmp_path):
    path = tmp_path / "input.log"
    _write(path, [_inputs(0, np.random.default_rng(4))])
    with pytest.raises(InputLogError, match="another mission.*--fresh"):
        read_log(path, robot=2, digest=mission_digest('{"name": "b"}'))
    with pytest.raises(InputLogError, match="robot 2"):
        read_log(path, robot=3, digest=DIGEST)
    path.write_bytes(b"not a log at all, but long enough for a header....")
    with pytest.raises(InputLogError, match="not an input log"):
        read_log(path, robot=2, digest=DIGEST)


def test_the_end_mark_says_the_mission_ended(tmp_path):
    path = tmp_path / "input.log"
    journal = InputLog(path, robot=2, digest=DIGEST)
    journal.end()
    journal.close()
    assert read_log(path, robot=2, digest=DIGEST).ended


def test_missed_steps_take_what_the_source_and_the_shaper_kept():
    report = BacklogReport(2, 11, 1, ())
    envelope = Envelope(1, 2, 5, 0, b"x").encode()
    answer = Bundle((Bundle((report.encode(), envelope)).encode(),)).encode()
    kept = shaper_reply(answer, 2)
    steps = missed_steps(9, ClockTick(12, 12.0), 1.0, {}, kept)
    assert [s.step for s in steps] == [10, 11, 12]
    assert steps[1].received == [envelope] and steps[1].backlog == report
    assert steps[0].received is None and steps[2].received is None
    assert [s.step for s in missed_steps(9, ClockTick(12, 12.0, final=True), 1.0, {}, {})] == [
        10,
        11,
    ]


def test_replay_of_the_log_restores_the_agent_exactly(tmp_path):
    """Robot 1's inputs logged in an in-process team run; a fresh agent replays them and
    holds the same graph, estimates, outbox and counters as the one that ran."""
    mission = random_mission(7, robots=3, scene_size_px=(1024, 768), max_frames=30)
    path = tmp_path / "input.log"
    journal = InputLog(path, robot=1, digest=DIGEST)
    original_step = RobotAgent.step

    def logging_step(self, step, *, frame, received, backlog):
        if self.state.robot == 1:
            received = list(received)
            encoded = backlog.encode() if backlog is not None else None
            journal.inputs(StepInputs(step, frame, received, encoded))
        out = original_step(self, step, frame=frame, received=received, backlog=backlog)
        if self.state.robot == 1:
            journal.done(step)
        return out

    RobotAgent.step = logging_step
    try:
        run = run_team(mission)
    finally:
        RobotAgent.step = original_step
    journal.close()
    ran = run.agents[1]
    contents = read_log(path, robot=1, digest=DIGEST)
    assert len(contents.steps) == run.steps
    fresh = build_agent(mission, 1)
    replayed = replay(fresh, contents.steps)
    assert replayed.steps == run.steps and replayed.unfinished is None
    a, b = ran.state, fresh.state
    assert set(a.graph.accepted) == set(b.graph.accepted) and a.graph.accepted
    assert sum(a.counters.found_edges.values()) > 0
    assert a.counters.found_edges == b.counters.found_edges
    assert set(a.graph.vertices()) == set(b.graph.vertices())
    for ref in a.graph.vertices():
        assert np.allclose(a.graph.estimate(ref), b.graph.estimate(ref), atol=1e-9)
    assert a.outbox.tx_total == b.outbox.tx_total
    assert a.received_edges == b.received_edges and a.sent_images == b.sent_images
