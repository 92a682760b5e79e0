"""The link shaper process: Zenoh in, the pure LinkShaper in one thread, Zenoh out.

Subscriber callbacks only put raw samples on a queue; the main loop decodes, shapes and
publishes, so all shaping happens in one thread. In lockstep a tick waits at the
StepGate (bounded by ``clock.done_timeout_s``) before the shaper advances to it. If the
source's liveliness token drops before its final tick came (the source was killed or its
host vanished), the shaper stops waiting, writes its accounting and returns 3.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from functools import partial
from pathlib import Path

import zenoh

from uwmap.common.connection import ConnectionOptions
from uwmap.common.errors import EXIT_OK, WireError
from uwmap.common.keys import SHAPER, agent_process
from uwmap.common.liveliness import SourceWatch
from uwmap.common.process import ProcessLink, process_link
from uwmap.common.wire import (
    KEPT_STEPS,
    Bundle,
    ClockTick,
    DoneReport,
    TruthPose,
    since_parameter,
)
from uwmap.link_shaper.accounting import KIND_PAIR
from uwmap.link_shaper.factory import shaper_from_link_config
from uwmap.link_shaper.gate import StepGate
from uwmap.link_shaper.output import write_accounting
from uwmap.link_shaper.shaper import LinkShaper
from uwmap.link_shaper.stats_wire import StatsReport
from uwmap.mission.model import Mission
from uwmap.viewer import NullViewer, Viewer

log = logging.getLogger("uwmap.link_shaper")
_POLL_S = 0.05  # how often the loop looks at the stop flag and the gate's timeout
_DRAIN = 4096  # samples handled between looks at the pending ticks


def log_stats(viewer: Viewer, report: StatsReport) -> None:
    """One step of the link in the viewer: airtime against capacity and the queue of every
    robot-to-robot channel, and an event for what was refused, dropped or lost."""
    viewer.set_step(report.step, report.mission_time_s)
    for row in report.channels:
        if row.kind == KIND_PAIR:  # the shared and unrouted rows are no channel between two
            viewer.log_link((row.a, row.b), row.sent_bytes, row.capacity_bytes, row.queued_bytes)
        for outcome in ("dropped", "lost"):
            msgs = getattr(row, f"{outcome}_msgs")
            if msgs:
                viewer.log_event(
                    f"link {row.channel}: {msgs} message(s) {outcome} "
                    f"({getattr(row, f'{outcome}_bytes')} B)",
                    "WARN",
                )
    for refusal in report.refusals:
        viewer.log_event(
            f"link: {refusal.msgs} message(s) refused ({refusal.bytes} B): {refusal.reason}",
            "WARN",
        )


class _Loop:
    """The main loop's state: pending ticks, the gate, what has been published."""

    def __init__(
        self, mission: Mission, link: ProcessLink, shaper: LinkShaper, viewer: Viewer
    ) -> None:
        self.viewer = viewer
        self.keys = link.keys
        self.lockstep = mission.clock.mode == "lockstep"
        self.timeout_s = mission.clock.done_timeout_s
        self.shaper = shaper
        self.gate = StepGate(shaper.topology.robots, open_team=mission.clock.team == "open")
        self.presence = link.presence()  # whose agents are up (an open team's members)
        self.pending: deque[tuple[ClockTick, float]] = deque()  # tick, wall time it came
        self.last_step: int | None = None
        self.finished = False
        self.reports: list[StatsReport] = []
        self.bad_control: dict[str, int] = {}
        robots = shaper.topology.robots
        publish = link.publisher  # lossless: never let Zenoh drop what we account for
        self.rx = {r: publish(self.keys.modem_rx(r)) for r in robots}
        self.backlog = {r: publish(self.keys.modem_backlog(r)) for r in robots}
        self.stats = publish(self.keys.modem_stats)
        # each robot's last deliveries, for its agent if it restarts (``answer_missed``)
        self.kept = {r: deque(maxlen=KEPT_STEPS) for r in robots}
        self.kept_lock = threading.Lock()

    def answer_missed(self, robot: int, query: zenoh.Query) -> None:
        """On Zenoh's thread: the steps from ``since`` that the shaper still keeps of what
        it delivered to ``robot``, each as Bundle(backlog report, envelopes...)."""
        since = since_parameter(query)
        if since is None:
            query.reply_err(b"expected ?since=<step>")
            return
        with self.kept_lock:
            steps = [Bundle(items).encode() for step, items in self.kept[robot] if step >= since]
        query.reply(query.key_expr, Bundle(tuple(steps)).encode())

    def handle(self, kind: str, key: str, data: bytes) -> None:
        """One sample from a subscriber."""
        try:
            if kind == "tx":
                robot = self.keys.robot_of(key)
                self.gate.on_envelope(robot)
                self.shaper.offer(robot, data)
            elif kind == "done":
                report = DoneReport.decode(data)
                self.gate.on_done(report.robot, report.step, report.tx_total, report.boot_id)
            elif kind == "clock":
                self.pending.append((ClockTick.decode(data), time.monotonic()))
            elif kind == "truth":
                pose = TruthPose.decode(data)
                self.shaper.set_position(pose.robot, pose.x_px, pose.y_px)
        except WireError as exc:
            self.bad_control[f"{kind}:{exc.reason}"] = (
                self.bad_control.get(f"{kind}:{exc.reason}", 0) + 1
            )

    def run_ready_ticks(self) -> None:
        """Process every pending tick whose wait is over."""
        while self.pending and not self.finished:
            tick, since = self.pending[0]
            if self.lockstep:
                missing = self.gate.missing(tick.step)
                if missing:
                    if time.monotonic() - since < self.timeout_s:
                        return
                    for m in missing:
                        log.warning(
                            "%s within %.0f s; going on without it",
                            m.describe(tick.step),
                            self.timeout_s,
                        )
                    self.gate.give_up([m.robot for m in missing], tick.step)
            self.pending.popleft()
            self._process(tick)

    def final_pending(self) -> bool:
        """Whether the final tick has come (it may still wait at the gate)."""
        return any(tick.final for tick, _ in self.pending)

    def heard_step(self) -> int | None:
        """The last step the clock announced (pending or processed)."""
        return self.pending[-1][0].step if self.pending else self.last_step

    def _process(self, tick: ClockTick) -> None:
        stale = self.last_step is not None and tick.step <= self.last_step
        if stale and not tick.final:
            return  # a repeated tick: already done
        if tick.final:  # no step follows: what is on its way stays there, read by nobody
            self.finished = True
            return
        output = self.shaper.advance(tick.step, tick.mission_time_s)
        delivered: dict[int, list[bytes]] = {}
        for dst, envelope in output.deliveries:
            self.rx[dst].put(envelope)
            delivered.setdefault(dst, []).append(bytes(envelope))
        for report in output.backlogs:
            encoded = report.encode()
            self.backlog[report.robot].put(encoded)
            with self.kept_lock:
                items = (encoded, *delivered.get(report.robot, ()))
                self.kept[report.robot].append((tick.step, items))
        assert output.stats is not None
        self.stats.put(output.stats.encode())
        self.reports.append(output.stats)
        log_stats(self.viewer, output.stats)
        alive = None  # who is up matters to the gate at the first tick only
        if self.last_step is None:
            robots = self.shaper.topology.robots
            alive = {r for r in robots if self.presence.alive(agent_process(r))}
        self.gate.processed(tick.step, alive)
        self.last_step = tick.step
        self.finished = tick.final


