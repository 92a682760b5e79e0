"""Benchmark of mosaic_source: scene generation time, frame rendering time, JPEG size of the
frames at quality 30 (generated scene and the real photo) and the team's path statistics.

    .venv/bin/python bench/source.py --json bench/results/source.json

Seed paper: 1581 frames, longest path 438, 513 steps, 30.68 px per step, 2.314 back edges per
vertex; a 128x128 frame as JPEG q30 about 1,213 bytes (std 347).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import cv2
import numpy as np
from figures import emit

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.mission.path_stats import path_stats
from uwmap.mission.paths import Pose, team_paths
from uwmap.mosaic_source.camera import camera_from_config
from uwmap.mosaic_source.scene import generate_scene
from uwmap.mosaic_source.scene_cache import read_scene_file

PHOTO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "seabed_sand_1920x1080.png"
PHOTO_FRAMES = 500


def jpeg_bytes(frame: np.ndarray, quality: int) -> int:
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return len(data)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_mission_args(parser)
    parser.add_argument("--json", metavar="OUT", help="also write the figures to this file")
    args = parser.parse_args()
    mission = mission_from_args(args)
    scene_cfg, frame_px = mission.scene, mission.camera.frame_px
    quality = mission.strategy.jpeg_quality

    start = time.perf_counter()
    scene = generate_scene(
        width_px=scene_cfg.width_px, height_px=scene_cfg.height_px, seed=scene_cfg.seed
    )
    scene_gen_s = time.perf_counter() - start

    paths = team_paths(
        mission.robots, width_px=scene.shape[1], height_px=scene.shape[0], frame_px=frame_px
    )
    camera = camera_from_config(mission.camera)
    sizes, render_s = [], 0.0
    for path in paths:
        for vertex in range(path.frames):
            start = time.perf_counter()
            frame = camera.render(
                scene, path.pose(vertex), robot=path.robot, step=path.start_step + vertex
            )
            render_s += time.perf_counter() - start
            sizes.append(jpeg_bytes(frame, quality))

    # the real photo through the same camera, at random poses that keep the frame inside
    photo = read_scene_file(PHOTO, min_width_px=2 * frame_px, min_height_px=2 * frame_px)
    rng = np.random.default_rng(0)
    margin = frame_px * math.sqrt(2) / 2 + 2
    photo_sizes = []
    for n in range(PHOTO_FRAMES):
        pose = Pose(
            float(rng.uniform(margin, photo.shape[1] - margin)),
            float(rng.uniform(margin, photo.shape[0] - margin)),
            float(rng.uniform(-math.pi, math.pi)),
            1.0,
        )
        photo_sizes.append(jpeg_bytes(camera.render(photo, pose, robot=1, step=n), quality))

    stats = path_stats(paths, frame_px)
    result = {
        "scene_gen_s": round(scene_gen_s, 3),
        "frame_ms": round(1000 * render_s / len(sizes), 4),
        "jpeg_q30_mean_bytes": round(float(np.mean(sizes)), 1),
        "jpeg_q30_std_bytes": round(float(np.std(sizes)), 1),
        "jpeg_q30_mean_bytes_photo": round(float(np.mean(photo_sizes)), 1),
        "frames": stats.frames,
        "longest_path": stats.longest_path,
        "steps": stats.steps,
        "mean_px_per_step": round(stats.mean_px_per_step, 3),
        "back_edges_per_vertex": round(stats.back_edges_per_vertex, 3),
    }
    extra = {
        "jpeg_q30_std_bytes_photo": round(float(np.std(photo_sizes)), 1),
        "back_edges_std": round(stats.back_edges_std, 3),
        "inter_robot_overlapping_pairs": stats.inter_robot_pairs,
    }
    emit(result | {"extra": extra}, args.json and Path(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
