"""The robot agent as a process: Zenoh in, ``RobotAgent`` in the middle, Zenoh out.

Zenoh callbacks only put samples on a queue; everything else runs in the main thread.
The step protocol (docs/step-protocol.md, the agent's part is step 3): at step k the agent
waits for its frame (if its path has one at k) and, in lockstep, for the shaper's
``BacklogReport(k)`` and the envelopes it announces, bounded by twice
``clock.done_timeout_s`` (so the shaper gives up first); then it handles them, hands its
modem what fits and reports ``DoneReport(k, tx_total)``.
On the final tick it writes its outputs and returns 0. If the source's liveliness token
drops without a final tick (the source was killed or its host vanished), it finishes the
same way, says so in its log and returns 3 (``EXIT_SOURCE_GONE``). A silent peer never
blocks it (only the source and the shaper are waited for), and every bad input is counted
and dropped.
"""

from __future__ import annotations

import ctypes
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from uwmap.common.claim import claim_robot
from uwmap.common.connection import ConnectionOptions
from uwmap.common.errors import EXIT_INTERRUPTED, EXIT_OK, WireError
from uwmap.common.keys import SHAPER, agent_process
from uwmap.common.liveliness import SourceWatch, TokenWatch
from uwmap.common.presence import Presence
from uwmap.common.process import ProcessLink, process_link
from uwmap.common.run_layout import input_log_file, robot_dir
from uwmap.common.wire import (
    BacklogReport,
    CameraFrame,
    ClockTick,
    DoneReport,
    Envelope,
    new_boot_id,
)
from uwmap.mission.model import AGENT_WAIT_FACTOR, Mission
from uwmap.mission.paths import mission_paths
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.build import build_agent, frame_vertex
from uwmap.robot_agent.input_log import (
    Frame,
    InputLog,
    LogContents,
    StepInputs,
    frame_of,
    log_length,
    mission_digest,
    read_log,
    set_aside,
)
from uwmap.robot_agent.outputs import EstimateHistory, write_outputs
from uwmap.robot_agent.resume import (
    Replayed,
    envelope_id,
    missed_steps,
    replay,
    shaper_reply,
    source_reply,
)
from uwmap.robot_agent.view import AgentView
from uwmap.viewer import NullViewer, Viewer

log = logging.getLogger("uwmap.agent")

POLL_S = 0.05
LATE_REPORT_STEPS = 16  # how many steps back a late backlog report is still matched
MISSED_QUERY_S = 10.0  # how long a restarted agent waits for the source's and shaper's word
# glibc keeps the pages of freed C memory (gtsam's re-eliminations and its final batch
# solve, numpy's temporaries) resident until it is told to give them back: the agent does
# every TRIM_EVERY steps and once the outputs are written (docs/results.md)
TRIM_EVERY = 50


