"""Processes started by hand, as a user on several hosts would: a router, agents that take
their robot by themselves (``--robot auto``), and ``uwmap report DIR`` afterwards."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time

import pytest
from helpers import (
    UWMAP,
    UwmapProcesses,
    agent_pid,
    child_env,
    crossing_mission,
    run_uwmap,
    wait_until,
)

from uwmap.common.connection import ConnectionOptions, free_tcp_port
from uwmap.common.errors import UwmapError
from uwmap.common.keys import MissionKeys
from uwmap.common.run_layout import input_log_file, robot_dir
from uwmap.robot_agent.input_log import last_logged_step


def _router(procs: UwmapProcesses) -> str:
    """``uwmap router`` on a free loopback port, once it listens; its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs.start_argv("router", [*UWMAP, "router", "--listen", endpoint, "--no-multicast-scouting"])
    procs.wait_for(lambda: "listening on" in procs.log("router"), 30, "the router to listen")
    return endpoint


def test_the_router_says_where_it_listens_and_stops_on_sigint(tmp_path):
    with UwmapProcesses(tmp_path) as procs:
        endpoint = _router(procs)
        assert endpoint in procs.log("router")
        procs.stop()
        assert procs.returncodes()["router"] == 0


def test_a_busy_port_is_one_line_naming_it(tmp_path):
    with UwmapProcesses(tmp_path) as procs:
        endpoint = _router(procs)
        second = run_uwmap("router", "--listen", endpoint, timeout_s=60)
    assert second.returncode == 1
    assert "Address already in use" in second.stderr and "Traceback" not in second.stderr


def test_agents_started_alike_take_one_robot_each(tmp_path):
    from uwmap.common.claim import claim_robot
    from uwmap.common.session import open_session

    keys = MissionKeys("claims")
    with UwmapProcesses(tmp_path) as procs:
        endpoint = _router(procs)
        client = ConnectionOptions(mode="client", connect=(endpoint,), multicast_scouting=False)
        sessions = [open_session(client) for _ in range(4)]
        try:
            results: dict[int, object] = {}
            stop = threading.Event()

            def claim(index: int) -> None:
                try:
                    results[index] = claim_robot(sessions[index], keys, [1, 2, 3], stop)[0]
                except UwmapError as exc:
                    results[index] = exc

            threads = [threading.Thread(target=claim, args=(i,)) for i in range(4)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(timeout=60)
            robots = sorted(r for r in results.values() if isinstance(r, int))
            refused = [r for r in results.values() if isinstance(r, UwmapError)]
            assert robots == [1, 2, 3], results
            assert len(refused) == 1 and "already has an agent" in str(refused[0])
        finally:
            for session in sessions:
                session.close()


@pytest.mark.slow
def test_a_run_by_hand_through_a_router_is_evaluated_as_uwmap_run_evaluates_it(tmp_path):
    mission = tmp_path / "m.toml"
    mission.write_text(
        crossing_mission("byhand", tmp_path / "cache", speed_px_per_step=16.0, frames=40)
    )
    reference = run_uwmap(
        "run",
        "--mission",
        str(mission),
        "--quiet",
        "--no-recording",
        "--out",
        str(tmp_path / "reference"),
        timeout_s=600,
    )
    assert reference.returncode == 0, reference.stderr
    run_dir = tmp_path / "byhand"
    with UwmapProcesses(tmp_path / "logs") as procs:
        endpoint = _router(procs)
        join = ["--mission", str(mission), "--mode", "client", "--connect", endpoint]
        procs.start_argv("shaper", [*UWMAP, "shaper", *join, "--out", str(run_dir)])
        for index in (1, 2):
            procs.start_argv(
                f"agent{index}",
                [*UWMAP, "agent", "--robot", "auto", *join, "--out", str(run_dir)],
            )
        procs.start_argv("source", [*UWMAP, "source", *join, "--out", str(run_dir)])
        mission_processes = ["shaper", "agent1", "agent2", "source"]
        procs.wait_for(lambda: procs.exited(mission_processes), 600, "the mission's end")
        codes = procs.returncodes()
        assert all(codes[name] == 0 for name in mission_processes), procs.logs()
        logs = procs.log("agent1") + procs.log("agent2")
        assert "agent 1:" in logs and "agent 2:" in logs  # each named after its robot
    report = run_uwmap("report", str(run_dir), timeout_s=300)
    assert report.returncode == 0, report.stderr
    by_hand = json.loads((run_dir / "metrics.json").read_text())
    ran = json.loads((tmp_path / "reference" / "metrics.json").read_text())
    assert by_hand["frames"] == ran["frames"] and by_hand["steps"] == ran["steps"]
    assert by_hand["mission_ended"] is True
    assert by_hand["inter_robot_edges"] > 0
    assert by_hand["position_error_px"]["mean"] == pytest.approx(
        ran["position_error_px"]["mean"], rel=0.05, abs=0.05
    )
    assert (run_dir / "report.md").is_file() and (run_dir / "truth" / "robot_2.tum").is_file()


def test_report_names_what_a_run_folder_lacks(tmp_path):
    missing = run_uwmap("report", str(tmp_path), timeout_s=60)
    assert missing.returncode == 1
    assert "mission.toml" in missing.stderr and "--out" in missing.stderr
    waited = run_uwmap("report", str(tmp_path), "--wait", "1", timeout_s=60)
    assert waited.returncode == 4 and "did not finish" in waited.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    "clock",
    [
        'mode = "lockstep"\nteam = "open"\ndone_timeout_s = 5.0',
        'mode = "realtime"\nrealtime_speedup = 10.0\nteam = "open"\ndone_timeout_s = 5.0',
    ],
    ids=["lockstep", "realtime"],
)
def test_a_robot_may_join_late_and_another_leave_early(tmp_path, clock):
    mission = tmp_path / "m.toml"
    mission.write_text(
        crossing_mission(
            "comego", tmp_path / "cache", speed_px_per_step=3.0, frames=240, clock=clock
        )
    )
    run_dir = tmp_path / "run"
    with UwmapProcesses(tmp_path / "logs") as procs:
        endpoint = _router(procs)
        join = ["--mission", str(mission), "--mode", "client", "--connect", endpoint]
        join += ["--out", str(run_dir)]
        procs.start_argv("shaper", [*UWMAP, "shaper", *join])
        procs.start_argv("agent1", [*UWMAP, "agent", "--robot", "1", *join])
        procs.start_argv("source", [*UWMAP, "source", *join])
        procs.wait_for(lambda: "starting without agent/2" in procs.log("source"), 60, "the start")
        procs.start_argv("agent2", [*UWMAP, "agent", "--robot", "2", *join])
        if "lockstep" in clock:
            joined = "agent 2 takes part"
            procs.wait_for(lambda: joined in procs.log("source"), 60, "robot 2 to take part")
        else:
            time.sleep(8.0)  # 80 mission seconds: robot 2 is up and has exchanged
        procs.procs["agent1"].send_signal(signal.SIGINT)  # robot 1 leaves early
        procs.wait_for(
            lambda: procs.exited(["source", "shaper", "agent2"]),
            300,
            "the end",
            fail_on_error_exit=False,  # robot 1's agent exits with 130, as interrupted
        )
        codes = procs.returncodes()
        assert codes["source"] == codes["shaper"] == codes["agent2"] == 0, procs.logs()
        assert codes["agent1"] == 130  # interrupted; its outputs so far written
    late = json.loads((run_dir / "robot_2" / "counters.json").read_text())
    assert late["gap_bridges"] == 1  # its first frame was not its vertex 0
    assert late["graph_at_end"]["peer_edges_received"] > 0  # robot 1's edges, sent again
    assert "clock.json" in {p.name for p in run_dir.iterdir()}


