"""Benchmark of one robot agent on the default mission, its peers' traffic simulated.

All four agents run in this one process (single-threaded), fed with the frames the
source's camera renders and linked by the link shaper's pure core, so robot 1 sees the
traffic it would see in a real run; only robot 1's steps are timed. Prints and writes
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
from uwmap.link_shaper.factory import shaper_from_link_config  # noqa: E402
from uwmap.mission.loading import load_mission  # noqa: E402
from uwmap.mission.paths import mission_steps, team_paths  # noqa: E402
from uwmap.mosaic_source.camera import camera_from_config  # noqa: E402
from uwmap.mosaic_source.scene_cache import cache_dir, cached_scene  # noqa: E402
from uwmap.robot_agent.build import build_agent  # noqa: E402

cv2.setNumThreads(1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures here")
    parser.add_argument("--mission", default=None, help="mission file (default: paper)")
    parser.add_argument("--robot", type=int, default=1, help="the robot that is timed")
    parser.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    args = parser.parse_args()

    mission = load_mission(args.mission)
    scene_cfg = mission.scene
    scene = cached_scene(
        width_px=scene_cfg.width_px,
        height_px=scene_cfg.height_px,
        seed=scene_cfg.seed,
        directory=cache_dir(scene_cfg.cache_dir),
    )
    paths = team_paths(
        mission.robots,
        width_px=scene_cfg.width_px,
        height_px=scene_cfg.height_px,
        frame_px=mission.camera.frame_px,
    )
    camera = camera_from_config(mission.camera)
    shaper = shaper_from_link_config(mission.link, mission.robot_ids, mission.clock.step_s)
    agents = {r: build_agent(mission, r) for r in mission.robot_ids}
    steps = mission_steps(paths, mission.clock.max_steps)
    if args.steps is not None:
        steps = min(steps, args.steps)

    timed: list[float] = []
    started = time.perf_counter()
    for k in range(steps):
        t_s = k * mission.clock.step_s
        output = shaper.advance(k, t_s)
        received: dict[int, list[bytes]] = {r: [] for r in agents}
        for dst, raw in output.deliveries:
            received[dst].append(raw)
        backlogs = {b.robot: b for b in output.backlogs}
        for path in paths:
            agent = agents[path.robot]
            vertex = path.vertex_at(k)
            frame = None
            if vertex is not None:
                image = camera.render(scene, path.pose(vertex), robot=path.robot, step=k)
                frame = (vertex, t_s, image)
            t0 = time.perf_counter()
            out = agent.step(
                k, frame=frame, received=received[path.robot], backlog=backlogs.get(path.robot)
            )
            if path.robot == args.robot:
                timed.append((time.perf_counter() - t0) * 1e3)
            for envelope in out:
                shaper.offer(path.robot, envelope.encode())
    wall_s = time.perf_counter() - started

    agent = agents[args.robot]
    times = agent.state.times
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