def _libc_malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS)."""
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


_MALLOC_TRIM = _libc_malloc_trim()


def release_free_memory() -> bool:
    """Hand the C heap's free pages back to the OS (``malloc_trim(0)``); True if it gave
    any back, False if none or without glibc."""
    return bool(_MALLOC_TRIM(0)) if _MALLOC_TRIM is not None else False


def trim_after_step(step: int) -> bool:
    """After every ``TRIM_EVERY``-th step (49, 99, ...): ``release_free_memory``. True
    if it was its turn and memory went back."""
    return step % TRIM_EVERY == TRIM_EVERY - 1 and release_free_memory()


@dataclass
class StepLoop:
    """Collects one step's inputs and runs the agent when they are complete (no Zenoh)."""

    agent: RobotAgent
    vertex_at: Callable[[int], int | None]
    lockstep: bool
    timeout_s: float
    publish_tx: Callable[[Envelope], None]
    publish_done: Callable[[DoneReport], None]
    # after the done report (so the viewer's work overlaps the others' next step):
    # (step, mission time)
    on_step: Callable[[int, float], None] | None = None
    tick: ClockTick | None = None
    tick_wall: float = 0.0
    frame: CameraFrame | None = None
    backlog: BacklogReport | None = None
    rx: deque[bytes] = field(default_factory=deque)
    done_step: int = -1
    timeouts: int = 0
    finished: bool = False
    # deliveries a backlog report announced after its step had run without it (timed
    # out): they are read with the next step's, not left to shift every later step
    late: int = 0
    read_unreported: dict[int, int] = field(default_factory=dict)  # step -> read, no report
    boot_id: int = 0  # this process's start (DoneReport.boot_id)
    sent: int = 0  # envelopes published by this process (DoneReport.tx_total)
    journal: InputLog | None = None  # every step's inputs, before it runs
    # envelopes a restarted agent got from the shaper's memory: not to be read twice
    skip_rx: set[tuple[int, int]] = field(default_factory=set)

    def bad(self, reason: str) -> None:
        self.agent.state.counters.bad_messages[reason] += 1

    def on_clock(self, data: bytes) -> None:
        tick = ClockTick.decode(data)
        if self.tick is not None and self.done_step < self.tick.step and tick.step > self.tick.step:
            self._run()  # the clock moved on: finish the step with what arrived
        if tick.final:
            self.finished = True
            return
        if tick.step > self.done_step:
            self.tick, self.tick_wall = tick, time.monotonic()

    def on_frame(self, data: bytes) -> None:
        frame = CameraFrame.decode(data)
        if frame.robot != self.agent.state.robot:
            raise WireError("wrong_robot", f"frame of robot {frame.robot}")
        if frame.image.shape != self.agent.frame_shape:
            raise WireError("wrong_frame_size", f"frame {frame.image.shape}")
        if frame.step <= self.done_step or self.vertex_at(frame.step) is None:
            raise WireError("unexpected_frame", f"frame of step {frame.step}")
        self.frame = frame

    def on_backlog(self, data: bytes) -> None:
        report = BacklogReport.decode(data)
        if report.robot != self.agent.state.robot:
            return
        if report.step > self.done_step or not self.lockstep:
            # realtime: a report that came after its step ran (it goes source -> shaper ->
            # agent, the frame source -> agent) is still the newest word on the channels
            self.backlog = report
        elif report.step in self.read_unreported:  # its step ran without it
            self.late += max(0, report.delivered - self.read_unreported.pop(report.step))

    def on_rx(self, data: bytes) -> None:
        if self.skip_rx:
            name = envelope_id(data)
            if name in self.skip_rx:
                self.skip_rx.discard(name)
                return
        self.rx.append(data)

    def poll(self) -> None:
        """Run the current step if everything it waits for is there (or waited too long)."""
        if self.tick is None or self.tick.step <= self.done_step:
            return
        k = self.tick.step
        have_frame = self.vertex_at(k) is None or (self.frame is not None and self.frame.step == k)
        have_link = not self.lockstep or (
            self.backlog is not None
            and self.backlog.step == k
            and len(self.rx) >= self.backlog.delivered + self.late
        )
        if have_frame and have_link:
            self._run()
        elif time.monotonic() - self.tick_wall > self.timeout_s:
            self.timeouts += 1
            self._run()

    def finish(self) -> None:
        """End as on a final tick, without one: the current step runs with what arrived."""
        if self.tick is not None and self.done_step < self.tick.step:
            self._run()
        self.finished = True

    def _run(self) -> None:
        assert self.tick is not None
        k = self.tick.step
        frame = None
        if self.frame is not None and self.frame.step == k:
            frame = frame_of(self.vertex_at(k), self.frame)
        if self.lockstep:
            backlog = self.backlog if self.backlog is not None and self.backlog.step == k else None
        else:  # the newest report not read yet: this step's, or one that came late
            backlog = self.backlog if self.backlog is not None and self.backlog.step <= k else None
            if backlog is not None:
                self.backlog = None
        if backlog is not None and self.lockstep:
            count = backlog.delivered + self.late
        else:  # no report (timed out, or realtime): all that is there
            count = len(self.rx)
            if self.lockstep:
                self.read_unreported[k] = max(0, count - self.late)
                for old in [s for s in self.read_unreported if s < k - LATE_REPORT_STEPS]:
                    del self.read_unreported[old]
        self.late = 0
        received = [self.rx.popleft() for _ in range(min(count, len(self.rx)))]
        self.run_step(k, self.tick.mission_time_s, frame, received, backlog)
        self.frame = None

    def run_step(
        self,
        k: int,
        time_s: float,
        frame: Frame | None,
        received: list[bytes],
        backlog: BacklogReport | None,
    ) -> None:
        """Log step ``k``'s inputs, run it, send what it made and report it done."""
        if self.journal is not None:
            encoded = backlog.encode() if backlog is not None else None
            self.journal.inputs(StepInputs(k, frame, received, encoded))
        sent = self.agent.step(k, frame=frame, received=received, backlog=backlog)
        self.send(k, sent)
        if self.on_step is not None:
            self.on_step(k, time_s)
        self.done_step = max(self.done_step, k)

    def send(self, k: int, envelopes: list[Envelope]) -> None:
        """Hand the modem step ``k``'s envelopes, then report the step done."""
        for envelope in envelopes:
            self.publish_tx(envelope)
        self.sent += len(envelopes)
        robot = self.agent.state.robot
        self.publish_done(DoneReport(robot, k, self.sent, self.boot_id))
        if self.journal is not None:
            self.journal.done(k)


