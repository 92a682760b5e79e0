"""The built-in missions, the teams of 8 and 16 among them: each loads and its flights stay
inside the scene; in the large teams every robot meets another (so that there is something
to exchange); and a team of 8 runs end to end as processes."""

from __future__ import annotations

import json

import pytest
from helpers import run_uwmap

from uwmap.common.run_layout import METRICS_FILE
from uwmap.mission.loading import builtin_missions, load_mission
from uwmap.mission.path_stats import overlapping_pairs
from uwmap.mission.paths import mission_paths
from uwmap.mosaic_source.world import World


@pytest.mark.parametrize("name", sorted(builtin_missions()))
def test_every_built_in_mission_loads_and_flies_inside_its_scene(name):
    mission = load_mission(builtin_missions()[name])
    world = World.from_mission(mission)  # checks every footprint against the scene
    assert world.steps > 0 and len(world.paths) == len(mission.robots)


@pytest.mark.parametrize(("name", "size"), [("team8", 8), ("team16", 16)])
def test_in_the_large_teams_every_robot_meets_another(name, size):
    mission = load_mission(builtin_missions()[name])
    paths = mission_paths(mission)
    assert len(paths) == size
    frame_px = mission.camera.frame_px
    for robot, path in paths.items():
        met = [
            other
            for other, theirs in paths.items()
            if other != robot and overlapping_pairs(path, theirs, frame_px)
        ]
        assert len(met) >= 2, f"robot {robot} overlaps only {met}"


@pytest.mark.slow
def test_a_team_of_eight_maps_together_as_processes(tmp_path):
    out = tmp_path / "run"
    result = run_uwmap(
        "run",
        "--mission",
        "team8",
        "--strategy",
        "gain",
        "--quiet",
        "--no-recording",
        "--set",
        "clock.max_steps=110",
        "--set",
        "clock.drain_steps=20",
        "--out",
        str(out),
        timeout_s=600.0,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    metrics = json.loads((out / METRICS_FILE).read_text())
    assert metrics["robots"] == 8 and not metrics["robots_without_outputs"]
    assert metrics["inter_robot_edges"] > 0
    # no robot takes more than 110 frames: a map holding more holds the team's too
    for robot, held in metrics["vertices_held"].items():
        assert held is not None and held > 110, f"robot {robot} holds {held} vertices"
