"""Run one mission: every process on its own, watched to the end, then evaluated.

The launcher opens a Zenoh session listening on a free loopback port; every child
connects to it with multicast scouting off, so two runs on one machine never meet.
It records the truth and the clock from the topics, shows progress, stops every child
when one fails, and on success evaluates the maps and writes the run folder.
"""

from __future__ import annotations

import queue
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from uwmap.common.errors import UwmapError, WireError
from uwmap.common.keys import MissionKeys
from uwmap.common.mission import Mission, mission_to_toml
from uwmap.common.session import ConnectionOptions, free_tcp_port, open_session
from uwmap.common.wire import ClockTick, TruthPose
from uwmap.launch.children import ProcessGroup, uwmap_argv
from uwmap.launch.progress import ProgressLine
from uwmap.link_shaper.stats_wire import StatsReport

STARTUP_TIMEOUT_S = 60.0
SHUTDOWN_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class RunOutcome:
    """What a finished run left behind."""

    out_dir: Path
    truth: dict[tuple[int, int], TruthPose]
    steps: int
    mission_s: float
    wall_s: float


def mission_for_strategy(mission: Mission, strategy: str | None) -> Mission:
    """The mission with ``strategy`` applied; ``full`` runs on an unlimited link (the
    seed's Full Comms baseline), still accounting every byte against capacity."""
    if strategy is None:
        return mission
    data = mission.model_dump()
    data["strategy"]["name"] = strategy
    data["link"]["unlimited"] = strategy == "full"
    return Mission.model_validate(data)


def default_out_dir(strategy: str, root: Path = Path("runs")) -> Path:
    """``runs/<timestamp>-<strategy>/``, unique even for runs started in one second."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    candidate = root / f"{stamp}-{strategy}"
    suffix = 1
    while candidate.exists():
        suffix += 1
        candidate = root / f"{stamp}-{strategy}-{suffix}"
    return candidate


def run_processes(
    mission: Mission,
    out_dir: Path,
    *,
    viewer_args: list[str] | None = None,
    recording_dir: Path | None = None,
    show_progress: bool = True,
) -> RunOutcome:
    """Start source, shaper and one agent per robot, wait for the mission to end, and
    return the recorded truth. A failing child stops the others and raises UwmapError
    after printing its last log lines. Every child gets ``viewer_args`` and, with a
    ``recording_dir``, writes its part of the Rerun recording to ``<dir>/<child>.rrd``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    mission_path = out_dir / "mission.toml"
    mission_path.write_text(mission_to_toml(mission), encoding="utf-8")
    keys = MissionKeys(mission.name)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub = ConnectionOptions(mode="peer", listen=(endpoint,), multicast_scouting=False)
    child_connection = ConnectionOptions(
        mode="peer", connect=(endpoint,), listen=("tcp/127.0.0.1:0",), multicast_scouting=False
    ).to_args()
    common = ["--mission", str(mission_path), *child_connection, *(viewer_args or [])]

    def save(name: str) -> list[str]:
        """The child's part of the recording, in the run folder."""
        if recording_dir is None:
            return []
        return ["--viewer-save", str(recording_dir / f"{name}.rrd")]

    group = ProcessGroup(out_dir / "logs")
    record = MissionRecord()
    total_steps = expected_steps(mission)
    progress = ProgressLine(total_steps, f"{mission.name}/{mission.strategy.name}")
    started = time.monotonic()
    last_tick: ClockTick | None = None

    with open_session(hub) as session:
        subscribers = record.subscribe(session, keys)
        try:
            group.start(
                "shaper", uwmap_argv("shaper", *common, *save("shaper"), "--out", str(out_dir))
            )
            for robot in mission.robot_ids:
                group.start(
                    f"agent_{robot}",
                    uwmap_argv(
                        "agent",
                        *common,
                        *save(f"agent_{robot}"),
                        "--robot",
                        str(robot),
                        "--out",
                        str(out_dir),
                    ),
                )
            wanted = {keys.alive("shaper")} | {keys.alive(f"agent/{r}") for r in mission.robot_ids}
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            while not wanted <= record.alive:
                _check_children(group)
                if time.monotonic() > deadline:
                    missing = ", ".join(
                        sorted(k.rsplit("alive/", 1)[1] for k in wanted - record.alive)
                    )
                    raise UwmapError(
                        f"processes did not come up in {STARTUP_TIMEOUT_S:.0f} s: {missing}"
                    )
                record.drain(timeout_s=0.05)
            group.start("source", uwmap_argv("source", *common, *save("source")))
            while True:
                _check_children(group)
                for tick in record.drain(timeout_s=0.1):
                    last_tick = tick
                    if show_progress:
                        progress.update(tick.step, tick.mission_time_s, record.link_bytes)
                if last_tick is not None and last_tick.final:
                    break
                source = next(c for c in group.children if c.name == "source")
                if source.returncode == 0 and (last_tick is None or not last_tick.final):
                    record.drain(timeout_s=1.0)
                    break
            if not group.wait({c.name for c in group.children}, SHUTDOWN_TIMEOUT_S):
                _check_children(group)
                stuck = ", ".join(c.name for c in group.running())
                raise UwmapError(
                    f"processes did not finish within {SHUTDOWN_TIMEOUT_S:.0f} s "
                    f"of the mission's end: {stuck}"
                )
            record.drain(timeout_s=0.0)
        except BaseException:
            group.stop()
            raise
        finally:
            if show_progress:
                progress.finish()
            del subscribers
    wall_s = time.monotonic() - started
    steps = last_tick.step if last_tick is not None else 0
    return RunOutcome(out_dir, record.truth, steps, steps * mission.clock.step_s, wall_s)


