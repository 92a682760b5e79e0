"""Paths: generators at the robot's speed, heading along travel, the seed's statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uwmap.common.errors import MissionError
from uwmap.mission.loading import load_mission
from uwmap.mission.model import PathConfig
from uwmap.mission.path_stats import back_edges, path_stats
from uwmap.mission.paths import mission_steps, path_from_config, team_paths

SCENE = {"width_px": 4416, "height_px": 3312, "frame_px": 128}


def test_default_mission_reproduces_the_seed_statistics() -> None:
    mission = load_mission()
    paths = team_paths(mission.robots, **SCENE)
    stats = path_stats(paths, 128)
    seed = {
        "frames": 1581,
        "longest_path": 438,
        "steps": 513,
        "mean_px_per_step": 30.68,
        "back_edges_per_vertex": 2.314,
    }
    for name, value in seed.items():
        assert getattr(stats, name) == pytest.approx(value, rel=0.02), name
    assert stats.inter_robot_pairs > 0  # the robots cross each other's tracks
    assert all((back_edges(p, 128) > 2).any() for p in paths[2:])  # and loops exist


@pytest.mark.parametrize(
    "config",
    [
        PathConfig(kind="lawnmower", center_px=(1000, 800), size_px=(900, 500), lanes=3),
        PathConfig(kind="loop", center_px=(1000, 800), size_px=(900, 500), laps=2),
        PathConfig(kind="figure_eight", center_px=(1000, 800), size_px=(900, 500)),
        PathConfig(kind="spiral", center_px=(1000, 800), size_px=(900, 900), turns=3),
        PathConfig(waypoints_px=[(300, 300), (900, 300), (900, 1000)], speed_px_per_step=20),
    ],
)
def test_generators_travel_at_speed_and_head_along_travel(config: PathConfig) -> None:
    path = path_from_config(1, config, **SCENE)
    steps = np.diff(path.xy_px, axis=0)
    assert np.allclose(np.hypot(*steps.T), config.speed_px_per_step)
    travel = np.arctan2(steps[:, 1], steps[:, 0])
    turn = np.angle(np.exp(1j * (path.heading_rad[1:] - travel)))
    assert np.abs(turn).max() < 0.5  # the heading is the tangent, between two chords


def test_start_step_frames_and_heading_sign() -> None:
    config = PathConfig(waypoints_px=[(300, 300), (300, 900)], start_step=7, frames=10)
    path = path_from_config(3, config, **SCENE)
    assert path.frames == 10 and path.vertex_at(6) is None and path.vertex_at(7) == 0
    assert path.vertex_at(16) == 9 and path.vertex_at(17) is None
    assert np.allclose(path.heading_rad, math.pi / 2)  # travelling down the image (+y)
    assert mission_steps([path]) == 17 and mission_steps([path], max_steps=5) == 5


def test_a_path_leaving_the_scene_is_a_mission_error_naming_the_robot() -> None:
    config = PathConfig(waypoints_px=[(300, 300), (4410, 300)])
    with pytest.raises(MissionError, match=r"robot 7: path leaves the 4416x3312 px scene"):
        path_from_config(7, config, **SCENE)
    with pytest.raises(MissionError, match="robot 2: path holds"):
        path_from_config(2, PathConfig(waypoints_px=[(300, 300), (400, 300)], frames=50), **SCENE)


def test_a_photo_scene_places_the_paths_by_the_photos_own_size(tmp_path) -> None:
    """Every process checks the paths against the photo's own size, not the mission's
    default scene size: a path beyond the default width on a wider photo is valid."""
    import cv2

    from uwmap.mission.paths import mission_paths

    photo = tmp_path / "floor.png"
    rng = np.random.default_rng(3)
    cv2.imwrite(str(photo), rng.integers(0, 255, (400, 5000), dtype=np.uint8))
    robots = "".join(
        f'[[robots]]\nid = {r}\n[robots.path]\nkind = "waypoints"\n'
        f"waypoints_px = [[{x0}, 200.0], [{x0 + 300}, 200.0]]\nspeed_px_per_step = 10.0\n"
        for r, x0 in ((1, 4400.0), (2, 4500.0))
    )
    mission_file = tmp_path / "wide.toml"
    mission_file.write_text(f'[scene]\nkind = "file"\npath = "{photo}"\n{robots}')
    mission = load_mission(mission_file)
    by_file = mission_paths(mission)  # the agent's and the launcher's view
    as_loaded = mission_paths(mission, (5000, 400))  # the source's
    assert all(np.allclose(by_file[r].xy_px, as_loaded[r].xy_px) for r in (1, 2))
    photo.write_bytes(b"not an image")
    with pytest.raises(MissionError, match="not a readable"):
        mission_paths(load_mission(mission_file))
    photo.write_bytes(b"")  # an empty file, and a folder, are refused as plainly
    with pytest.raises(MissionError, match="not a readable"):
        mission_paths(load_mission(mission_file))
    photo.unlink()
    photo.mkdir()
    with pytest.raises(MissionError, match="not a file"):
        mission_paths(load_mission(mission_file))


@pytest.mark.parametrize("size", [(512, 512), (600, 2000), (1920, 1080), (8000, 6000)])
def test_the_reference_paths_fit_any_scene_size(size) -> None:
    """The paper mission's paths are written for 4416 x 3312 px; on a scene of any other
    size (four frames a side up) they fit inside it, as many frames as the shorter path
    holds, at the same speed."""
    from uwmap.mission.paths import mission_paths

    reference = load_mission(None, [])
    fitted = load_mission(None, [f"scene.width_px={size[0]}", f"scene.height_px={size[1]}"])
    paths = mission_paths(fitted)  # raises if a footprint left the scene
    for robot in reference.robots:
        path = paths[robot.id]
        assert 1 <= path.frames <= robot.path.frames
        steps = np.hypot(*np.diff(path.xy_px, axis=0).T)
        assert np.allclose(steps, robot.path.speed_px_per_step, rtol=1e-6)


def test_on_its_own_size_the_reference_mission_is_as_written() -> None:
    from uwmap.mission.paths import fitted_robots

    mission = load_mission(None, [])
    assert fitted_robots(mission, (4416, 3312)) == list(mission.robots)


def test_mission_fit_writes_the_paths_a_photo_run_flies(tmp_path) -> None:
    import cv2
    from helpers import run_uwmap

    from uwmap.mission.paths import mission_paths

    photo = tmp_path / "floor.png"
    cv2.imwrite(str(photo), np.random.default_rng(1).integers(0, 255, (900, 1300), np.uint8))
    out = tmp_path / "fitted.toml"
    made = run_uwmap("mission", "fit", str(photo), "--out", str(out))
    assert made.returncode == 0, made.stderr
    assert "fitted to 1300x900 px" in made.stdout
    written = mission_paths(load_mission(out))
    on_photo = mission_paths(load_mission(None, ["scene.kind=file", f"scene.path={photo}"]))
    for robot, path in on_photo.items():
        assert np.allclose(written[robot].xy_px, path.xy_px)
