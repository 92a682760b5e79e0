"""Run one mission: every process on its own, watched to the end, then evaluated.

The launcher opens a Zenoh session listening on a free loopback port; every child
connects to it with multicast scouting off, so two runs on one machine never meet. With
access control (the default) that session is a router holding the run's ACL and password
dictionary, and each child joins it as a client with credentials of its own (a file in
``<run>/access/``, mode 0600, deleted at the end; ``common/access.py``); without, all are
peers.
It follows the clock and the link's statistics to show progress, starts a dead agent
again, goes on without one that dies for good (the clock does too), stops every child
when the source, the shaper or (before the start) an agent fails, and on success
evaluates the maps and writes the run folder.
"""

from __future__ import annotations

import queue
import secrets
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from uwmap.common.access import (
    SHAPER_USER,
    SOURCE_USER,
    AccessFolder,
    agent_user,
    prepare_access,
    write_private,
)
from uwmap.common.connection import ConnectionOptions, free_tcp_port
from uwmap.common.errors import EXIT_USAGE, UsageError, UwmapError, WaitTimeout, WireError
from uwmap.common.keys import MissionKeys, waited_processes
from uwmap.common.run_layout import access_dir, input_log_file, logs_dir, mission_file, robot_dir
from uwmap.common.session import open_session
from uwmap.common.wire import ClockTick
from uwmap.launch.children import ProcessGroup, uwmap_argv
from uwmap.launch.progress import ProgressLine
from uwmap.link_shaper.stats_wire import StatsReport
from uwmap.mission.loading import mission_to_toml
from uwmap.mission.model import Mission
from uwmap.mission.paths import clock_steps, mission_paths
from uwmap.robot_agent.input_log import set_aside

STARTUP_TIMEOUT_S = 60.0
SHUTDOWN_TIMEOUT_S = 120.0  # after the mission's end, or after the last child's work
SHUTDOWN_LIMIT_S = 1800.0  # at most, however busy: 16 agents on 2 cores wrote for over 120 s
BUSY_SAMPLE_S = 5.0  # children's CPU time sampled this often while they finish
# ... and while they used this much together since the last sample, they still work (not
# each: 32 agents on 2 cores get 0.3 s each in 5 s)
BUSY_CPU_S = 0.5
AGENT_RESTARTS = 3  # a dead agent is started again this often, then the team goes on
RESTART_DELAY_S = 1.0  # before starting it again (the lockstep clock waits for it meanwhile)


def mission_for_strategy(mission: Mission, strategy: str | None) -> Mission:
    """The mission with ``strategy`` applied; ``full`` runs on an unlimited link (the
    seed's Full Comms baseline), still accounting every byte against capacity."""
    if strategy is None:
        return mission
    data = mission.model_dump()
    data["strategy"]["name"] = strategy
    data["link"]["unlimited"] = strategy == "full"
    return Mission.model_validate(data)


def default_out_dir(label: str, root: Path = Path("runs")) -> Path:
    """``runs/<timestamp>-<label>/``, unique even for runs started in one second."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    candidate = root / f"{stamp}-{label}"
    suffix = 1
    while candidate.exists():
        suffix += 1
        candidate = root / f"{stamp}-{label}-{suffix}"
    return candidate


def out_dir_for(mission: Mission, given: Path | None, *, label: str) -> Path:
    """Where a run writes: ``--out`` if given, else the mission's ``output.dir``, else
    ``runs/<timestamp>-<label>/``."""
    if given is not None:
        return given
    if mission.output.dir:
        return Path(mission.output.dir).expanduser()
    return default_out_dir(label)


TEAM_KEY_FILE = "team.key"
AGENT_CHILD_PREFIX = "agent_"  # an agent's child name: agent_<robot>


def _with_team_key(mission: Mission, out_dir: Path) -> tuple[Mission, Path | None]:
    """The mission with a team key of its own in the run folder (0600, deleted when the
    run ends), when its link is authenticated and it names no key; and that key's path."""
    if not mission.link.authenticate or mission.link.team_key_file:
        return mission, None
    folder = access_dir(out_dir)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = (folder / TEAM_KEY_FILE).resolve()
    write_private(path, secrets.token_hex(32))  # its 64 characters are the key's bytes
    link = mission.link.model_copy(update={"team_key_file": str(path)})
    return mission.model_copy(update={"link": link}), path


