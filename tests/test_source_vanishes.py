"""When the mission source dies without its final tick, the shaper and the agents notice its
dropped liveliness token, write their outputs and exit with code 3 instead of waiting forever.

One in-process test of the token watch, and the real thing: source, shaper and two agents
as processes on loopback, the source SIGKILLed a few steps in (lockstep and realtime).
"""

from __future__ import annotations

import json
import re
import signal
import time
import uuid
from pathlib import Path

import pytest
from helpers import (
    AliveTokens,
    PrivateZenoh,
    UwmapProcesses,
    crossing_mission,
    subscriptions,
    wait_until,
)

from uwmap.common.errors import EXIT_SOURCE_GONE
from uwmap.common.keys import MissionKeys
from uwmap.common.liveliness import TokenWatch
from uwmap.common.run_layout import (
    COUNTERS_FILE,
    GRAPH_FILE,
    LINK_STATS_FILE,
    LINK_TOTALS_FILE,
    robot_dir,
    trajectory_file,
)
from uwmap.common.wire import ClockTick, DoneReport
from uwmap.link_shaper.stats_wire import StatsReport

ROBOTS = (1, 2)
KILL_AFTER_STEP = 4  # the source is killed once the shaper and every agent have taken it
EXIT_WITHIN_S = 20.0  # after the kill; a loaded 2-core machine, and the agents' final solve
LINE = re.compile(
    r"^uwmap (agent \d|shaper): warning: mission source went away at step (\d+) "
    r"\(its liveliness token dropped\); outputs written to (.+)$",
    re.MULTILINE,
)


def _alive(session, key: str) -> bool:
    """Whether ``session`` can see the liveliness token ``key`` now."""
    return any(reply.ok is not None for reply in session.liveliness().get(key, timeout=0.5))


def test_token_watch_sees_a_drop_only_of_a_token_it_saw() -> None:
    net = PrivateZenoh.on_free_port()
    keys = MissionKeys(f"watch{uuid.uuid4().hex[:8]}")
    with net.open() as watcher, net.open(listening=False) as other:
        early = other.liveliness().declare_token(keys.alive("early"))
        assert wait_until(lambda: _alive(watcher, keys.alive("early")), 5)
        before = TokenWatch(watcher, keys.alive("early"))  # declared before the watch
        after = TokenWatch(watcher, keys.alive("late"))
        never = TokenWatch(watcher, keys.alive("never"))
        assert wait_until(before.seen.is_set, 5)
        assert not after.seen.is_set()
        late = other.liveliness().declare_token(keys.alive("late"))
        assert wait_until(after.seen.is_set, 5)

        early.undeclare()
        assert wait_until(before.gone.is_set, 2)
        assert not after.gone.is_set()
        assert before.gone_for(0.0) and not before.gone_for(60.0)
        late.undeclare()
        assert wait_until(after.gone.is_set, 2)
        assert not never.seen.is_set() and not never.gone.is_set()
        for watch in (before, after, never):
            watch.undeclare()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_shaper_and_agents_exit_3_with_their_outputs_when_the_source_is_killed(
    tmp_path: Path, mode: str
) -> None:
    name = f"vanish{uuid.uuid4().hex[:8]}"  # a mission of its own: nobody else interferes
    mission_path = tmp_path / "mission.toml"
    mission_path.write_text(
        crossing_mission(
            name,
            tmp_path / "cache",
            speed_px_per_step=3.0,
            frames=240,
            clock=f'mode = "{mode}"\nrealtime_speedup = 4.0\ndone_timeout_s = 60.0',
        ),
        encoding="utf-8",
    )
    keys = MissionKeys(name)
    out = tmp_path / "run"
    net = PrivateZenoh.on_free_port()
    common = ["--mission", str(mission_path), *net.child_args()]
    ticks: list[ClockTick] = []
    taken: dict[str, int] = {}  # the last step each process published that it handled

    def took(process: str, step: int) -> None:
        taken[process] = max(taken.get(process, -1), step)

    def on_done(sample) -> None:
        report = DoneReport.decode(sample.payload.to_bytes())
        took(f"agent_{report.robot}", report.step)

    heard = {
        keys.clock: lambda s: ticks.append(ClockTick.decode(s.payload.to_bytes())),
        keys.modem_stats: lambda s: took("shaper", StatsReport.decode(s.payload.to_bytes()).step),
        keys.agent_done_all: on_done,
    }
    with (
        net.open() as session,
        AliveTokens(session, keys) as alive,
        subscriptions(session, heard),
        UwmapProcesses(tmp_path / "logs", common=common) as procs,
    ):
        procs.start("shaper", "shaper", "--out", str(out))
        for robot in ROBOTS:
            procs.start(f"agent_{robot}", "agent", "--robot", str(robot), "--out", str(out))
        procs.wait_for(lambda: alive.up("shaper", *(f"agent/{r}" for r in ROBOTS)), 90, "up")
        source = procs.start("source", "source")
        # not the tick this test hears: a dying source's last tick may reach it and not
        # the others, so wait until each has published a step it handled
        everyone = ("shaper", *(f"agent_{r}" for r in ROBOTS))
        procs.wait_for(
            lambda: (
                all(taken.get(p, -1) >= KILL_AFTER_STEP for p in everyone)
                or source.poll() is not None
            ),
            120,
            f"step {KILL_AFTER_STEP} handled by the shaper and the agents",
        )
        assert source.poll() is None, ("source ended early", procs.logs())
        source.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        others = [n for n in procs.procs if n != "source"]
        exited = wait_until(lambda: procs.exited(others), EXIT_WITHIN_S)
        took_s = time.monotonic() - killed_at
        assert exited, (f"still running {EXIT_WITHIN_S:g} s after the kill", procs.logs())
        codes = procs.returncodes()

    text = procs.logs()
    assert not any(t.final for t in ticks), "a killed source sent no final tick"
    last_step = max(t.step for t in ticks)
    for label in ("shaper", *(f"agent_{r}" for r in ROBOTS)):
        assert codes[label] == EXIT_SOURCE_GONE, (label, took_s, text[label])
        lines = LINE.findall(text[label])
        assert len(lines) == 1, (label, text[label])
        process, step, where = lines[0]
        assert process == label.replace("_", " ")
        # the last tick out of a dying source may reach a child and not this test
        assert KILL_AFTER_STEP <= int(step) <= last_step + 1, (label, step, last_step)
        assert Path(where) == (out if label == "shaper" else robot_dir(out, int(label[6:])))

    totals = json.loads((out / LINK_TOTALS_FILE).read_text())
    assert totals["steps"] >= KILL_AFTER_STEP
    assert (out / LINK_STATS_FILE).stat().st_size > 0
    for robot in ROBOTS:
        folder = robot_dir(out, robot)
        counters = json.loads((folder / COUNTERS_FILE).read_text())
        assert isinstance(counters, dict) and counters
        assert (folder / GRAPH_FILE).read_text().count("VERTEX_SE2") >= KILL_AFTER_STEP
        own = trajectory_file(folder, robot).read_text().splitlines()
        assert len(own) >= KILL_AFTER_STEP


@pytest.mark.parametrize("command", ["agent", "shaper"])
def test_the_exit_code_is_in_the_commands_help(command: str, capsys) -> None:
    from uwmap.cli import main

    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert f"{EXIT_SOURCE_GONE}  " in capsys.readouterr().out.split("exit codes:")[1]
