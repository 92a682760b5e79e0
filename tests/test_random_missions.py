"""``uwmap mission random``: valid missions of every kind, within the scene, that run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import run_uwmap

from uwmap.common.errors import MissionError
from uwmap.mission.loading import load_mission
from uwmap.mission.paths import mission_paths
from uwmap.mission.random_mission import PATH_KINDS, random_mission

SAND = Path(__file__).resolve().parents[2] / "shared" / "data" / "seabed_sand_1920x1080.png"


def test_fifty_random_missions_are_valid_and_inside_their_scene():
    kinds, sizes, starts = set(), set(), set()
    for seed in range(50):
        mission = random_mission(seed, max_frames=60)
        width, height = mission.scene.width_px, mission.scene.height_px
        half = mission.camera.frame_px / 2
        for path in mission_paths(mission).values():
            assert (path.xy_px >= half - 1e-6).all()
            assert (path.xy_px[:, 0] <= width - half).all()
            assert (path.xy_px[:, 1] <= height - half).all()
            assert 1 <= path.frames <= 60
        kinds |= {robot.path.kind for robot in mission.robots}
        sizes.add(len(mission.robots))
        starts |= {robot.path.start_step > 0 for robot in mission.robots}
    assert kinds == set(PATH_KINDS)
    assert min(sizes) == 2 and max(sizes) == 16
    assert starts == {True, False}  # some start late


def test_a_random_mission_is_the_same_for_the_same_seed_and_round_trips(tmp_path):
    out = tmp_path / "m.toml"
    made = run_uwmap("mission", "random", "--seed", "7", "--robots", "3", "--out", str(out))
    assert made.returncode == 0, made.stderr
    again = run_uwmap("mission", "random", "--seed", "7", "--robots", "3")
    assert again.stdout == out.read_text()
    assert len(load_mission(out).robots) == 3


def test_a_team_too_large_or_a_scene_too_small_is_one_line(tmp_path):
    refused = run_uwmap("mission", "random", "--seed", "1", "--robots", "17")
    assert refused.returncode == 2 and "2 to 16 robots" in refused.stderr
    tiny = tmp_path / "tiny.png"
    import cv2

    cv2.imwrite(str(tiny), np.zeros((300, 300), np.uint8))
    small = run_uwmap("mission", "random", "--seed", "1", "--scene", str(tiny))
    assert small.returncode == 2 and "four frames" in small.stderr
    with pytest.raises(MissionError):
        random_mission(1, robots=1)


@pytest.mark.skipif(not SAND.is_file(), reason=f"{SAND} is absent (the shared sea-floor photo)")
def test_a_random_mission_over_a_photo_keeps_to_the_photo():
    from uwmap.mission.model import SceneConfig
    from uwmap.mission.scene_size import scene_size_px

    size = scene_size_px(SceneConfig(kind="file", path=str(SAND)))
    assert size == (1920, 1080)
    mission = random_mission(3, scene_path=str(SAND), scene_size_px=size, max_frames=40)
    for path in mission_paths(mission).values():
        assert (path.xy_px[:, 0] < 1920).all() and (path.xy_px[:, 1] < 1080).all()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_random_missions_run_as_real_processes(tmp_path, seed):
    mission = tmp_path / "random.toml"
    made = run_uwmap(
        "mission", "random", "--seed", str(seed), "--robots", str(2 + seed % 3),
        "--frames", "40", "--out", str(mission),
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    ran = run_uwmap(
        "run", "--mission", str(mission), "--quiet", "--no-recording",
        "--out", str(tmp_path / "run"), timeout_s=600,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["mission_ended"] and metrics["position_error_px"]["mean"] is not None
