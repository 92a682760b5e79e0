"""Benchmark of mosaic_source: scene generation time, frame rendering time, JPEG size of the
frames at quality 30 (generated scene and the real photo) and the team's path statistics;
and the per-frame cost of the realistic camera (the built-in ``realistic`` and ``murky``
missions' cameras and vehicles, every frame of the team flown in step order).

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 .venv/bin/python bench/source.py \
        --json bench/results/source.json
    .venv/bin/python bench/source.py --mission realistic  # frame_ms of that camera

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
from uwmap.mission.loading import load_mission
from uwmap.mission.model import Mission
from uwmap.mission.path_stats import path_stats
from uwmap.mission.paths import Pose, RobotPath, team_paths
from uwmap.mosaic_source.camera import camera_from_config
from uwmap.mosaic_source.scene import generate_scene
from uwmap.mosaic_source.scene_cache import read_scene_file
from uwmap.mosaic_source.vehicle import fly

PHOTO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "seabed_sand_1920x1080.png"
PHOTO_FRAMES = 500


def jpeg_bytes(frame: np.ndarray, quality: int) -> int:
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return len(data)


def render_times_ms(
    mission: Mission, scene: np.ndarray, paths: list[RobotPath], quality: int
) -> tuple[np.ndarray, list[int]]:
    """Each frame's render time (ms) and JPEG size with the mission's camera on its vehicle,
    each robot's frames in step order (auto-exposure follows them)."""
    camera = camera_from_config(mission.camera, mission.vehicle, step_s=mission.clock.step_s)
    times, sizes = [], []
    for path in (fly(p, mission.vehicle) for p in paths):
        for vertex in range(path.frames):
            vx, vy = path.velocity_px[vertex]
            start = time.perf_counter()
            frame = camera.render(
                scene,
                path.pose(vertex),
                robot=path.robot,
                step=path.start_step + vertex,
                roll_rad=float(path.roll_rad[vertex]),
                pitch_rad=float(path.pitch_rad[vertex]),
                velocity_px=(float(vx), float(vy)),
            )
            times.append(1000 * (time.perf_counter() - start))
            sizes.append(jpeg_bytes(frame, quality))
    return np.array(times), sizes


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
    times, sizes = render_times_ms(mission, scene, paths, quality)
    camera = camera_from_config(mission.camera, mission.vehicle, step_s=mission.clock.step_s)

    # the realistic cameras, whatever the mission: same scene, same paths
    realism = {}
    for name in ("realistic", "murky"):
        ms, jpeg = render_times_ms(load_mission(name), scene, paths, quality)
        realism[name] = {
            f"{name}_render_ms_mean": round(float(ms.mean()), 4),
            f"{name}_render_ms_p95": round(float(np.percentile(ms, 95)), 4),
            f"{name}_jpeg_q30_mean_bytes": round(float(np.mean(jpeg)), 1),
        }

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
        "frame_ms": round(float(times.mean()), 4),
        "realistic_render_ms_mean": realism["realistic"]["realistic_render_ms_mean"],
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
        **realism["realistic"],
        **realism["murky"],
    }
    emit(result | {"extra": extra}, args.json and Path(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
