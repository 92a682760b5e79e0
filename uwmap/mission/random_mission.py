"""Random valid missions (``uwmap mission random``): to try the system off the reference
mission. Pure: a seed in, a ``Mission`` out.

Each robot gets a path of a random kind (waypoints, lawnmower, loop, figure-eight, spiral),
size, rotation, speed, start step and altitude, drawn until the whole path lies inside the
scene with a frame's margin (``mission_paths`` is the judge, as it is for every process).
"""

from __future__ import annotations

import math

import numpy as np

from uwmap.common.errors import MissionError
from uwmap.mission.loading import load_mission
from uwmap.mission.model import Mission
from uwmap.mission.paths import mission_paths

PATH_KINDS = ("waypoints", "lawnmower", "loop", "figure_eight", "spiral")
MIN_ROBOTS, MAX_ROBOTS = 2, 16
DRAWS_PER_ROBOT = 200  # a path that leaves the scene is drawn again


def random_mission(
    seed: int,
    *,
    robots: int | None = None,
    scene_path: str | None = None,
    scene_size_px: tuple[int, int] | None = None,
    max_frames: int = 400,
) -> Mission:
    """A valid random mission over the generated scene (of ``scene_size_px`` if given,
    else the default size), or the photo at ``scene_path`` (whose ``scene_size_px`` the
    caller gives), of ``robots`` robots (default: 2 to 16, drawn). Each robot takes at most
    ``max_frames`` frames."""
    rng = np.random.default_rng(seed)
    count = int(rng.integers(MIN_ROBOTS, MAX_ROBOTS + 1)) if robots is None else robots
    if not MIN_ROBOTS <= count <= MAX_ROBOTS:
        raise MissionError(f"--robots {count}: a team has {MIN_ROBOTS} to {MAX_ROBOTS} robots")
    overrides = [f"name=random-{seed}"]
    if scene_path is not None:
        overrides += ["scene.kind=file", f"scene.path={scene_path}"]
    elif scene_size_px is not None:
        overrides += [f"scene.width_px={scene_size_px[0]}", f"scene.height_px={scene_size_px[1]}"]
    base = load_mission(None, overrides)
    width, height = scene_size_px or (base.scene.width_px, base.scene.height_px)
    frame = base.camera.frame_px
    if min(width, height) < 4 * frame:
        raise MissionError(
            f"scene {width}x{height} px: a random mission needs at least four frames "
            f"({4 * frame} px) a side"
        )
    data = base.model_dump()
    data["robots"] = []
    for robot in range(1, count + 1):
        for _ in range(DRAWS_PER_ROBOT):
            path = _random_path(rng, width, height, frame, max_frames)
            trial = Mission.model_validate({**data, "robots": [{"id": robot, "path": path}]})
            try:
                mission_paths(trial, (width, height))
            except MissionError:
                continue
            data["robots"].append({"id": robot, "path": path})
            break
        else:
            raise MissionError(f"no path for robot {robot} fits the {width}x{height} px scene")
    return Mission.model_validate(data)


def _random_path(
    rng: np.random.Generator, width: int, height: int, frame: int, max_frames: int
) -> dict:
    """One path's settings, roughly inside the scene (the caller checks it exactly)."""
    kind = PATH_KINDS[int(rng.integers(len(PATH_KINDS)))]
    margin = frame  # the frame's footprint, at up to twice the altitude, stays inside
    span_x, span_y = width - 2 * margin, height - 2 * margin
    size = (
        float(rng.uniform(0.15, 0.8) * span_x),
        float(rng.uniform(0.15, 0.8) * span_y),
    )
    center = (
        float(rng.uniform(margin + size[0] / 2, width - margin - size[0] / 2)),
        float(rng.uniform(margin + size[1] / 2, height - margin - size[1] / 2)),
    )
    speed = float(rng.uniform(0.05, 0.35) * frame)  # consecutive frames overlap 65-95%
    path: dict = {
        "kind": kind,
        "speed_px_per_step": round(speed, 2),
        "start_step": int(rng.choice([0, 0, rng.integers(0, max_frames // 2 + 1)])),
        "frames": int(rng.integers(1, max_frames + 1)),
        "altitude": round(float(rng.uniform(0.8, 1.25)), 3),
    }
    if kind == "waypoints":
        count = int(rng.integers(2, 6))
        points = [
            (
                round(float(rng.uniform(margin, width - margin)), 1),
                round(float(rng.uniform(margin, height - margin)), 1),
            )
            for _ in range(count)
        ]
        path["waypoints_px"] = points
        return path
    path["center_px"] = (round(center[0], 1), round(center[1], 1))
    path["size_px"] = (round(size[0], 1), round(size[1], 1))
    path["rotation_rad"] = round(float(rng.uniform(-math.pi, math.pi)), 3)
    if kind == "lawnmower":
        path["lanes"] = int(rng.integers(2, 7))
    elif kind == "spiral":
        path["turns"] = round(float(rng.uniform(1.0, 4.0)), 2)
    else:
        path["laps"] = int(rng.integers(1, 3))
    return path