def main(
    mission: Mission,
    robot: int | None,
    out_dir: Path,
    connection: ConnectionOptions,
    *,
    stop: threading.Event | None = None,
    viewer: Viewer | Callable[[int], Viewer] | None = None,
    fresh: bool = False,
) -> int:
    """Run agent ``robot`` until the mission's final tick (returns 0), a signal (130) or
    the source going away without a final tick (its liveliness token dropped: 3); the
    outputs are written in every case, and the live map goes to ``viewer`` (or to the
    viewer it makes for the robot). ``robot`` None: the first robot no other agent has
    (``claim``). If the robot's input log of this mission is in ``out_dir`` (an agent of
    it was killed) it resumes from there, unless ``fresh`` (the log is set aside)."""
    start_steps = {r.id: r.path.start_step for r in mission.robots}
    with process_link(connection, mission.name, stop=stop) as link:
        claimed = robot is None
        if robot is None:
            robot, claim = claim_robot(link.session, link.keys, mission.robot_ids, link.stop)
            for token in claim:
                link.keep(token)
        agent = build_agent(mission, robot)
        if callable(viewer):
            viewer = viewer(robot)  # names the log lines too
        if claimed:
            log.info("took robot %d of mission %s (--robot auto)", robot, mission.name)
        view = AgentView(viewer if viewer is not None else NullViewer(), agent)
        history = EstimateHistory(agent)

        def after_step(k: int, time_s: float) -> None:
            history.after_step(k)
            view.after_step(k, time_s)
            trim_after_step(k)

        contents, journal = _open_log(mission, robot, out_dir, fresh)
        keys = link.keys
        tx = link.publisher(keys.modem_tx(robot))
        done = link.publisher(keys.agent_done(robot))
        loop = StepLoop(
            agent,
            frame_vertex(mission_paths(mission)[robot], agent.last_frame_step),
            lockstep=mission.clock.mode == "lockstep",
            timeout_s=AGENT_WAIT_FACTOR * mission.clock.done_timeout_s,
            publish_tx=lambda e: tx.put(e.encode()),
            publish_done=lambda d: done.put(d.encode()),
            on_step=after_step,
            boot_id=new_boot_id(),
        )
        link.subscribe(keys.clock, "clock")
        link.subscribe(keys.camera(robot), "camera")
        link.subscribe(keys.modem_rx(robot), "rx")
        link.subscribe(keys.modem_backlog(robot), "backlog")
        _wait_for_shaper(link, AGENT_WAIT_FACTOR * mission.clock.done_timeout_s)
        replayed = None
        if contents.steps:  # before the token: the others see it back once it is where it was
            replayed = replay(agent, contents.steps)
            loop.done_step = replayed.last_step
            log.info(
                "replayed %d steps in %.1f s from %s (to step %d)",
                replayed.steps,
                replayed.wall_s,
                journal.path,
                replayed.last_step,
            )
        loop.journal = journal
        link.announce(agent_process(robot))
        source = link.watch_source()
        if replayed is not None:
            _rejoin(link, loop, replayed, mission.clock.step_s)
        view.start()
        peers = link.presence([agent_process(peer) for peer in agent.state.peers])
        source_gone = _run(link, loop, source, peers)
        # stopped by a signal: the outputs so far are still worth keeping
        write_outputs(
            out_dir, agent, start_steps=start_steps, step_s=mission.clock.step_s, history=history
        )
        # the final map needs the estimate and the graph's edges only: the registration
        # cache goes, and the final solve's scratch memory goes back to the OS before the
        # viewer's last refresh adds its own
        agent.state.frontend.drop_prepared()
        release_free_memory()
        if loop.finished:
            journal.end()  # a later start of this command begins afresh
        journal.close()
        log.info(
            "input log: %d fsyncs, %.0f ms in all (%s)",
            journal.fsyncs,
            journal.fsync_s * 1e3,
            journal.path,
        )
    if source_gone:
        step = loop.tick.step if loop.tick is not None else None
        code = source.report(step, robot_dir(out_dir, robot))
    else:
        code = EXIT_OK if loop.finished else EXIT_INTERRUPTED
    view.finish()  # the final solve of write_outputs, on the map
    return code


def _wait_for_shaper(link: ProcessLink, timeout_s: float) -> None:
    """Announce only once the shaper is heard: the source starts the clock when every
    agent is up, and so knows each agent and the shaper reach one another."""
    shaper = TokenWatch(link.session, link.keys.alive(SHAPER))
    try:
        if not shaper.seen.wait(1.0):  # its token, if up, arrives with the history
            log.info("waiting for the shaper")
        deadline = time.monotonic() + timeout_s
        while not shaper.seen.is_set() and not link.stop.is_set():
            if time.monotonic() > deadline:
                log.warning("no sign of the shaper after %.0f s; going on", timeout_s)
                return
            shaper.seen.wait(0.1)
    finally:
        shaper.undeclare()


