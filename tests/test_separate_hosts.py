"""Robots on separate hosts: each agent in a network namespace of its own, joined by a veth
pair to a "ship" namespace that runs ``uwmap router``, the source and the shaper. One
robot's link is cut for 30 mission seconds (``ip link set ... down``) and restored: the
mission completes and that robot ends with its peers' edges. Every namespace is removed
even when the test fails."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import time

import pytest
from helpers import UWMAP, UwmapProcesses, crossing_mission, run_uwmap

pytestmark = pytest.mark.slow

CUT_MISSION_S = 30.0
CUT_FROM_STEP = 30
SPEEDUP = 2.0


def _ip(*args: str, netns: str | None = None) -> None:
    command = ["ip", *args] if netns is None else ["ip", "netns", "exec", netns, "ip", *args]
    subprocess.run(command, check=True, capture_output=True, text=True, timeout=30)


class Hosts:
    """A ship namespace and one namespace per robot, each robot joined to the ship by a
    veth pair on 10.77.<robot>.0/24 (the ship end .1, the robot end .2)."""

    def __init__(self, robots: list[int]) -> None:
        tag = secrets.token_hex(2)
        self.ship = f"uwship{tag}"
        self.robot_ns = {robot: f"uwr{robot}{tag}" for robot in robots}
        self.ship_end = {robot: f"s{robot}{tag}" for robot in robots}
        self.created: list[str] = []

    def __enter__(self) -> Hosts:
        try:
            for name in (self.ship, *self.robot_ns.values()):
                _ip("netns", "add", name)
                self.created.append(name)
                _ip("link", "set", "lo", "up", netns=name)
            for robot, netns in self.robot_ns.items():
                ship_end, robot_end = self.ship_end[robot], f"r{robot}{self.ship[-4:]}"
                _ip("link", "add", ship_end, "type", "veth", "peer", "name", robot_end)
                _ip("link", "set", ship_end, "netns", self.ship)
                _ip("link", "set", robot_end, "netns", netns)
                _ip("addr", "add", f"10.77.{robot}.1/24", "dev", ship_end, netns=self.ship)
                _ip("addr", "add", f"10.77.{robot}.2/24", "dev", robot_end, netns=netns)
                _ip("link", "set", ship_end, "up", netns=self.ship)
                _ip("link", "set", robot_end, "up", netns=netns)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for name in reversed(self.created):  # deleting a namespace deletes its veth ends
            subprocess.run(["ip", "netns", "delete", name], capture_output=True, check=False)
        self.created.clear()

    def argv(self, netns: str, *command: str) -> list[str]:
        return ["ip", "netns", "exec", netns, *command]

    def set_link(self, robot: int, state: str) -> None:
        _ip("link", "set", self.ship_end[robot], state, netns=self.ship)


def _can_make_namespaces() -> str | None:
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    return None


@pytest.mark.skipif(_can_make_namespaces() is not None, reason=str(_can_make_namespaces()))
def test_a_robot_cut_off_for_30_s_catches_up_with_its_peers(tmp_path):
    clock = (
        f'mode = "realtime"\nrealtime_speedup = {SPEEDUP}\ndrain_steps = 60\ndone_timeout_s = 60.0'
    )
    mission = tmp_path / "hosts.toml"
    mission.write_text(
        crossing_mission("hosts", tmp_path / "cache", speed_px_per_step=8.0, frames=90, clock=clock)
    )
    run_dir = tmp_path / "run"
    with Hosts([1, 2]) as hosts, UwmapProcesses(tmp_path / "logs") as procs:
        ship = [*UWMAP]
        procs.start_argv(
            "router", hosts.argv(hosts.ship, *ship, "router", "--listen", "tcp/0.0.0.0:7447")
        )
        procs.wait_for(lambda: "listening on" in procs.log("router"), 30, "the router")
        on_ship = ["--mission", str(mission), "--mode", "client"]
        on_ship += ["--connect", "tcp/127.0.0.1:7447", "--out", str(run_dir)]
        procs.start_argv("shaper", hosts.argv(hosts.ship, *ship, "shaper", *on_ship))
        for robot, netns in hosts.robot_ns.items():
            join = ["--mission", str(mission), "--mode", "client"]
            join += ["--connect", f"tcp/10.77.{robot}.1:7447", "--out", str(run_dir)]
            procs.start_argv(
                f"agent{robot}",
                hosts.argv(netns, *ship, "agent", "--robot", str(robot), *join),
            )
        procs.start_argv("source", hosts.argv(hosts.ship, *ship, "source", *on_ship))
        procs.wait_for(lambda: "steps, realtime" in procs.log("source"), 120, "the clock's start")
        time.sleep(CUT_FROM_STEP / SPEEDUP)  # realtime: mission seconds at SPEEDUP
        hosts.set_link(1, "down")
        cut_at = time.monotonic()
        time.sleep(CUT_MISSION_S / SPEEDUP)
        hosts.set_link(1, "up")
        cut_s = time.monotonic() - cut_at
        mission_processes = ["shaper", "agent1", "agent2", "source"]
        procs.wait_for(lambda: procs.exited(mission_processes), 300, "the mission's end")
        codes = procs.returncodes()
        assert all(codes[name] == 0 for name in mission_processes), procs.logs()
    assert cut_s >= CUT_MISSION_S / SPEEDUP
    cut = json.loads((run_dir / "robot_1" / "counters.json").read_text())
    peer = json.loads((run_dir / "robot_2" / "counters.json").read_text())
    # every edge robot 2 made, robot 1 holds (robot 2 has its acknowledgement of each)
    made, held = peer["graph_at_end"]["edges_created"], peer["graph_at_end"]["edges_confirmed_by"]
    assert made > 0 and held["1"] == made, (made, held)
    assert cut["graph_at_end"]["peer_edges_received"] >= made
    assert cut["steps"] < peer["steps"]  # it really missed steps while cut off
    assert cut["gap_bridges"] >= 1  # its own chain goes on across the frames it missed
    report = run_uwmap("report", str(run_dir), timeout_s=300)
    assert report.returncode == 0, report.stderr
    maps = json.loads((run_dir / "metrics.json").read_text())["per_robot"]
    assert maps["1"]["vertices"] == maps["2"]["vertices"]  # one joint map, on both
