"""``uwmap shaper`` as a real process on loopback Zenoh, driven through lockstep ticks
by the test acting as the mission clock and four agents."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from helpers import AliveTokens, PrivateZenoh, UwmapProcesses, subscriptions

from uwmap.common.keys import MissionKeys
from uwmap.common.run_layout import LINK_STATS_FILE, LINK_TOTALS_FILE
from uwmap.common.wire import (
    PRIORITY_BULK,
    PRIORITY_GRAPH,
    BacklogReport,
    ClockTick,
    DoneReport,
    Envelope,
)
from uwmap.link_shaper.stats_wire import StatsReport

pytestmark = pytest.mark.slow


class Inbox:
    """What the shaper published, by kind, filled by Zenoh callbacks."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rx: list[tuple[int, Envelope]] = []
        self.backlogs: dict[tuple[int, int], BacklogReport] = {}
        self.stats: dict[int, StatsReport] = {}

    def on_rx(self, sample) -> None:
        robot = int(str(sample.key_expr).split("/")[-2])
        with self.lock:
            self.rx.append((robot, Envelope.decode(sample.payload.to_bytes())))

    def on_backlog(self, sample) -> None:
        report = BacklogReport.decode(sample.payload.to_bytes())
        with self.lock:
            self.backlogs[(report.robot, report.step)] = report

    def on_stats(self, sample) -> None:
        report = StatsReport.decode(sample.payload.to_bytes())
        with self.lock:
            self.stats[report.step] = report

    def refused(self, reason: str) -> dict[int, int]:
        """Messages refused for ``reason``, by the step whose stats counted them."""
        with self.lock:
            return {
                step: r.msgs
                for step, report in self.stats.items()
                for r in report.refusals
                if r.reason == reason
            }

    def step_done(self, step: int) -> bool:
        with self.lock:
            return all((r, step) in self.backlogs for r in (1, 2, 3, 4)) and step in self.stats


def test_shaper_process_lockstep_deliveries_backlogs_and_the_final_tick(tmp_path: Path) -> None:
    net = PrivateZenoh.on_free_port()
    mission = f"shapertest{net.endpoint.rsplit(':', 1)[1]}"
    keys = MissionKeys(mission)
    inbox = Inbox()
    handlers = {
        keys.modem_rx("*"): inbox.on_rx,
        keys.modem_backlog("*"): inbox.on_backlog,
        keys.modem_stats: inbox.on_stats,
    }
    with (
        net.open() as session,
        subscriptions(session, handlers),
        AliveTokens(session, keys) as alive,
        UwmapProcesses(tmp_path / "logs", common=net.child_args()) as procs,
    ):
        shaper = procs.start(
            "shaper",
            "shaper",
            "--set",
            f"name={mission}",
            "--set",
            "clock.done_timeout_s=3.0",  # long enough under load, short for the dead agent
            "--out",
            str(tmp_path),
        )
        procs.wait_for(lambda: alive.up("shaper"), 30, "the shaper's liveliness token")
        tx = {r: session.declare_publisher(keys.modem_tx(r)) for r in (1, 2, 3, 4)}
        sent = dict.fromkeys((1, 2, 3, 4), 0)

        def send(src: int, dst: int, size: int, priority: int) -> None:
            tx[src].put(Envelope(src, dst, sent[src], priority, bytes(size)).encode())
            sent[src] += 1

        def done(step: int, robots: tuple[int, ...] = (1, 2, 3, 4)) -> None:
            for r in robots:
                session.put(keys.agent_done(r), DoneReport(r, step, sent[r]).encode())

        session.put(keys.clock, ClockTick(0, 0.0).encode())
        procs.wait_for(lambda: inbox.step_done(0), 10, "step 0 reports")

        # Tick 1 goes out before step 0's traffic: the shaper must wait for it.
        session.put(keys.clock, ClockTick(1, 1.0).encode())
        send(1, 2, 92, PRIORITY_GRAPH)
        send(1, 3, 1000, PRIORITY_BULK)
        tx[2].put(b"\x01garbage")  # malformed: refused and counted, still counted as sent
        sent[2] += 1
        session.put(keys.modem_tx(99), Envelope(99, 1, 0, 0, b"x").encode())
        done(0)
        procs.wait_for(lambda: inbox.step_done(1), 10, "step 1 reports")
        assert [(dst, e.src, len(e.payload)) for dst, e in inbox.rx] == [(2, 1, 92)]
        assert inbox.backlogs[(2, 1)].delivered == 1
        queued = {c.peer: c.queued_bytes for c in inbox.backlogs[(1, 1)].channels}
        assert queued == {2: 0, 3: 1000, 4: 0}
        # robot 2's garbage is in its tx count, so step 1 waited for it; robot 99's
        # envelope is in nobody's, and zenoh-python runs each subscriber's callbacks on a
        # thread of its own, so the done reports may overtake it: counted by step 2 (below)
        assert inbox.refused("truncated") == {1: 1}
        assert {r.reason for r in inbox.stats[1].refusals} <= {"truncated", "unknown_src"}

        done(1)
        session.put(keys.clock, ClockTick(2, 2.0).encode())
        procs.wait_for(lambda: inbox.step_done(2), 10, "step 2 reports")
        assert [(dst, len(e.payload)) for dst, e in inbox.rx][1:] == [(3, 1000)]
        assert inbox.backlogs[(3, 2)].delivered == 1
        channel_13 = next(r for r in inbox.stats[2].channels if r.channel == "1-3")
        assert channel_13.sent_bytes == 400 and channel_13.capacity_bytes == 600
        # robot 99's envelope, put before step 0's done reports: refused once, by step 2
        unknown = inbox.refused("unknown_src")
        assert list(unknown.values()) == [1] and set(unknown) <= {1, 2}, unknown

        # Robot 4's agent "dies": the shaper waits its timeout, warns and goes on.
        done(2, (1, 2, 3))
        session.put(keys.clock, ClockTick(3, 3.0).encode())
        procs.wait_for(lambda: inbox.step_done(3), 10, "step 3 reports despite a dead agent")
        # The last step's traffic: the final tick ends the mission, and nobody would read
        # a delivery made at it, so it makes none (the bytes stay in flight at the end).
        delivered_before = len(inbox.rx)
        send(1, 2, 50, PRIORITY_GRAPH)
        done(3, (1, 2, 3))
        session.put(keys.clock, ClockTick(4, 4.0, final=True).encode())
        procs.wait_for(lambda: shaper.poll() is not None, 30, "the shaper's end at the final tick")
        assert len(inbox.rx) == delivered_before
        for pub in tx.values():
            pub.undeclare()
    assert shaper.returncode == 0, procs.logs()
    log = procs.log("shaper")
    assert "uwmap shaper: warning: robot 4 did not report step 2 done" in log, log
    lines = (tmp_path / LINK_STATS_FILE).read_text().splitlines()
    rows = [json.loads(line) for line in lines]
    assert {row["step"] for row in rows} == {0, 1, 2, 3}
    totals = json.loads((tmp_path / LINK_TOTALS_FILE).read_text())
    assert totals["end_to_end"]["delivered_bytes"] == 1092
    assert totals["in_flight_at_end_bytes"] == 50
    assert {r: n["msgs"] for r, n in totals["refusals"].items()} == {
        "truncated": 1,
        "unknown_src": 1,
    }