def run_processes(
    mission: Mission,
    out_dir: Path,
    *,
    viewer_args: list[str] | None = None,
    recording_dir: Path | None = None,
    show_progress: bool = True,
    access_control: bool = True,
    restart_delay_s: float = RESTART_DELAY_S,
    agent_restarts: int = AGENT_RESTARTS,
) -> None:
    """Start source, shaper and one agent per robot, each writing into ``out_dir``, and
    wait for the mission to end. A failing source or shaper (or an agent before the
    start) stops the others and raises UwmapError after printing its last log lines; an
    agent that dies during the mission is started again, then left out. Every child gets
    ``viewer_args`` and, with a ``recording_dir``, writes its part of the Rerun recording
    to ``<dir>/<child>.rrd``. With ``access_control`` each child may say only what its
    part needs (see the module)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for robot in mission.robot_ids:  # an earlier run's: this run's agents start afresh
        set_aside(input_log_file(robot_dir(out_dir, robot)))
    mission, team_key = _with_team_key(mission, out_dir)
    mission_path = mission_file(out_dir)
    mission_path.write_text(mission_to_toml(mission), encoding="utf-8")
    keys = MissionKeys(mission.name)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    access = None
    if access_control:
        access = prepare_access(access_dir(out_dir), keys, mission.robot_ids)
    hub = launcher_connection(endpoint, access)
    group = ProcessGroup(logs_dir(out_dir))
    group.restart_delay_s = restart_delay_s
    group.agent_restarts = agent_restarts
    children = _Children(
        group,
        common=["--mission", str(mission_path), *(viewer_args or [])],
        recording_dir=recording_dir,
        endpoint=endpoint,
        access=access,
    )
    record = MissionRecord(keys)
    steps = clock_steps(mission, list(mission_paths(mission).values()))
    progress = ProgressLine(steps, f"{mission.name}/{mission.strategy.name}")
    try:
        with open_session(hub) as session:
            subscribers = record.subscribe(session)
            try:
                children.start_shaper_and_agents(mission, out_dir)
                _wait_for_startup(children.group, record, mission.robot_ids)
                children.start("source", "source", "--out", str(out_dir), user=SOURCE_USER)
                line = progress if show_progress else None
                _follow_mission(children.group, record, line)
                _wait_for_exit(children.group)
                record.drain(timeout_s=0.0)
            except BaseException:
                children.group.stop()
                raise
            finally:
                if show_progress:
                    progress.finish()
                del subscribers
    finally:
        if access is not None:
            access.remove_secrets()
        if team_key is not None:
            team_key.unlink(missing_ok=True)


def launcher_connection(endpoint: str, access: AccessFolder | None) -> ConnectionOptions:
    """The launcher's session: listening on ``endpoint``; with ``access``, a router that
    authenticates every child and enforces the ACL."""
    if access is None:
        return ConnectionOptions(mode="peer", listen=(endpoint,), multicast_scouting=False)
    return ConnectionOptions(
        mode="router",
        listen=(endpoint,),
        multicast_scouting=False,
        config=access.router_settings(),
    )


# Zenoh's shared memory, on by default, gives every process that publishes more than 3 kB
# at a time a 16 MB pool, and every process it reaches maps that pool: an agent ended with
# 17-34 MB of pools resident for frames of 16 kB and envelopes of a few, which the loopback
# copies for less than a pool costs (bench/soak.py)
CHILD_ZENOH_CONFIG = (("transport/shared_memory/enabled", "false"),)


def child_connection(endpoint: str, access: AccessFolder | None, user: str) -> ConnectionOptions:
    """A child's connection to the launcher's session. With ``access``, a client with the
    credentials of ``user`` (a client talks only through the router, so every message it
    sends or gets passes the ACL); else a peer listening on a port of its own. Neither
    uses Zenoh's shared memory (``CHILD_ZENOH_CONFIG``)."""
    if access is None:
        return ConnectionOptions(
            mode="peer",
            connect=(endpoint,),
            listen=("tcp/127.0.0.1:0",),
            multicast_scouting=False,
            config=CHILD_ZENOH_CONFIG,
        )
    return ConnectionOptions(
        mode="client",
        connect=(endpoint,),
        multicast_scouting=False,
        config=CHILD_ZENOH_CONFIG,
        config_file=str(access.credentials(user).resolve()),
    )


