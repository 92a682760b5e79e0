"""Mission files: the default loads, overrides apply, bad ones fail with one clear line."""

import tomllib

import pytest
from helpers import run_uwmap

from uwmap.common.errors import MissionError
from uwmap.mission.loading import load_mission, mission_to_toml, validate_mission


def test_default_mission_holds_the_reference_values():
    mission = load_mission()
    assert mission.robot_ids == [1, 2, 3, 4]
    assert (mission.scene.width_px, mission.scene.height_px) == (4416, 3312)
    assert mission.camera.frame_px == 128
    assert mission.link.rate_bps == 4800 and mission.link.duplex == "half"
    assert mission.link.topology == "mesh"
    assert mission.strategy.name == "multi" and mission.strategy.jpeg_quality == 30
    assert sum(robot.path.frames for robot in mission.robots) == 1581


def test_resolved_mission_reloads_to_the_same_model(tmp_path):
    mission = load_mission(overrides=["link.rate_bps=2400", "strategy.name=full"])
    path = tmp_path / "resolved.toml"
    path.write_text(mission_to_toml(mission))
    assert load_mission(path) == mission
    assert mission.link.rate_bps == 2400 and mission.strategy.name == "full"


def test_list_items_are_overridden_by_index():
    mission = load_mission(overrides=["robots.1.path.speed_px_per_step=12.5"])
    assert mission.robots[1].path.speed_px_per_step == 12.5
    assert mission.robots[0].path.speed_px_per_step == 30.68


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("link.ratee=3", "link.ratee: unknown key; allowed: authenticate, drop_policy"),
        ("link.rate_bps=-4", "link.rate_bps: Input should be greater than 0 (got -4)"),
        ("clock.mode=fast", "clock.mode: Input should be 'lockstep' or 'realtime'"),
        ("robots.0.path.lanes=0", "robots.0.path.lanes: Input should be greater than or equal"),
        ("robots.9.id=3", "robots.9 is not an index below 4"),
        ("strategy", "expected key.path=value"),
        ("robots.1.id=1", "robot ids must be unique"),
        ("link.topology=hub", "link.hub_robot is required"),
        ("link.queue_limit_bytes=200", "link.queue_limit_bytes 200 must hold one modem frame"),
        ("link.outages=[{robots = [2, 2], start_s = 0, end_s = 1}]", "joins two robots"),
    ],
)
def test_bad_overrides_name_the_key_and_what_is_allowed(override, expected):
    with pytest.raises(MissionError) as caught:
        load_mission(overrides=[override])
    assert expected in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("topology", "robots", "expected"),
    [
        ("link.topology=shared", "[1, 2]", "leave robots unset"),
        ("link.hub_robot=1", "[3, 4]", "every channel joins the hub robot 1"),
    ],
)
def test_an_outage_must_name_a_channel_of_the_topology(topology, robots, expected):
    outage = f"link.outages=[{{robots = {robots}, start_s = 0, end_s = 1}}]"
    overrides = [topology, outage] + (["link.topology=hub"] if "hub" in topology else [])
    with pytest.raises(MissionError, match=expected):
        load_mission(overrides=overrides)
    hub = ["link.topology=hub", "link.hub_robot=1"]
    load_mission(overrides=[*hub, "link.outages=[{robots = [1, 3], start_s = 0, end_s = 1}]"])


def test_bad_files_fail_clearly(tmp_path):
    with pytest.raises(MissionError, match="no such mission file"):
        load_mission(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[link\nrate_bps = 1")
    with pytest.raises(MissionError, match="not valid TOML"):
        load_mission(broken)
    with pytest.raises(MissionError, match="robots: required key is missing"):
        validate_mission({"name": "x"})


def test_command_line_shows_the_mission_and_fails_in_one_line(tmp_path):
    version = run_uwmap("--version")
    assert version.returncode == 0 and version.stdout.startswith("uwmap ")
    shown = run_uwmap("mission", "show", "--set", "link.rate_bps=1200")
    assert shown.returncode == 0, shown.stderr
    assert tomllib.loads(shown.stdout)["link"]["rate_bps"] == 1200
    bad = run_uwmap("mission", "show", "--set", "link.nope=1")
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "link.nope: unknown key" in bad.stderr
    assert "Traceback" not in bad.stderr
    unknown = run_uwmap("mission", "frobnicate")
    assert unknown.returncode == 2 and unknown.stderr.count("\n") == 1


def _fraction_mission() -> dict:
    mission = tomllib.loads(mission_to_toml(load_mission(None)))
    mission["robots"] = [
        {"id": 1, "path": {"kind": "lawnmower", "center": [0.5, 0.5], "size": [0.6, 0.5]}},
        {"id": 2, "path": {"kind": "waypoints", "waypoints": [[0.2, 0.2], [0.8, 0.7]]}},
    ]
    return mission


def test_paths_in_fractions_of_the_scene_fit_any_size():
    from uwmap.mission.paths import mission_paths

    mission = validate_mission(_fraction_mission())
    small = mission_paths(mission, (1000, 800))
    large = mission_paths(mission, (3000, 2400))
    for robot in (1, 2):
        a, b = small[robot].xy_px, large[robot].xy_px
        assert a.min(axis=0) == pytest.approx(b.min(axis=0) / 3, abs=20)
        assert a.max(axis=0) == pytest.approx(b.max(axis=0) / 3, abs=20)
    assert small[2].xy_px[0] == pytest.approx((200, 160), abs=1)
    assert large[2].xy_px[0] == pytest.approx((600, 480), abs=1)


@pytest.mark.parametrize(
    "path, expected",
    [
        (
            {"kind": "loop", "center": [0.5, 0.5], "center_px": [9, 9], "size": [0.1, 0.1]},
            "not both",
        ),
        ({"kind": "loop", "center": [1.5, 0.5], "size": [0.1, 0.1]}, "less than or equal to 1"),
        ({"kind": "loop", "center": [0.5, 0.5]}, "center_px and size_px"),
    ],
)
def test_bad_fractions_fail_clearly(path, expected):
    mission = _fraction_mission()
    mission["robots"][0]["path"] = path
    with pytest.raises(MissionError, match=expected):
        validate_mission(mission)
