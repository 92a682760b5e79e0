"""Benchmark of one robot agent on the default mission, its peers' traffic simulated.

All four agents run in this one process (single-threaded, ``launch.in_process``), fed with
the frames the source's camera renders and linked by the link shaper's pure core, so robot
1 sees the traffic it would see in a real run; only robot 1's steps are timed. Prints and writes
``{"ms_per_step_mean", "ms_per_step_p95", "registrations_per_step", "isam2_ms_mean",
"loop_search_ms_mean"}`` plus robot 1's final position error against the truth.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/agent.py --json bench/results/agent.json
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy is imported: one core, as in a run

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from figures import emit  # noqa: E402

from uwmap.common.vertex import VertexRef  # noqa: E402
from uwmap.launch.in_process import run_team  # noqa: E402
from uwmap.mission.loading import load_mission  # noqa: E402

cv2.setNumThreads(1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures here")
    parser.add_argument("--mission", default=None, help="mission file (default: paper)")
    parser.add_argument("--robot", type=int, default=1, help="the robot that is timed")
    parser.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    args = parser.parse_args()

    overrides = [f"clock.max_steps={args.steps}"] if args.steps is not None else []
    mission = load_mission(args.mission, overrides)
    started = time.perf_counter()
    run = run_team(mission)  # the agent times its own steps (state.times.step_ms)
    wall_s = time.perf_counter() - started
    agent, paths, steps = run.agents[args.robot], run.paths, run.steps
    times = agent.state.times
    timed = times.step_ms
    estimate = agent.state.graph.final_estimate()
    errors = [
        float(np.hypot(*(estimate[VertexRef(p.robot, v)][:2] - p.xy_px[v])))
        for p in paths
        for v in range(p.frames)
        if VertexRef(p.robot, v) in estimate
    ]
    figures = {
        "ms_per_step_mean": float(np.mean(timed)),
        "ms_per_step_p95": float(np.percentile(timed, 95)),
        "registrations_per_step": float(np.mean(times.registrations)),
        "isam2_ms_mean": float(np.mean(times.isam2_ms)),
        "loop_search_ms_mean": float(np.mean(times.loop_search_ms)),
        "steps": steps,
        "robot": args.robot,
        "vertices_held": len(estimate),
        "position_error_px_mean": float(np.mean(errors)) if errors else None,
        "inter_robot_edges": agent.state.graph.counters.accepted.get("inter_robot", 0),
        "wall_s_all_agents": wall_s,
    }
    emit(figures, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