@dataclass
class _Children:
    """Starts the mission's processes with the flags they all share."""

    group: ProcessGroup
    common: list[str]
    recording_dir: Path | None
    endpoint: str
    access: AccessFolder | None

    def start(self, name: str, command: str, *args: str, user: str) -> None:
        save = []  # the child's part of the recording: <name>.rrd in the run folder
        if self.recording_dir is not None:
            save = ["--viewer-save-dir", str(self.recording_dir)]
        connection = child_connection(self.endpoint, self.access, user).to_args()
        self.group.start(name, uwmap_argv(command, *self.common, *connection, *save, *args))

    def start_shaper_and_agents(self, mission: Mission, out_dir: Path) -> None:
        self.start("shaper", "shaper", "--out", str(out_dir), user=SHAPER_USER)
        for robot in mission.robot_ids:
            self.start(
                f"{AGENT_CHILD_PREFIX}{robot}",
                "agent",
                "--robot",
                str(robot),
                "--out",
                str(out_dir),
                user=agent_user(robot),
            )


def _wait_for_startup(group: ProcessGroup, record: MissionRecord, robots: list[int]) -> None:
    """Until the shaper and every agent have declared their liveliness tokens."""
    wanted = set(waited_processes(robots))
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while not wanted <= record.alive:
        _check_children(group)
        if time.monotonic() > deadline:
            missing = ", ".join(sorted(wanted - record.alive))
            raise WaitTimeout(f"processes did not come up in {STARTUP_TIMEOUT_S:.0f} s: {missing}")
        record.drain(timeout_s=0.05)


def _follow_mission(
    group: ProcessGroup,
    record: MissionRecord,
    progress: ProgressLine | None,
) -> ClockTick | None:
    """Until the final tick (or the source ended without one); the last tick heard."""
    last_tick: ClockTick | None = None
    source = next(child for child in group.children if child.name == "source")
    while True:
        _check_children(group, started=True)
        for tick in record.drain(timeout_s=0.1):
            last_tick = tick
            if progress is not None:
                progress.update(tick.step, tick.mission_time_s, record.link_bytes)
        if last_tick is not None and last_tick.final:
            return last_tick
        if source.returncode == 0:  # ended before we heard its final tick: it may trail
            return next(reversed(record.drain(timeout_s=1.0)), last_tick)


def _wait_for_exit(group: ProcessGroup) -> None:
    """Until every child has exited after the mission's end. Writing the outputs takes a
    large team sharing few cores minutes, so the wait goes on while the children still
    work (their CPU time, summed, grows by ``BUSY_CPU_S`` a sample), up to
    ``SHUTDOWN_LIMIT_S``; once they have not for ``SHUTDOWN_TIMEOUT_S`` the ones left are
    stuck."""
    names = {child.name for child in group.children}
    start = time.monotonic()
    deadline = start + SHUTDOWN_TIMEOUT_S
    used = _cpu_seconds(group)
    while not group.wait(names, min(max(deadline - time.monotonic(), 0.0), BUSY_SAMPLE_S)):
        _check_children(group, started=True)  # a failure raises, or is excused
        now, before, used = time.monotonic(), used, _cpu_seconds(group)
        if sum(used[name] - before.get(name, used[name]) for name in used) >= BUSY_CPU_S:
            deadline = min(max(deadline, now + SHUTDOWN_TIMEOUT_S), start + SHUTDOWN_LIMIT_S)
        if now < deadline:
            continue
        stuck = ", ".join(child.name for child in group.running())
        why = (
            "the longest a run waits"
            if deadline >= start + SHUTDOWN_LIMIT_S
            else f"the last {SHUTDOWN_TIMEOUT_S:.0f} s without work"
        )
        raise WaitTimeout(
            f"processes did not finish within {now - start:.0f} s of the mission's end "
            f"({why}): {stuck}"
        )


