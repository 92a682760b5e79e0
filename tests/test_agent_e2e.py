"""Two agents, the link shaper and the source as real processes on loopback: they exchange
an image and create an inter-robot edge."""

from __future__ import annotations

import importlib.util
import json
import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uwmap.common.keys import MissionKeys
from uwmap.mission.loading import load_mission
from uwmap.common.connection import ConnectionOptions, free_tcp_port
from uwmap.common.session import open_session

MISSION = """
name = "agent_e2e"
seed = 1
[scene]
width_px = 1024
height_px = 1024
seed = 5
[strategy]
name = "multi"
[clock]
mode = "lockstep"
done_timeout_s = 30.0
[[robots]]
id = 1
[robots.path]
kind = "waypoints"
waypoints_px = [[160.0, 512.0], [900.0, 512.0]]
speed_px_per_step = 30.0
frames = 24
[[robots]]
id = 2
[robots.path]
kind = "waypoints"
waypoints_px = [[512.0, 160.0], [512.0, 900.0]]
speed_px_per_step = 30.0
frames = 24
"""


def _wait(condition, timeout_s: float, what: str, procs: dict) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        for name, proc in procs.items():
            if proc.poll() not in (None, 0):
                pytest.fail(f"{name} exited with {proc.returncode} while waiting for {what}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.slow
def test_two_agents_and_a_shaper_make_an_inter_robot_edge(tmp_path: Path):
    for module in ("uwmap.link_shaper.entry", "uwmap.mosaic_source.entry"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not there yet")
    mission_path = tmp_path / "mission.toml"
    mission_path.write_text(MISSION, encoding="utf-8")
    mission = load_mission(mission_path)
    keys = MissionKeys(mission.name)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub = ConnectionOptions(listen=(endpoint,), multicast_scouting=False)
    child = ConnectionOptions(
        connect=(endpoint,), listen=("tcp/127.0.0.1:0",), multicast_scouting=False
    ).to_args()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")

    def start(name: str, *args: str) -> subprocess.Popen:
        log = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 (closed with the process)
        argv = [sys.executable, "-m", "uwmap.cli", *args, "--mission", str(mission_path), *child]
        return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)

    procs: dict[str, subprocess.Popen] = {}
    alive: set[str] = set()
    events: queue.SimpleQueue = queue.SimpleQueue()
    with open_session(hub) as session:
        token_sub = session.liveliness().declare_subscriber(
            keys.alive_all, lambda s: events.put((str(s.key_expr), str(s.kind))), history=True
        )

        def drain() -> set[str]:
            while not events.empty():
                key, kind = events.get()
                (alive.add if kind.endswith("PUT") else alive.discard)(key)
            return alive

        try:
            procs["shaper"] = start("shaper", "shaper", "--out", str(tmp_path))
            for robot in (1, 2):
                procs[f"agent_{robot}"] = start(
                    f"agent_{robot}", "agent", "--robot", str(robot), "--out", str(tmp_path)
                )
            wanted = {keys.alive("shaper"), keys.alive("agent/1"), keys.alive("agent/2")}
            _wait(lambda: wanted <= drain(), 60, "shaper and agents to come up", procs)
            procs["source"] = start("source", "source")
            _wait(
                lambda: all(p.poll() is not None for p in procs.values()),
                180,
                "the mission to end",
                procs,
            )
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for proc in procs.values():
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
            del token_sub
    logs = {n: (tmp_path / f"{n}.log").read_text(errors="replace")[-2000:] for n in procs}
    assert all(p.returncode == 0 for p in procs.values()), logs

    counters = {
        r: json.loads((tmp_path / f"robot_{r}" / "counters.json").read_text()) for r in (1, 2)
    }
    assert sum(c["images_sent"] for c in counters.values()) >= 1, counters
    assert sum(c["images_received"] for c in counters.values()) >= 1, counters
    assert sum(c["inter_robot_edges_found"] for c in counters.values()) >= 1, counters
    for r in (1, 2):
        assert counters[r]["bad_messages_by_reason"] == {}, counters[r]
        # each map holds both trajectories, near the truth
        folder = tmp_path / f"robot_{r}"
        for owner in (1, 2):
            table = np.loadtxt(folder / f"trajectory_robot_{owner}.tum", ndmin=2)
            assert len(table) >= 20
            truth = np.array(mission.robot(owner).path.waypoints_px[0])
            start_error = np.hypot(*(table[0, 1:3] - truth))
            assert start_error < 2.0
        assert (folder / "graph.g2o").read_text().count("EDGE_SE2") >= 40
