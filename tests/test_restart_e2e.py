"""Restart without loss, end to end: ``uwmap run`` of the default mission (cut to 90 steps)
once as it is and once with robot 3's agent SIGKILLed at step >= 50, which ``uwmap run``
starts again with the same command; the restarted run ends with exit 0, the same edges and
every robot's error within 5% of the uninterrupted run (in lockstep: the same figures)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from helpers import UWMAP, agent_pid, child_env, crossing_mission, wait_until

from uwmap.common.run_layout import COUNTERS_FILE, METRICS_FILE, input_log_file, robot_dir
from uwmap.robot_agent.input_log import last_logged_step

pytestmark = pytest.mark.slow

SHORT = ["--set", "clock.max_steps=90", "--quiet"]
ROBOT, KILL_STEP = 3, 55


def _run(out_dir: Path, *, kill: bool) -> tuple[dict, dict, str]:
    run = subprocess.Popen(
        [*UWMAP, "run", "--out", str(out_dir), *SHORT],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=child_env(),
    )
    try:
        if kill:
            log = input_log_file(robot_dir(out_dir, ROBOT))
            reached = wait_until(
                lambda: (last_logged_step(log) or -1) >= KILL_STEP,
                300,
                give_up=lambda: run.poll() is not None,
            )
            assert reached, "robot 3's agent never reached the step"
            pid = agent_pid(run.pid, ROBOT)
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            killed_at = last_logged_step(log)
            assert killed_at is not None and killed_at >= 50
        output, _ = run.communicate(timeout=900)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, output[-3000:]
    assert "report:" in output
    metrics = json.loads((out_dir / METRICS_FILE).read_text())
    edges = {
        r: json.loads((robot_dir(out_dir, int(r)) / COUNTERS_FILE).read_text())["edges_by_kind"]
        for r in metrics["per_robot"]
    }
    return metrics, edges, output


def test_an_agent_killed_mid_mission_is_restarted_and_ends_with_the_same_map(tmp_path):
    plain, plain_edges, _ = _run(tmp_path / "plain", kill=False)
    time.sleep(0.5)
    again, again_edges, output = _run(tmp_path / "killed", kill=True)
    assert f"agent_{ROBOT} exited with code -9; restarting it" in output
    agent_log = (tmp_path / "killed" / "logs" / f"agent_{ROBOT}.log").read_text()
    assert "replayed" in agent_log, agent_log[-2000:]
    assert again["robots_without_outputs"] == []
    assert again["inter_robot_edges"] == plain["inter_robot_edges"]
    assert again_edges == plain_edges
    for robot, figures in plain["per_robot"].items():
        error = again["per_robot"][robot]["position_mean_px"]
        assert abs(error - figures["position_mean_px"]) <= 0.05 * figures["position_mean_px"]


def test_a_fixed_team_goes_on_without_an_agent_that_dies_for_good(tmp_path):
    """Restarts off: SIGKILL robot 2's agent at step >= 30 of a fixed lockstep team. The
    clock waits 3 x done_timeout_s for it, goes on without it and says so; uwmap run does
    not stop the others and ends with exit 0, the report without robot 2's map, naming it."""
    mission = tmp_path / "m.toml"
    mission.write_text(
        crossing_mission(
            "gone",
            tmp_path / "cache",
            speed_px_per_step=4.0,
            frames=150,
            clock='mode = "lockstep"\nteam = "fixed"\ndone_timeout_s = 1.0',
        )
    )
    out_dir = tmp_path / "run"
    argv = [*UWMAP, "run", "--mission", str(mission), "--out", str(out_dir), "--quiet"]
    run = subprocess.Popen(
        [*argv, "--agent-restarts", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=child_env(),
    )
    try:
        log = input_log_file(robot_dir(out_dir, 2))
        reached = wait_until(
            lambda: (last_logged_step(log) or -1) >= 30, 300, give_up=lambda: run.poll() is not None
        )
        assert reached, "robot 2's agent never reached step 30"
        pid = agent_pid(run.pid, 2)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        output, _ = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, output[-3000:]
    assert "agent_2 exited with code -9 and was restarted 0 times; the mission goes on" in output
    assert "without robot 2: its agent exited early" in output
    source_log = (out_dir / "logs" / "source.log").read_text()
    assert "agent 2 did not report step" in source_log and "going on without it" in source_log
    assert "the mission went on without agent 2" in source_log
    metrics = json.loads((out_dir / METRICS_FILE).read_text())
    assert metrics["robots_without_outputs"] == [2]
    assert set(metrics["per_robot"]) == {"1"} and metrics["per_robot"]["1"]["vertices"] >= 150
    assert "| 2 | its agent left no outputs" in (out_dir / "report.md").read_text()
