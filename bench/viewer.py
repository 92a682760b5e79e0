"""Viewer cost per step of a realistic agent: RerunViewer (headless, to an .rrd) vs NullViewer.

python bench/viewer.py --json OUT

The agent of the reference mission: 438 steps, one new tile per step (JPEG q30, 128 px),
every held tile moved every 10 steps (a re-optimization), the joint graph (4 robots'
vertices, growing to ~1000 edges) logged every step, plus pose, three peers' trajectories,
truth and an event now and then. Only the viewer calls are timed; building the inputs is
the agent's own work either way. Checks the logging budget: <= 20% more wall time.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from figures import emit

from uwmap.common.vertex import VertexRef
from uwmap.viewer import NullViewer, Viewer

STEPS = 438
MOVE_EVERY = 10
FINAL_EDGES = 1000
ROBOTS = (1, 2, 3, 4)
ROBOT = 1


def mission_inputs(seed: int = 0) -> dict:
    """Trajectories and tile JPEGs, made once (not timed)."""
    rng = np.random.default_rng(seed)
    t = np.arange(STEPS, dtype=np.float64)
    paths = {
        r: np.stack([500 + 900 * r + 300 * np.sin(t / 40 + r), 400 + 6 * t], axis=1) for r in ROBOTS
    }
    scene = cv2.GaussianBlur(rng.integers(0, 255, (512, 512), dtype=np.uint8), (0, 0), 3)
    quality = [cv2.IMWRITE_JPEG_QUALITY, 30]
    jpegs = [
        cv2.imencode(".jpg", np.roll(scene, (3 * i, 5 * i), (0, 1))[:128, :128], quality)[1]
        for i in range(STEPS)
    ]
    return {"paths": paths, "jpegs": [j.tobytes() for j in jpegs], "rng": rng}


def run_agent(viewer: Viewer, inputs: dict) -> float:
    """Seconds spent in viewer calls over the whole mission (close included)."""
    paths, jpegs, rng = inputs["paths"], inputs["jpegs"], inputs["rng"]
    vertices: dict[VertexRef, tuple[float, float]] = {}
    edges: list = []
    held: list[VertexRef] = []
    spent = 0.0
    for step in range(STEPS):
        for r in ROBOTS:  # the joint graph: every robot's vertex of this step
            vertices[VertexRef(r, step)] = tuple(paths[r][step])
        while len(edges) < FINAL_EDGES * (step + 1) / STEPS:
            n = len(edges)
            kind = "incremental" if n % 10 < 8 else ("loop" if n % 10 == 8 else "inter_robot")
            a = VertexRef(ROBOTS[n % 4], max(0, step - 1))
            b = VertexRef(ROBOTS[(n + (kind == "inter_robot")) % 4], step)
            edges.append((a, b, kind))
        ref = VertexRef(ROBOT, step)
        held.append(ref)
        x, y = paths[ROBOT][step]
        heading = math.atan2(6.0, 1.0)
        moves = None
        if step % MOVE_EVERY == MOVE_EVERY - 1:
            jitter = rng.normal(0, 2.0, (len(held), 2))  # every estimate moves > tolerance
            moves = {
                h: (paths[ROBOT][h.vertex][0] + dx, paths[ROBOT][h.vertex][1] + dy, heading, 1.0)
                for h, (dx, dy) in zip(held, jitter, strict=True)
            }
        peers = {r: paths[r][: step + 1] for r in ROBOTS if r != ROBOT}

        start = time.perf_counter()
        viewer.set_step(step, float(step))
        viewer.log_tile(ROBOT, ref, jpegs[step], 128, (x, y, heading, 1.0))
        if moves is not None:
            viewer.move_tiles(ROBOT, moves)
        viewer.log_graph(ROBOT, vertices, edges)
        viewer.log_pose(ROBOT, x, y, heading)
        viewer.log_peer_trajectories(ROBOT, peers)
        viewer.log_truth(ROBOT, paths[ROBOT][: step + 1])
        if step % 5 == 0:
            viewer.log_event(f"robot {ROBOT}: image {step} sent", "INFO")
        spent += time.perf_counter() - start
    start = time.perf_counter()
    viewer.close()
    return spent + time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from uwmap.viewer.recording import recording_id_for
    from uwmap.viewer.rerun_viewer import RerunViewer

    rerun_s, null_s, rrd_bytes = [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            path = Path(tmp) / f"agent_{repeat}.rrd"
            viewer = RerunViewer(recording_id_for("bench", str(repeat)), process="agent_1",
                                 save_paths=[path])  # fmt: skip
            rerun_s.append(run_agent(viewer, mission_inputs()))
            rrd_bytes = path.stat().st_size
            null_s.append(run_agent(NullViewer(), mission_inputs()))
    result = {
        "steps": STEPS,
        "tiles": STEPS,
        "edges": FINAL_EDGES,
        "ms_per_step_rerun": 1e3 * statistics.median(rerun_s) / STEPS,
        "ms_per_step_null": 1e3 * statistics.median(null_s) / STEPS,
        "rrd_bytes": rrd_bytes,
    }
    emit(result, args.json)


if __name__ == "__main__":
    main()
