"""A mission's team figures in one process (``launch.in_process``, lockstep): the team's
mean position error of the final maps (as ``uwmap run`` scores them: every vertex a robot
holds against the truth, averaged over robots), the inter-robot edges found, the images
sent and the bytes the agents handed their modems. For comparing link settings quickly
(the shared channel's broadcast against per-peer copies, say) before one ``uwmap run``.

    .venv/bin/python bench/team_figures.py --set link.topology=shared --set link.mac=tdma
    .venv/bin/python bench/team_figures.py --mission team8 --set link.topology=shared
    .venv/bin/python bench/team_figures.py --set link.topology=shared --seeds 0,1,2
    .venv/bin/python bench/team_figures.py --mission realistic --strategy gain \
        --set link.rate_bps=600 --seeds 0,1,2 --json bench/results/realistic_600_gain.json

One mission's figures move with any change to what goes when (an image sent a step
earlier finds other edges): on the shared channel under TDMA, one ack envelope a step
instead of three moved the error by 0.08 px one way on one seed and the other way on
the next.
``--seeds`` runs the mission once per seed (``link.seed`` and ``camera.seed``, as ``uwmap
sweep`` does) and prints each seed's figures and their mean. ``--strategy`` is applied as
``uwmap run --strategy`` applies it (``full`` on an unlimited link). A change meant only to
save time should leave these figures exactly as they were.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from figures import emit

from uwmap.launch.evaluation import map_errors, team_errors
from uwmap.launch.in_process import TeamRun, run_team
from uwmap.launch.results import load_map
from uwmap.launch.run import mission_for_strategy
from uwmap.launch.sweep import seed_overrides
from uwmap.mission.loading import builtin_missions, load_mission
from uwmap.robot_agent.outputs import write_outputs


def team_figures(mission, out: Path) -> dict:
    """Run ``mission`` in this process and score its final maps (outputs written to
    ``out``)."""
    t0 = time.perf_counter()
    run = run_team(mission)
    wall_s = time.perf_counter() - t0
    return {**run_figures(run, mission, out), "wall_s": round(wall_s, 1)}


def final_maps(run: TeamRun, mission, out: Path) -> dict:
    """Each agent's final map as ``uwmap run`` scores it (written to ``out`` and read
    back): robot -> {(owner, vertex): (x_px, y_px, heading_rad)}."""
    starts = {r.id: r.path.start_step for r in mission.robots}
    maps = {}
    for robot, agent in run.agents.items():
        write_outputs(out, agent, start_steps=starts, step_s=mission.clock.step_s)
        maps[robot], _ = load_map(out, robot, mission)
    return maps


def run_figures(run: TeamRun, mission, out: Path) -> dict:
    """The team's figures from the agents of a finished in-process ``run``."""
    truth = run.truth_poses()
    maps = {
        robot: map_errors(estimate, truth)
        for robot, estimate in final_maps(run, mission, out).items()
    }
    errors = team_errors(maps)
    outboxes = {r: a.state.outbox.counters for r, a in run.agents.items()}
    return {
        "position_error_px": errors["position_error_px"]["mean"],
        "inter_robot_edges": sum(
            a.state.counters.found_edges.get("inter_robot", 0) for a in run.agents.values()
        ),
        "images_sent": sum(o.images_sent for o in outboxes.values()),
        "images_received": sum(a.state.counters.images_received for a in run.agents.values()),
        "bytes_sent": sum(o.bytes_sent for o in outboxes.values()),
        "recovery_bytes": sum(o.recovery_bytes for o in outboxes.values()),
        "vertices_held_min": min(len(a.state.graph.vertices()) for a in run.agents.values()),
        "composed_updates": sum(a.state.counters.composed_updates for a in run.agents.values()),
        "graph_messages_sent": sum(o.graph_messages_sent for o in outboxes.values()),
        "acks_sent": sum(o.acks_sent for o in outboxes.values()),
        "resent_msgs": sum(o.resent_msgs for o in outboxes.values()),
        "repaired_msgs": sum(o.repaired_msgs for o in outboxes.values()),
        "steps": run.steps,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mission", default=None, help="a built-in mission's name or a file")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--seeds", default=None, help="e.g. 0,1,2: one run per seed, and the mean")
    parser.add_argument("--strategy", default=None, help="none, full, multi or gain")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the figures here")
    args = parser.parse_args()
    path = builtin_missions().get(args.mission, args.mission)
    if args.seeds is None:
        runs = {None: args.set}
    else:
        seeds = [int(seed) for seed in args.seeds.split(",")]
        runs = {s: [*args.set, *seed_overrides(s)] for s in seeds}
    rows = {}
    for seed, sets in runs.items():
        with tempfile.TemporaryDirectory() as folder:
            mission = mission_for_strategy(load_mission(path, sets), args.strategy)
            rows[seed] = team_figures(mission, Path(folder))
    if args.seeds is not None:
        rows["mean"] = {
            key: float(np.mean([r[key] for r in rows.values()])) for key in rows[seeds[0]]
        }
    for seed, figures in rows.items():
        if seed is not None:
            print(f"seed {seed}:" if seed != "mean" else "mean:")
        for key, value in figures.items():
            print(f"{key}: {np.round(value, 6) if isinstance(value, float) else value}")
    if args.json is not None:
        emit(
            {"mission": mission.name, **{str(k): v for k, v in rows.items()}}, args.json, show=False
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
