"""Two processes on loopback: ``uwmap source`` and this test as the agents and the shaper."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest
from helpers import PrivateZenoh, UwmapProcesses, subscriptions, wait_until

from uwmap.common.keys import MissionKeys
from uwmap.common.wire import CameraFrame, ClockTick, DoneReport, TruthPose

MISSION = """
name = "{name}"
[scene]
width_px = 1024
height_px = 768
cache_dir = "{cache}"
[clock]
mode = "lockstep"
done_timeout_s = {timeout}
[[robots]]
id = 1
[robots.path]
waypoints_px = [[150, 150], [900, 150], [900, 600]]
[[robots]]
id = 2
[robots.path]
waypoints_px = [[150, 600], [900, 600]]
start_step = 5
"""


def run_source(
    tmp_path: Path,
    *,
    answer: tuple[int, ...],
    timeout_s: float,
    reports: Callable[[int, int], bool] = lambda robot, step: True,
) -> dict:
    """Start the source, play the agents of ``answer`` (robot r reports step k done when
    ``reports(r, k)``) and collect what it publishes."""
    name = f"t{uuid.uuid4().hex[:10]}"  # a mission of its own: other tests cannot interfere
    mission = tmp_path / "mission.toml"
    mission.write_text(MISSION.format(name=name, cache=tmp_path / "cache", timeout=timeout_s))
    net = PrivateZenoh.on_free_port()
    keys = MissionKeys(name)
    got: dict = {"ticks": [], "frames": [], "truth": []}
    final = threading.Event()
    with net.open() as session:
        done_pubs = {r: session.declare_publisher(keys.agent_done(r)) for r in answer}

        def on_tick(sample) -> None:
            tick = ClockTick.decode(sample.payload.to_bytes())
            got["ticks"].append(tick)
            if tick.final:
                final.set()
                return
            for robot, pub in done_pubs.items():
                if reports(robot, tick.step):
                    pub.put(DoneReport(robot, tick.step, 0).encode())

        handlers = {
            keys.clock: on_tick,
            keys.camera("*"): lambda s: got["frames"].append(
                CameraFrame.decode(s.payload.to_bytes())
            ),
            keys.truth("*"): lambda s: got["truth"].append(TruthPose.decode(s.payload.to_bytes())),
        }
        with (
            subscriptions(session, handlers),
            UwmapProcesses(
                tmp_path / "logs", env={"XDG_CACHE_HOME": str(tmp_path / "xdg")}
            ) as procs,
        ):
            tokens = [
                session.liveliness().declare_token(keys.alive(p))
                for p in ("agent/1", "agent/2", "shaper")
            ]
            procs.start(
                "source",
                "source",
                "--mission",
                str(mission),
                "--set",
                "clock.max_steps=20",
                *net.child_args(),
            )
            got["returncode"] = procs.wait_all(90)["source"]
            got["log"] = procs.log("source")
            wait_until(final.is_set, 5)
            wait_until(lambda: len(got["truth"]) >= 35, 2)
            for token in tokens:
                token.undeclare()
    return got


@pytest.mark.slow
def test_twenty_lockstep_steps_on_loopback(tmp_path: Path) -> None:
    got = run_source(tmp_path, answer=(1, 2), timeout_s=20)
    assert got["returncode"] == 0, got["log"]
    steps = [t.step for t in got["ticks"] if not t.final]
    assert steps == list(range(20))
    assert [t.step for t in got["ticks"] if t.final] == [20]
    assert [t.mission_time_s for t in got["ticks"]][:3] == [0.0, 1.0, 2.0]
    frames = {(f.robot, f.step) for f in got["frames"]}
    expected = {(1, k) for k in range(20)} | {(2, k) for k in range(5, 20)}
    assert frames == expected and len(got["frames"]) == 35
    assert all(f.image.shape == (128, 128) for f in got["frames"])
    truth = {(t.robot, t.step, t.vertex) for t in got["truth"]}
    assert truth == {(r, k, k - (0 if r == 1 else 5)) for r, k in expected}
    assert next(t for t in got["truth"] if t.robot == 1 and t.step == 0).x_px == 150.0


@pytest.mark.slow
def test_a_silent_agent_is_left_out_and_waited_for_again_once_it_reports(tmp_path: Path) -> None:
    """A fixed team: agent 2 is silent for steps 0-7, reports 8-13, then is silent again.
    The clock waits 3 x done_timeout_s for it, goes on without it and says so, takes it
    back once it reports, waits for it again, and the mission ends normally."""
    got = run_source(
        tmp_path,
        answer=(1, 2),
        timeout_s=0.5,
        reports=lambda robot, step: robot == 1 or 8 <= step <= 13,
    )
    assert got["returncode"] == 0, got["log"]
    log = got["log"]
    assert "agent 2 did not report step 0 within 1.5 s" in log and "going on without it" in log
    assert "agent 2 takes part from step" in log, log
    assert "agent 2 did not report step 14 within 1.5 s" in log, "waited for again once back"
    assert "agent 1 did not report" not in log
    assert "went on without agent 2 (last report: step 13)" in log
    assert [t.step for t in got["ticks"] if not t.final] == list(range(20))
    assert [t.step for t in got["ticks"] if t.final] == [20]
