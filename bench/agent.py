"""Benchmark of one robot agent on the default mission, its peers' traffic simulated.

All four agents run in this one process (single-threaded, ``launch.in_process``), fed with
the frames the source's camera renders and linked by the link shaper's pure core, so robot
1 sees the traffic it would see in a real run; only robot 1's steps are timed. Prints and writes
``{"ms_per_step_mean", "ms_per_step_p95", "registrations_per_step", "isam2_ms_mean",
"loop_search_ms_mean"}`` plus robot 1's final position error against the truth, the CPU
time of its steps (``cpu_ms_per_step_mean``: what a shared machine's other work does not
inflate), the variables its iSAM2 re-eliminated per step (what an update costs, whatever
the machine) and the means per quarter of the mission (the graph, and the cost, grow with
it).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/agent.py --json bench/results/agent.json

With ``--teams 4,8,16`` it runs the mission with its team grown to each size (the paths
again, mirrored through the scene's centre and later, see ``grown_team``) and reports the
figures per size and each size's cost per step against the first's (wall, CPU, and over
the last quarter of the steps).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy is imported: one core, as in a run

import argparse  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from figures import emit  # noqa: E402

from uwmap.common.vertex import VertexRef  # noqa: E402
from uwmap.launch.in_process import run_team  # noqa: E402
from uwmap.mission.loading import load_mission, mission_to_toml, validate_mission  # noqa: E402
from uwmap.mission.model import Mission  # noqa: E402
from uwmap.robot_agent.agent import RobotAgent  # noqa: E402

TEAM_DELAY_STEPS = 25  # each copy of the team starts this much later than the one before

cv2.setNumThreads(1)


def grown_team(mission: Mission, size: int) -> Mission:
    """``mission`` with ``size`` robots: copies of its robots, every other copy mirrored
    through the scene's centre (the same pattern turned half a turn, so it stays inside),
    each copy starting ``TEAM_DELAY_STEPS`` later."""
    base = list(mission.robots)
    width, height = mission.scene.width_px, mission.scene.height_px
    robots = []
    for i in range(size):
        copy, robot = divmod(i, len(base))
        path = base[robot].path
        changes: dict = {"start_step": path.start_step + copy * TEAM_DELAY_STEPS}
        if copy % 2:
            if path.center_px is not None:
                changes["center_px"] = (width - path.center_px[0], height - path.center_px[1])
            changes["waypoints_px"] = [(width - x, height - y) for x, y in path.waypoints_px]
            changes["rotation_rad"] = path.rotation_rad + np.pi
        new_path = path.model_copy(update=changes)
        robots.append(base[robot].model_copy(update={"id": i + 1, "path": new_path}))
    grown = mission.model_copy(update={"robots": robots})
    return validate_mission(tomllib.loads(mission_to_toml(grown)))  # checked as a file is


def _quarters(values: list[float]) -> list[float]:
    """The mean of each quarter of ``values``, in order."""
    return [float(np.mean(part)) for part in np.array_split(np.asarray(values), 4) if part.size]


def time_team(mission: Mission, robot: int) -> dict:
    """The figures of ``robot``'s steps with the whole team run in this process."""
    cpu_ms: list[float] = []
    step = RobotAgent.step

    def timed_step(agent: RobotAgent, *args, **kwargs):  # RobotAgent.step's signature
        t = time.thread_time()
        out = step(agent, *args, **kwargs)
        if agent.state.robot == robot:
            cpu_ms.append((time.thread_time() - t) * 1e3)
        return out

    # the CPU time of the timed robot's steps as well as their wall time: on a machine
    # shared with other work, wall time counts the waits for a core too
    RobotAgent.step = timed_step  # type: ignore[method-assign]
    started = time.perf_counter()
    try:
        run = run_team(mission)  # the agent times its own steps (state.times.step_ms)
    finally:
        RobotAgent.step = step  # type: ignore[method-assign]
    wall_s = time.perf_counter() - started
    agent, paths, steps = run.agents[robot], run.paths, run.steps
    times = agent.state.times
    timed = times.step_ms
    estimate = agent.state.graph.final_estimate()
    errors = [
        float(np.hypot(*(estimate[VertexRef(p.robot, v)][:2] - p.xy_px[v])))
        for p in paths
        for v in range(p.frames)
        if VertexRef(p.robot, v) in estimate
    ]
    return {
        "robots": len(mission.robots),
        "ms_per_step_mean": float(np.mean(timed)),
        "ms_per_step_p95": float(np.percentile(timed, 95)),
        "cpu_ms_per_step_mean": float(np.mean(cpu_ms)),
        "cpu_ms_per_step_by_quarter": _quarters(cpu_ms),
        "registrations_per_step": float(np.mean(times.registrations)),
        "isam2_ms_mean": float(np.mean(times.isam2_ms)),
        # the graph grows over the mission: the last quarter is where the cost is
        "ms_per_step_by_quarter": _quarters(timed),
        "isam2_ms_by_quarter": _quarters(times.isam2_ms),
        "loop_search_ms_mean": float(np.mean(times.loop_search_ms)),
        "isam2_reeliminated_per_step": agent.state.graph.counters.reeliminated / len(timed),
        "steps": steps,
        "robot": robot,
        "vertices_held": len(estimate),
        "position_error_px_mean": float(np.mean(errors)) if errors else None,
        "inter_robot_edges": agent.state.graph.counters.accepted.get("inter_robot", 0),
        "wall_s_all_agents": wall_s,
        "realtime_factor_all_agents": steps * mission.clock.step_s / wall_s,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures here")
    parser.add_argument("--mission", default=None, help="mission file (default: paper)")
    parser.add_argument("--robot", type=int, default=1, help="the robot that is timed")
    parser.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    parser.add_argument(
        "--teams", default=None, metavar="N,N,...", help="team sizes to run the mission with"
    )
    args = parser.parse_args()

    overrides = [f"clock.max_steps={args.steps}"] if args.steps is not None else []
    mission = load_mission(args.mission, overrides)
    if args.teams is None:
        figures = time_team(mission, args.robot)
    else:
        sizes = [int(n) for n in args.teams.split(",")]
        by_size = {}
        for size in sizes:
            by_size[str(size)] = time_team(grown_team(mission, size), args.robot)
            row = by_size[str(size)]
            print(
                f"{size} robots: {row['ms_per_step_mean']:.1f} ms a step "
                f"({row['cpu_ms_per_step_mean']:.1f} ms CPU, iSAM2 re-eliminated "
                f"{row['isam2_reeliminated_per_step']:.0f} variables a step)"
            )
        first = by_size[str(sizes[0])]["ms_per_step_mean"]
        first_quarters = by_size[str(sizes[0])]["ms_per_step_by_quarter"]
        figures = {
            "teams": by_size,
            "cost_ratio": {n: f["ms_per_step_mean"] / first for n, f in by_size.items()},
            "isam2_ratio": {
                n: f["isam2_ms_mean"] / by_size[str(sizes[0])]["isam2_ms_mean"]
                for n, f in by_size.items()
            },
            "cpu_cost_ratio": {
                n: f["cpu_ms_per_step_mean"] / by_size[str(sizes[0])]["cpu_ms_per_step_mean"]
                for n, f in by_size.items()
            },
            "last_quarter_cost_ratio": {
                n: f["ms_per_step_by_quarter"][-1] / first_quarters[-1] for n, f in by_size.items()
            },
        }
    emit(figures, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
