"""The agent's step loop (no Zenoh): what it reads for each step, in lockstep and realtime."""

from __future__ import annotations

import time
from collections import Counter
from types import SimpleNamespace

from uwmap.common.wire import BacklogReport, ClockTick
from uwmap.robot_agent.process import StepLoop


class FakeAgent:
    """Records how many envelopes each step was given."""

    def __init__(self) -> None:
        self.state = SimpleNamespace(
            robot=1,
            counters=SimpleNamespace(bad_messages=Counter()),
            outbox=SimpleNamespace(tx_total=0),
        )
        self.frame_shape = (8, 8)
        self.read: dict[int, int] = {}
        self.reports: dict[int, int | None] = {}  # step -> the step of the report it read

    def step(self, step, *, frame, received, backlog):
        self.read[step] = len(received)
        self.reports[step] = None if backlog is None else backlog.step
        return []


def _loop(agent: FakeAgent, timeout_s: float, *, lockstep: bool = True) -> StepLoop:
    return StepLoop(
        agent,
        lambda step: None,  # no frames: the link alone decides
        lockstep=lockstep,
        timeout_s=timeout_s,
        publish_tx=lambda envelope: None,
        publish_done=lambda report: None,
    )


def _backlog(step: int, delivered: int) -> bytes:
    return BacklogReport(1, step, delivered, ()).encode()


def test_deliveries_of_a_report_that_came_after_its_step_are_read_with_the_next():
    agent = FakeAgent()
    loop = _loop(agent, timeout_s=0.05)
    loop.on_clock(ClockTick(0, 0.0).encode())
    loop.on_backlog(_backlog(0, 2))
    loop.on_rx(b"a")
    loop.on_rx(b"b")
    loop.poll()
    loop.on_clock(ClockTick(1, 1.0).encode())
    loop.on_rx(b"c")  # one of step 1's three; its report is late
    time.sleep(0.1)
    loop.poll()  # timed out: runs with what is there
    loop.on_backlog(_backlog(1, 3))  # the late report, and the rest of its deliveries
    loop.on_rx(b"d")
    loop.on_rx(b"e")
    loop.on_clock(ClockTick(2, 2.0).encode())
    loop.on_backlog(_backlog(2, 1))
    loop.on_rx(b"f")
    loop.poll()
    assert agent.read == {0: 2, 1: 1, 2: 3}  # step 2 reads its own and the two late ones
    assert not loop.rx and loop.timeouts == 1


def test_in_realtime_a_report_that_came_after_its_step_is_read_with_the_next():
    """In realtime a step runs once its frame is in (here at once: no frames), and the
    shaper's report of that step, a hop longer on its way, mostly comes after: it is
    still the newest word on the channels, and the next step reads it, once (the outbox
    would otherwise keep an old report's queue for good)."""
    agent = FakeAgent()
    loop = _loop(agent, timeout_s=60.0, lockstep=False)
    loop.on_clock(ClockTick(0, 0.0).encode())
    loop.on_backlog(_backlog(0, 0))  # in time
    loop.poll()
    loop.on_clock(ClockTick(1, 1.0).encode())
    loop.poll()  # runs without waiting for its report ...
    loop.on_backlog(_backlog(1, 0))  # ... which comes after
    loop.on_clock(ClockTick(2, 2.0).encode())
    loop.poll()
    loop.on_clock(ClockTick(3, 3.0).encode())
    loop.poll()  # report 2 never came: nothing read twice
    assert agent.reports == {0: 0, 1: None, 2: 1, 3: None}