def main(
    mission: Mission,
    connection: ConnectionOptions,
    out_dir: Path | None = None,
    *,
    stop: threading.Event | None = None,
    viewer: Viewer | None = None,
) -> int:
    """Shape the mission's robot-to-robot traffic until the final tick or SIGINT/SIGTERM
    (returns 0), or until the source goes away without a final tick (its liveliness token
    dropped: returns 3); then write the accounting into ``out_dir`` (if given). Each
    step's link use goes to ``viewer``."""
    viewer = viewer if viewer is not None else NullViewer()
    shaper = shaper_from_link_config(mission.link, mission.robot_ids, mission.clock.step_s)
    with process_link(connection, mission.name, stop=stop) as link:
        loop = _Loop(mission, link, shaper, viewer)
        keys = link.keys
        link.subscribe(keys.clock, "clock")
        link.subscribe(keys.modem_tx_all, "tx")
        link.subscribe(keys.agent_done_all, "done")
        for robot in shaper.topology.robots:
            link.queryable(keys.modem_missed(robot), partial(loop.answer_missed, robot))
        if mission.link.propagation_delay:
            for robot in mission.robot_ids:
                link.subscribe(keys.truth(robot), "truth")
        link.announce(SHAPER)
        source = link.watch_source()
        source_gone = _run(link, loop, source)
        if out_dir is not None:  # before the token drops: the source waits for it
            write_accounting(out_dir, loop.reports, shaper.totals, shaper.queued_bytes())
    if loop.bad_control:
        log.warning("ignored malformed control messages: %s", loop.bad_control)
    if source_gone:
        return source.report(loop.heard_step(), out_dir)
    return EXIT_OK


def _run(link: ProcessLink, loop: _Loop, source: SourceWatch) -> bool:
    """Handle samples and ticks until the end; True if the source went away."""
    while not link.stop.is_set() and not loop.finished:
        drained = True  # the inbox ran empty (else: more than _DRAIN samples waited)
        sample = link.next_sample(_POLL_S)
        if sample is not None:
            loop.handle(*sample)
            for _ in range(_DRAIN):  # take what is there before looking at the ticks
                sample = link.next_sample(0)
                if sample is None:
                    break
                loop.handle(*sample)
            else:
                drained = False
        loop.run_ready_ticks()
        # nothing left to handle: a final tick trailing the drop would be in by now
        if drained and not loop.final_pending() and source.went_away():
            return True
    return False
