"""When the mission source dies without its final tick, the shaper and the agents notice its
dropped liveliness token, write their outputs and exit with code 3 instead of waiting forever.

One in-process test of the token watch, and the real thing: source, shaper and two agents
as processes on loopback, the source SIGKILLed a few steps in (lockstep and realtime).
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from helpers import wait_until

from uwmap.common.keys import MissionKeys
from uwmap.common.liveliness import SOURCE_GONE_EXIT_CODE, TokenWatch
from uwmap.common.connection import ConnectionOptions, free_tcp_port
from uwmap.common.session import open_session
from uwmap.common.wire import ClockTick

MISSION = """
name = "{name}"
seed = 1
[scene]
width_px = 1024
height_px = 1024
seed = 5
cache_dir = "{cache}"
[strategy]
name = "multi"
[clock]
mode = "{mode}"
realtime_speedup = 4.0
done_timeout_s = 60.0
[[robots]]
id = 1
[robots.path]
kind = "waypoints"
waypoints_px = [[160.0, 512.0], [900.0, 512.0]]
speed_px_per_step = 3.0
frames = 240
[[robots]]
id = 2
[robots.path]
kind = "waypoints"
waypoints_px = [[512.0, 160.0], [512.0, 900.0]]
speed_px_per_step = 3.0
frames = 240
"""

ROBOTS = (1, 2)
KILL_AFTER_STEP = 4  # the source is killed once the clock has reached this step
EXIT_WITHIN_S = 20.0  # after the kill; a loaded 2-core machine, and the agents' final solve
LINE = re.compile(
    r"^(agent \d|shaper): mission source went away at step (\d+) "
    r"\(its liveliness token dropped\); outputs written to (.+)$",
    re.MULTILINE,
)


def test_token_watch_sees_a_drop_only_of_a_token_it_saw() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = MissionKeys(f"watch{uuid.uuid4().hex[:8]}")
    listen = ConnectionOptions(listen=(endpoint,), multicast_scouting=False)
    connect = ConnectionOptions(connect=(endpoint,), multicast_scouting=False)
    with open_session(listen) as watcher, open_session(connect) as other:
        early = other.liveliness().declare_token(keys.alive("early"))
        time.sleep(0.2)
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
        MISSION.format(name=name, cache=tmp_path / "cache", mode=mode), encoding="utf-8"
    )
    keys = MissionKeys(name)
    out = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub = ConnectionOptions(listen=(endpoint,), multicast_scouting=False)
    child = ConnectionOptions(
        connect=(endpoint,), listen=("tcp/127.0.0.1:0",), multicast_scouting=False
    ).to_args()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")

    def start(label: str, *args: str) -> subprocess.Popen:
        log = open(tmp_path / f"{label}.log", "wb")  # noqa: SIM115 (closed with the process)
        argv = [sys.executable, "-m", "uwmap.cli", *args, "--mission", str(mission_path), *child]
        return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)

    def logs() -> dict[str, str]:
        return {n: (tmp_path / f"{n}.log").read_text(errors="replace")[-3000:] for n in procs}

    procs: dict[str, subprocess.Popen] = {}
    events: queue.SimpleQueue = queue.SimpleQueue()
    alive: set[str] = set()
    ticks: list[ClockTick] = []
    with open_session(hub) as session:
        subs = [
            session.liveliness().declare_subscriber(
                keys.alive_all, lambda s: events.put((str(s.key_expr), str(s.kind))), history=True
            ),
            session.declare_subscriber(
                keys.clock, lambda s: ticks.append(ClockTick.decode(s.payload.to_bytes()))
            ),
        ]

        def up() -> set[str]:
            while not events.empty():
                key, kind = events.get()
                (alive.add if kind.endswith("PUT") else alive.discard)(key)
            return alive

        try:
            procs["shaper"] = start("shaper", "shaper", "--out", str(out))
            for robot in ROBOTS:
                procs[f"agent_{robot}"] = start(
                    f"agent_{robot}", "agent", "--robot", str(robot), "--out", str(out)
                )
            wanted = {keys.alive("shaper")} | {keys.alive(f"agent/{r}") for r in ROBOTS}
            assert wait_until(lambda: wanted <= up(), 90), ("not up", alive, logs())
            procs["source"] = start("source", "source")
            assert wait_until(
                lambda: (
                    any(t.step >= KILL_AFTER_STEP for t in ticks)
                    or procs["source"].poll() is not None
                ),
                120,
            ), ("no steps", logs())
            assert procs["source"].poll() is None, ("source ended early", logs())
            procs["source"].send_signal(signal.SIGKILL)
            killed_at = time.monotonic()
            others = [p for n, p in procs.items() if n != "source"]
            exited = wait_until(lambda: all(p.poll() is not None for p in others), EXIT_WITHIN_S)
            took_s = time.monotonic() - killed_at
            assert exited, (f"still running {EXIT_WITHIN_S:g} s after the kill", logs())
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
            for proc in procs.values():
                proc.wait(timeout=30)
            del subs

    text = logs()
    assert not any(t.final for t in ticks), "a killed source sent no final tick"
    last_step = max(t.step for t in ticks)
    for label in ("shaper", *(f"agent_{r}" for r in ROBOTS)):
        assert procs[label].returncode == SOURCE_GONE_EXIT_CODE, (label, took_s, text[label])
        lines = LINE.findall(text[label])
        assert len(lines) == 1, (label, text[label])
        process, step, where = lines[0]
        assert process == label.replace("_", " ")
        # the last tick out of a dying source may reach a child and not this test
        assert KILL_AFTER_STEP <= int(step) <= last_step + 1, (label, step, last_step)
        assert Path(where) == (out if label == "shaper" else out / f"robot_{label[6:]}")

    totals = json.loads((out / "link_totals.json").read_text())
    assert totals["steps"] >= KILL_AFTER_STEP
    assert (out / "link_stats.jsonl").stat().st_size > 0
    for robot in ROBOTS:
        folder = out / f"robot_{robot}"
        counters = json.loads((folder / "counters.json").read_text())
        assert isinstance(counters, dict) and counters
        assert (folder / "graph.g2o").read_text().count("VERTEX_SE2") >= KILL_AFTER_STEP
        own = (folder / f"trajectory_robot_{robot}.tum").read_text().splitlines()
        assert len(own) >= KILL_AFTER_STEP


@pytest.mark.parametrize("command", ["agent", "shaper"])
def test_the_exit_code_is_in_the_commands_help(command: str, capsys) -> None:
    from uwmap.cli import main

    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert f"{SOURCE_GONE_EXIT_CODE}  " in capsys.readouterr().out.split("exit codes:")[1]