def test_an_agent_announces_itself_only_once_it_hears_the_shaper(tmp_path):
    """The source starts the clock when every agent is up; an agent is up only once it
    hears the shaper, so a started clock means the agents and the shaper reach each other."""
    from helpers import AliveTokens, PrivateZenoh

    mission = tmp_path / "m.toml"
    mission.write_text(
        crossing_mission("hear", tmp_path / "cache", speed_px_per_step=16.0, frames=5)
    )
    keys = MissionKeys("hear")
    net = PrivateZenoh.on_free_port()
    common = ["--mission", str(mission), *net.child_args()]
    with (
        net.open() as session,
        AliveTokens(session, keys) as alive,
        UwmapProcesses(tmp_path / "logs", common=common) as procs,
    ):
        procs.start("agent", "agent", "--robot", "1", "--out", str(tmp_path / "run"))
        procs.wait_for(lambda: "waiting for the shaper" in procs.log("agent"), 60, "the wait")
        time.sleep(1.0)
        assert not alive.up("agent/1")
        token = session.liveliness().declare_token(keys.alive("shaper"))  # a shaper appears
        try:
            procs.wait_for(lambda: alive.up("agent/1"), 30, "the agent's token")
        finally:
            token.undeclare()


@pytest.mark.slow
def test_in_an_open_realtime_team_uwmap_run_restarts_an_agent_that_dies(tmp_path):
    """SIGKILL robot 2's agent mid-mission: the others map on, uwmap run starts it again
    with the same command, it resumes from its input log and catches up the frames it
    missed (the source kept them), and the run ends (exit 0) with both robots' maps."""
    mission = tmp_path / "m.toml"
    clock = 'mode = "realtime"\nrealtime_speedup = 10.0\nteam = "open"\ndone_timeout_s = 5.0'
    mission.write_text(
        crossing_mission("dies", tmp_path / "cache", speed_px_per_step=2.5, frames=290, clock=clock)
    )
    run_dir = tmp_path / "run"
    run = subprocess.Popen(
        [*UWMAP, "run", "--mission", str(mission), "--quiet", "--out", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=child_env(),
    )
    try:
        agent = None

        def agent_2_running() -> bool:
            nonlocal agent
            agent = agent_pid(run.pid, 2)
            return agent is not None

        assert wait_until(agent_2_running, 120), "robot 2's agent did not start"
        # some way into the mission's 290 steps, by its own log: a slow start takes no
        # share of the time the restarted agent has before the end
        log = input_log_file(robot_dir(run_dir, 2))
        reached = wait_until(
            lambda: (last_logged_step(log) or -1) >= 40, 120, give_up=lambda: run.poll() is not None
        )
        assert reached, "robot 2's agent never reached step 40"
        os.kill(agent, signal.SIGKILL)
        output, _ = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, output
    assert "agent_2 exited with code -9; restarting it" in output
    agent_log = (run_dir / "logs" / "agent_2.log").read_text()
    assert "replayed" in agent_log and "caught up" in agent_log, agent_log[-2000:]
    assert "agent 2 at step" in (run_dir / "logs" / "agent_1.log").read_text()
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["robots_without_outputs"] == []
    assert set(metrics["per_robot"]) == {"1", "2"}
    assert all(robot["vertices"] > 0 for robot in metrics["per_robot"].values())
