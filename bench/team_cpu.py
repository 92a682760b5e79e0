"""CPU of a whole team's agents over a long mission, in one process: the soak's mission.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/team_cpu.py --steps 1000 \
        --json bench/results/team_cpu.json

Draws the mission ``bench/soak.py`` flies (``uwmap mission random``, slowed by
``--speed-factor``), runs it lockstep with every agent in this process (``launch.in_process``)
and times each agent's steps in CPU time (what other work on the machine does not
inflate). Prints and saves, per window of ``--window`` steps, the agents' summed CPU per
mission second (``cores_needed``: a machine keeps up in real time with more cores than
this, the source and shaper aside), robot 1's CPU and iSAM2 time per step and the
variables robot 1's iSAM2 re-eliminated per step; then the team's map error and
inter-robot edges and the rest of ``bench/team_figures.py``'s figures.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy is imported: one core, as in a run

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import gtsam  # noqa: E402
import numpy as np  # noqa: E402
from figures import emit  # noqa: E402
from soak import slowed_mission  # noqa: E402
from team_figures import run_figures  # noqa: E402

from uwmap.launch.in_process import run_team  # noqa: E402
from uwmap.mission.loading import mission_to_toml, validate_mission  # noqa: E402
from uwmap.mission.model import Mission  # noqa: E402
from uwmap.robot_agent.agent import RobotAgent  # noqa: E402

cv2.setNumThreads(1)


def soak_mission(
    robots: int, steps: int, seed: int, speed_factor: float, draw_frames: int = 1000
) -> Mission:
    """The mission ``bench/soak.py`` runs: random, every robot slowed, cut to ``steps``
    (drawn for ``draw_frames``: a shorter run flies the start of the same mission)."""
    mission = slowed_mission(robots, draw_frames, seed, speed_factor)
    clock = mission.clock.model_copy(update={"max_steps": steps})
    cut = mission.model_copy(update={"clock": clock})
    return validate_mission(tomllib.loads(mission_to_toml(cut)))  # as the soak's file is read


def _windows(values: list[float], size: int) -> list[float]:
    return [float(np.mean(values[i : i + size])) for i in range(0, len(values), size)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", type=int, default=16)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--draw-frames", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--speed-factor", type=float, default=0.4)
    parser.add_argument("--window", type=int, default=100, help="steps per reported window")
    parser.add_argument("--robot", type=int, default=1, help="the robot whose iSAM2 is shown")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures here")
    args = parser.parse_args()

    mission = soak_mission(args.robots, args.steps, args.seed, args.speed_factor, args.draw_frames)
    team_cpu_s: dict[int, float] = {}
    robot_cpu_ms: list[float] = []
    reeliminated: list[int] = []  # by the timed robot's iSAM2, per step
    stepping = [0]  # the robot whose step runs
    step = RobotAgent.step
    isam2 = gtsam.ISAM2

    class CountingISAM2(isam2):  # what each update re-eliminated, whatever the graph code
        def update(self, *a, **kw):
            result = super().update(*a, **kw)
            if stepping[0] == args.robot:
                reeliminated[-1] += result.getVariablesReeliminated()
            return result

    def timed_step(agent: RobotAgent, index: int, **kwargs):  # RobotAgent.step's signature
        stepping[0] = agent.state.robot
        if stepping[0] == args.robot:
            reeliminated.append(0)
        t = time.thread_time()
        out = step(agent, index, **kwargs)
        spent = time.thread_time() - t
        team_cpu_s[index] = team_cpu_s.get(index, 0.0) + spent
        if stepping[0] == args.robot:
            robot_cpu_ms.append(spent * 1e3)
        return out

    def progress(index: int, agents: dict) -> None:
        if index % args.window == args.window - 1:
            print(f"step {index + 1}: {team_cpu_s[index]:.2f} s CPU", flush=True)

    RobotAgent.step = timed_step  # type: ignore[method-assign]
    gtsam.ISAM2 = CountingISAM2
    started = time.perf_counter()
    try:
        run = run_team(mission, on_step=progress)
    finally:
        RobotAgent.step = step  # type: ignore[method-assign]
        gtsam.ISAM2 = isam2
    wall_s = time.perf_counter() - started
    per_step = [team_cpu_s.get(i, 0.0) for i in range(run.steps)]
    times = run.agents[args.robot].state.times
    step_s = mission.clock.step_s
    with tempfile.TemporaryDirectory() as folder:
        team = run_figures(run, mission, Path(folder))
    figures = {
        "robots": len(mission.robots),
        "steps": run.steps,
        "window_steps": args.window,
        "cores_needed_by_window": [c / step_s for c in _windows(per_step, args.window)],
        "cores_needed_mean": float(np.mean(per_step)) / step_s,
        "robot_cpu_ms_by_window": _windows(robot_cpu_ms, args.window),
        "robot_isam2_ms_by_window": _windows(times.isam2_ms, args.window),
        "robot_reeliminated_by_window": _windows(reeliminated, args.window),
        "robot": args.robot,
        **team,
        "wall_s": wall_s,
    }
    emit(figures, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
