"""A team's map error and inter-robot edges, the whole team in this process (lockstep).

    .venv/bin/python bench/accuracy.py --mission paper --strategy multi

The figures ``uwmap run`` reports, from the same agents' final maps: each robot's map
error (mean over the vertices it holds, of every robot, against the truth) averaged over
the robots, and the inter-robot edges the agents found. A change meant to save time
should leave them as they were.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from figures import emit  # noqa: E402

from uwmap.common.vertex import VertexRef  # noqa: E402
from uwmap.launch.in_process import TeamRun, run_team  # noqa: E402
from uwmap.launch.run import mission_for_strategy  # noqa: E402
from uwmap.mission.loading import load_mission  # noqa: E402


def team_figures(run: TeamRun) -> dict:
    """Map error averaged over the robots and inter-robot edges found, as a run's."""
    truth = {VertexRef(p.robot, v): p.xy_px[v] for p in run.paths for v in range(p.frames)}
    per_robot = {}
    for robot, agent in run.agents.items():
        estimate = agent.state.graph.final_estimate()
        errors = [
            float(np.hypot(*(xyt[:2] - truth[r]))) for r, xyt in estimate.items() if r in truth
        ]
        per_robot[robot] = float(np.mean(errors))
    edges = sum(a.state.counters.found_edges.get("inter_robot", 0) for a in run.agents.values())
    return {
        "position_error_px_mean": float(np.mean(list(per_robot.values()))),
        "inter_robot_edges": edges,
        "per_robot_px": {str(r): e for r, e in per_robot.items()},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mission", default=None, help="mission name or file (default: paper)")
    parser.add_argument("--strategy", default="multi")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures here")
    args = parser.parse_args()
    mission = mission_for_strategy(load_mission(args.mission, args.set), args.strategy)
    started = time.perf_counter()
    run = run_team(mission)
    figures = {
        "mission": mission.name,
        "strategy": args.strategy,
        **team_figures(run),
        "wall_s": time.perf_counter() - started,
    }
    emit(figures, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
