"""Two agents, the link shaper and the source as real processes on loopback: they exchange
an image and create an inter-robot edge."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import pytest
from helpers import AliveTokens, PrivateZenoh, UwmapProcesses, crossing_mission

from uwmap.common.keys import MissionKeys
from uwmap.common.run_layout import COUNTERS_FILE, GRAPH_FILE, robot_dir, trajectory_file
from uwmap.mission.loading import load_mission


@pytest.mark.slow
def test_two_agents_and_a_shaper_make_an_inter_robot_edge(tmp_path: Path):
    name = f"e2e{uuid.uuid4().hex[:8]}"  # a mission of its own: nobody else interferes
    mission_path = tmp_path / "mission.toml"
    mission_path.write_text(
        crossing_mission(name, tmp_path / "cache", speed_px_per_step=30.0, frames=24),
        encoding="utf-8",
    )
    mission = load_mission(mission_path)
    out = tmp_path / "run"
    net = PrivateZenoh.on_free_port()
    common = ["--mission", str(mission_path), *net.child_args()]
    with (
        net.open() as session,
        AliveTokens(session, MissionKeys(name)) as alive,
        UwmapProcesses(tmp_path / "logs", common=common) as procs,
    ):
        procs.start("shaper", "shaper", "--out", str(out))
        for robot in (1, 2):
            procs.start(f"agent_{robot}", "agent", "--robot", str(robot), "--out", str(out))
        procs.wait_for(lambda: alive.up("shaper", "agent/1", "agent/2"), 60, "processes up")
        procs.start("source", "source")
        procs.wait_for(procs.exited, 180, "the mission to end")
        codes = procs.returncodes()
        assert codes == dict.fromkeys(codes, 0), procs.logs()

    counters = {r: json.loads((robot_dir(out, r) / COUNTERS_FILE).read_text()) for r in (1, 2)}
    assert sum(c["images_sent"] for c in counters.values()) >= 1, counters
    assert sum(c["images_received"] for c in counters.values()) >= 1, counters
    assert sum(c["inter_robot_edges_found"] for c in counters.values()) >= 1, counters
    for r in (1, 2):
        assert counters[r]["bad_messages_by_reason"] == {}, counters[r]
        # each map holds both trajectories, near the truth
        folder = robot_dir(out, r)
        for owner in (1, 2):
            table = np.loadtxt(trajectory_file(folder, owner), ndmin=2)
            assert len(table) >= 20
            truth = np.array(mission.robot(owner).path.waypoints_px[0])
            start_error = np.hypot(*(table[0, 1:3] - truth))
            assert start_error < 2.0
        assert (folder / GRAPH_FILE).read_text().count("EDGE_SE2") >= 40