def _open_log(
    mission: Mission, robot: int, out_dir: Path, fresh: bool
) -> tuple[LogContents, InputLog]:
    """What the robot's input log holds to resume from (nothing if fresh, absent, or of a
    mission that ended), and the log opened to go on writing."""
    path = input_log_file(robot_dir(out_dir, robot))
    digest = mission_digest(mission.model_dump_json(exclude={"output"}))
    contents, keep = LogContents(), None
    if path.exists() and not fresh:
        contents = read_log(path, robot=robot, digest=digest)  # refuses another's log
        if contents.torn_bytes:
            log.warning("input log: cut off a torn last record (%d bytes)", contents.torn_bytes)
        if contents.ended:
            log.info("input log %s is of a mission that ended; starting afresh", path)
            set_aside(path)
            contents = LogContents()
        else:
            keep = log_length(path, contents)
    elif path.exists():
        log.info("--fresh: set the input log aside as %s", set_aside(path))
    return contents, InputLog(path, robot=robot, digest=digest, keep_bytes=keep)


def _ask(link: ProcessLink, key: str, since: int) -> bytes | None:
    """The first good answer of the queryable on ``key`` for the steps from ``since``."""
    for reply in link.session.get(f"{key}?since={since}", timeout=MISSED_QUERY_S):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None


def _rejoin(link: ProcessLink, loop: StepLoop, replayed: Replayed, step_s: float) -> None:
    """After the replay: the logged step that did not finish goes out, then the steps
    missed while down run as catch-up steps, with the frames the source kept and the
    deliveries the shaper kept (asked before anything is sent, so that the mission
    cannot move on meanwhile); the step the clock is on, if its deliveries are still to
    come, is left to the live loop."""
    robot, keys = loop.agent.state.robot, link.keys
    since = loop.done_step + 1
    tick, frames, deliveries = None, {}, {}
    try:
        answer = _ask(link, keys.camera_missed(robot), since)
        if answer is not None:
            tick, frames = source_reply(answer, robot)
        answer = _ask(link, keys.modem_missed(robot), since)
        if answer is not None:
            deliveries = shaper_reply(answer, robot)
    except WireError as exc:
        loop.bad(f"missed:{exc.reason}")
    loop.skip_rx = {envelope_id(e) for _, got in deliveries.values() for e in got}
    if replayed.unfinished is not None:
        log.info("step %d did not finish before the restart: sending its outputs", since - 1)
        loop.send(replayed.unfinished, replayed.unsent)
    if tick is None:
        log.warning("no word from the source on the steps missed; going on live")
        return
    caught = 0
    for missed in missed_steps(loop.done_step, tick, step_s, frames, deliveries):
        if missed.step == tick.step and missed.received is None:
            # the current step: its deliveries are yet to come, the live loop waits
            loop.tick = ClockTick(missed.step, missed.mission_time_s)
            loop.tick_wall = time.monotonic()
            loop.frame = missed.frame
            break
        vertex = loop.vertex_at(missed.step)
        frame = missed.frame_tuple(vertex)
        loop.run_step(
            missed.step, missed.mission_time_s, frame, missed.received or [], missed.backlog
        )
        caught += 1
        if vertex is not None and frame is None:
            log.warning("step %d: its frame was not kept by the source", missed.step)
    if caught:
        with_rx = sum(1 for m in deliveries if m > replayed.last_step)
        log.info("caught up %d missed steps (%d with their deliveries)", caught, with_rx)
    if tick.final:
        loop.finished = True


def _follow_peers(peers: Presence, was: dict[str, bool], step: int) -> None:
    """Log a peer's agent going away and coming back (its liveliness token), once seen."""
    for name in peers.expected:
        alive = peers.alive(name)
        if name in was and was[name] != alive:
            what = "is back" if alive else "is gone (its token dropped); mapping on without it"
            log.info("%s at step %d %s", name.replace("/", " "), step, what)
        if alive or name in was:
            was[name] = alive


def _run(
    link: ProcessLink, loop: StepLoop, source: SourceWatch, peers: Presence | None = None
) -> bool:
    """Feed the step loop until the mission ends or a stop; True if the source went away."""
    seen: dict[str, bool] = {}
    handlers = {
        "clock": loop.on_clock,
        "camera": loop.on_frame,
        "backlog": loop.on_backlog,
        "rx": loop.on_rx,
    }
    while not link.stop.is_set() and not loop.finished:
        sample = link.next_sample(POLL_S)
        if sample is not None:
            kind, _, data = sample
            try:
                handlers[kind](data)
            except WireError as exc:
                loop.bad(f"{kind}:{exc.reason}")
        elif source.went_away():
            # nothing left to handle: a final tick trailing the drop would be in by now
            loop.finish()
            return True
        loop.poll()
        if peers is not None:
            _follow_peers(peers, seen, loop.done_step)
    return False
