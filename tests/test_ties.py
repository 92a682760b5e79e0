"""The tie index: which inter-robot pairs an accepted edge already ties; and the other
settings a large team turns on by its size."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.graph import Edge, classify
from uwmap.robot_agent.ties import TieIndex


def _edge(a: VertexRef, b: VertexRef) -> Edge:
    return Edge(a, b, classify(a, b), (0.0, 0.0, 0.0), np.eye(3))


def test_a_pair_is_near_a_tie_within_the_spacing_of_both_ends_either_way_round():
    ties = TieIndex(robot=1, spacing=4)
    ties.note_accepted([_edge(VertexRef(2, 50), VertexRef(1, 10))])  # found by the peer
    assert ties.near_tie(10, VertexRef(2, 50))
    assert ties.near_tie(13, VertexRef(2, 47)) and ties.near_tie(7, VertexRef(2, 53))
    assert not ties.near_tie(14, VertexRef(2, 50))  # the own end too far along
    assert not ties.near_tie(10, VertexRef(2, 54))  # the peer's end too far
    assert not ties.near_tie(10, VertexRef(3, 50))  # another peer
    ties.note_accepted(
        [_edge(VertexRef(1, 10), VertexRef(2, 60)), _edge(VertexRef(1, 3), VertexRef(2, 9))]
    )
    assert ties.own_ends(2) == [10, 10, 3] and ties.tied(2) == {3, 10}
    assert ties.own_ends(3) == [] and ties.tied(3) == set()


def test_loops_and_other_robots_edges_tie_nothing_and_spacing_zero_ties_nothing():
    ties = TieIndex(robot=1, spacing=4)
    ties.note_accepted(
        [
            _edge(VertexRef(1, 2), VertexRef(1, 30)),  # an own loop
            _edge(VertexRef(2, 5), VertexRef(3, 5)),  # between two peers
        ]
    )
    assert not ties.near_tie(2, VertexRef(1, 30))
    assert not ties.near_tie(5, VertexRef(3, 5)) and not ties.near_tie(5, VertexRef(2, 5))
    off = TieIndex(robot=1, spacing=0)
    off.note_accepted([_edge(VertexRef(1, 10), VertexRef(2, 50))])
    assert not off.near_tie(10, VertexRef(2, 50))
    assert off.tied(2) == {10}  # recorded all the same, for the strategy
    with pytest.raises(ValueError, match="0 or more"):
        TieIndex(robot=1, spacing=-1)


def _team_mission(robots: int, setting: str, value: object):
    """A random mission of ``robots`` robots with ``registration.<setting>`` set."""
    from uwmap.mission.loading import mission_to_toml, validate_mission
    from uwmap.mission.random_mission import random_mission

    base = random_mission(1, robots=robots, scene_size_px=(1024, 768), max_frames=20)
    data = tomllib.loads(mission_to_toml(base))
    data.setdefault("registration", {})[setting] = value
    return validate_mission(data)


@pytest.mark.parametrize(
    ("robots", "setting", "spacing"),
    [(4, "auto", 0), (8, "auto", 0), (16, "auto", 12), (16, "0", 0), (4, "6", 6)],
)
def test_the_mission_says_how_far_a_tie_reaches(robots, setting, spacing):
    from uwmap.robot_agent.build import build_agent, tie_spacing

    value = setting if setting == "auto" else int(setting)
    mission = _team_mission(robots, "tie_spacing", value)
    assert tie_spacing(mission) == spacing
    assert build_agent(mission, mission.robot_ids[0]).state.ties.spacing == spacing


def test_a_tie_spacing_out_of_range_is_refused_by_name():
    from uwmap.common.errors import MissionError
    from uwmap.mission.loading import load_mission

    with pytest.raises(MissionError, match="tie_spacing"):
        load_mission(overrides=["registration.tie_spacing=-2"])


@pytest.mark.parametrize(
    ("robots", "setting", "every"), [(4, "auto", 1), (8, "auto", 1), (16, "auto", 4), (16, 1, 1)]
)
def test_the_team_size_says_how_often_the_graph_is_solved(robots, setting, every):
    from uwmap.robot_agent.build import build_agent, solve_every

    mission = _team_mission(robots, "solve_every", setting)
    assert solve_every(mission) == every
    assert build_agent(mission, mission.robot_ids[0]).solve_every == every


@pytest.mark.parametrize(
    ("robots", "setting", "searched"),
    [
        (4, "auto", True),
        (8, "auto", True),
        (16, "auto", False),
        (16, True, True),
        (4, False, False),
    ],
)
def test_the_team_size_says_whether_peer_images_are_searched_at_every_rotation(
    robots, setting, searched
):
    from uwmap.robot_agent.build import build_agent

    mission = _team_mission(robots, "peer_rotation_search", setting)
    agent = build_agent(mission, mission.robot_ids[0])
    assert ("inter_robot" not in agent.state.frontend.guess_enough_kinds) is searched


def test_a_solve_every_out_of_range_is_refused_by_name():
    from uwmap.common.errors import MissionError
    from uwmap.mission.loading import load_mission

    with pytest.raises(MissionError, match="solve_every 0: a count of steps"):
        load_mission(overrides=["registration.solve_every=0"])