def expected_steps(mission: Mission) -> int:
    """Steps the team is active: the last frame's step + 1 (or clock.max_steps)."""
    last = max(robot.path.start_step + (robot.path.frames or 1) for robot in mission.robots)
    return min(last, mission.clock.max_steps) if mission.clock.max_steps else last


class MissionRecord:
    """What the launcher hears during a run: who is alive, the truth, the clock, and the
    bytes the link has carried (for the progress line)."""

    def __init__(self) -> None:
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.alive: set[str] = set()
        self.truth: dict[tuple[int, int], TruthPose] = {}
        self.link_bytes = 0

    def subscribe(self, session: object, keys: MissionKeys) -> list:
        """Subscribers that feed the inbox; keep them alive for the run."""
        put = self.inbox.put
        return [
            session.liveliness().declare_subscriber(
                keys.alive_all,
                lambda s: put(("alive", str(s.key_expr), str(s.kind))),
                history=True,
            ),
            session.declare_subscriber(keys.clock, lambda s: put(("clock", s.payload.to_bytes()))),
            session.declare_subscriber(
                keys.truth("*"), lambda s: put(("truth", s.payload.to_bytes()))
            ),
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
                    (self.alive.add if item[2].endswith("PUT") else self.alive.discard)(item[1])
                elif kind == "clock":
                    ticks.append(ClockTick.decode(item[1]))
                elif kind == "truth":
                    pose = TruthPose.decode(item[1])
                    self.truth[(pose.robot, pose.vertex)] = pose
                elif kind == "stats":
                    report = StatsReport.decode(item[1])
                    self.link_bytes += sum(row.sent_bytes for row in report.channels)
            except WireError as error:
                print(f"uwmap run: ignored a bad {kind} message: {error}", file=sys.stderr)
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return ticks


def _check_children(group: ProcessGroup) -> None:
    failed = group.failed()
    if failed is None:
        return
    group.stop()
    tail = ProcessGroup.tail(failed)
    print(f"\n--- last lines of {failed.name} ({failed.log_path}) ---\n{tail}", file=sys.stderr)
    raise UwmapError(f"{failed.name} failed with exit code {failed.returncode}")