def _cpu_seconds(group: ProcessGroup) -> dict[str, float]:
    """The CPU seconds each running child has used, where it can be read."""
    return {
        child.name: cpu for child in group.running() if (cpu := child.cpu_seconds()) is not None
    }


class MissionRecord:
    """What the launcher hears during a run: who is alive, the clock, and the bytes the
    link has carried (for the progress line). The source writes the truth itself."""

    def __init__(self, keys: MissionKeys) -> None:
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.keys = keys
        self.alive: set[str] = set()  # processes whose tokens are up, e.g. "agent/2"
        self.link_bytes = 0

    def subscribe(self, session: object) -> list:
        """Subscribers that feed the inbox; keep them alive for the run."""
        keys, put = self.keys, self.inbox.put
        return [
            session.liveliness().declare_subscriber(
                keys.alive_all,
                lambda s: put(("alive", str(s.key_expr), str(s.kind))),
                history=True,
            ),
            session.declare_subscriber(keys.clock, lambda s: put(("clock", s.payload.to_bytes()))),
            session.declare_subscriber(
                keys.modem_stats, lambda s: put(("stats", s.payload.to_bytes()))
            ),
        ]

    def drain(self, timeout_s: float) -> list[ClockTick]:
        """Handle what arrived (waiting up to ``timeout_s`` for the first); the clock ticks."""
        ticks = []
        try:
            item = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return ticks
        while True:
            kind = item[0]
            try:
                if kind == "alive":
                    name = self.keys.process_of(item[1])
                    if name is not None:
                        (self.alive.add if item[2].endswith("PUT") else self.alive.discard)(name)
                elif kind == "clock":
                    ticks.append(ClockTick.decode(item[1]))
                elif kind == "stats":
                    report = StatsReport.decode(item[1])
                    self.link_bytes += sum(row.sent_bytes for row in report.channels)
            except WireError as error:
                print(f"uwmap run: ignored a bad {kind} message: {error}", file=sys.stderr)
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return ticks


def _error_of(log_tail: str) -> str:
    """The one-line error a child printed last (``uwmap <command>: error: ...``)."""
    for line in reversed(log_tail.splitlines()):
        if ": error: " in line:
            return line.split(": error: ", 1)[1].strip()
    return f"exited with code {EXIT_USAGE} (a bad argument or mission)"


def _check_children(group: ProcessGroup, *, started: bool = False) -> None:
    """Raise (stopping every child) if one failed. A dead agent is started again with the
    same command (it resumes from its input log; the lockstep clock waits for it), up to
    ``group.agent_restarts`` times; after that, once the mission has ``started``, its
    failure is reported and the others go on without it, as the source does (in either
    ``clock.team``); the evaluation names its robot if it left no outputs. A child that
    exits 2 (a bad mission or flag, which it finds only as it starts: a path its vehicle's
    wander takes out of the scene, say) is not started again: the run stops with its
    error, as exit 2."""
    while (failed := group.failed()) is not None:
        tail = ProcessGroup.tail(failed)
        print(f"\n--- last lines of {failed.name} ({failed.log_path}) ---\n{tail}", file=sys.stderr)
        is_agent = failed.name.startswith(AGENT_CHILD_PREFIX)
        if failed.returncode == EXIT_USAGE:  # a bad mission or flag: it would fail again
            group.stop()
            raise UsageError(f"{failed.name}: {_error_of(tail)}")
        if is_agent and failed.restarts < group.agent_restarts:
            print(
                f"uwmap run: {failed.name} exited with code {failed.returncode}; restarting "
                f"it in {group.restart_delay_s:g} s with the same command "
                f"({failed.restarts + 1} of {group.agent_restarts})",
                file=sys.stderr,
            )
            time.sleep(group.restart_delay_s)
            group.restart(failed)
            continue
        if not (started and is_agent):
            group.stop()
            raise UwmapError(f"{failed.name} failed with exit code {failed.returncode}")
        failed.excused = True
        print(
            f"uwmap run: {failed.name} exited with code {failed.returncode} and was "
            f"restarted {failed.restarts} times; the mission goes on without it",
            file=sys.stderr,
        )
