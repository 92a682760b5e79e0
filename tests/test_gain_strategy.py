"""The ``gain`` strategy: its parts against hand-worked cases, its choices on fixed views,
and an agent that sends with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uwmap.launch.in_process import run_team
from uwmap.mission.loading import builtin_missions, load_mission
from uwmap.mission.random_mission import random_mission
from uwmap.robot_agent.build import image_reductions, make_strategy
from uwmap.robot_agent.gain import (
    InformationGain,
    information_gain,
    overlap_probability,
    register_probability,
    texture_energy,
)
from uwmap.robot_agent.strategy import ImagePick

FOOTPRINT = 128.0


class View:
    """A fixed ``ExchangeView``: positions and isotropic position variances per robot."""

    def __init__(self, positions, variances, *, ties=(), textures=None, costs=(900, 330)):
        self._positions = positions
        self._variances = variances
        self._ties = list(ties)
        self._textures = textures or {}
        self._costs = dict(zip((1, 2), costs, strict=True))
        self.footprint_px = FOOTPRINT
        self.step = 0
        self.tied_vertices: dict[int, set[int]] = {}

    def tied(self, peer):
        return self.tied_vertices.get(peer, set())

    def capacity_bytes_per_step(self, peer):
        return 600.0

    def graph_backlog_bytes(self, peer):
        return 10_000  # a busy link: nothing goes on idle airtime

    def positions(self, robot):
        xy = self._positions.get(robot, [])
        return list(range(len(xy))), np.array(xy, dtype=float).reshape(-1, 2)

    def has_frame(self, vertex):
        return True

    def covariance(self, robot, vertex):
        v = self._variances[robot][vertex]
        return np.diag([v, v, 1e-4])

    def typical_sigma_px(self, robot):
        return math.sqrt(max(self._variances[robot]))

    def ties(self, robot, peer):
        return self._ties

    def texture(self, vertex):
        return self._textures.get(vertex, 1.0)

    def typical_texture(self):
        return 1.0

    def image_bytes(self, vertex, reduction):
        return self._costs[reduction]


def test_overlap_probability_falls_with_distance_and_spreads_with_uncertainty():
    offset = 64.0
    d = np.array([0.0, 32.0, 64.0, 128.0, 256.0])
    sure = overlap_probability(d, np.zeros(5), offset)
    assert sure[0] == 1.0 and np.all(np.diff(sure) <= 0) and sure[-1] < 1e-3
    unsure = overlap_probability(d, np.full(5, 100.0**2), offset)
    assert unsure[0] < sure[0]  # an uncertain pair may not overlap even when it seems to
    assert unsure[-1] > sure[-1]  # and may overlap though it seems far apart


def test_information_gain_grows_with_the_relative_uncertainty():
    small, large = np.diag([1.0, 1.0, 1e-5]), np.diag([400.0, 400.0, 1e-3])
    assert information_gain(np.zeros((3, 3)), 1) == pytest.approx(0.0)
    assert information_gain(large, 1) > information_gain(small, 1) > 0
    # by hand: log det(I + diag(1/0.25, 1/0.25, 1/0.008^2) Sigma)
    expected = 2 * math.log(1 + 400 / 0.25) + math.log(1 + 1e-3 / 0.008**2)
    assert information_gain(large, 1) == pytest.approx(expected)
    assert information_gain(large, 2) < information_gain(large, 1)  # a half image is coarser


def test_texture_energy_and_the_chance_to_register():
    rng = np.random.default_rng(0)
    flat = np.full((128, 128), 120, np.uint8)
    texture = rng.integers(0, 255, (128, 128)).astype(np.uint8)
    assert texture_energy(flat) == pytest.approx(0.0, abs=1e-9)
    assert texture_energy(texture) > 0
    # the same texture, brighter: exposure does not count
    assert texture_energy(texture // 2) == pytest.approx(texture_energy(texture), rel=0.05)
    assert register_probability(0.0, 1.0) == 0.0
    assert register_probability(1.0, 1.0) == pytest.approx(0.8)
    assert register_probability(0.25, 1.0) == pytest.approx(0.5)


def test_it_sends_where_the_maps_are_least_certain():
    # two own images equally near a peer vertex each; the second pair is far less certain
    view = View(
        {1: [(0, 0), (1000, 0)], 2: [(10, 0), (1010, 0)]},
        {1: [1.0, 400.0], 2: [1.0, 400.0]},
    )
    strategy = InformationGain(reductions=(1,))
    assert strategy.choose(1, 2, view, max_images=1) == [ImagePick(1, 1)]
    assert strategy.choose(1, 2, view, max_images=1) == [ImagePick(0, 1)]
    assert strategy.choose(1, 2, view, max_images=1) == []  # each image once per peer


def test_it_skips_a_place_already_tied_and_a_peer_out_of_reach():
    positions = {1: [(0, 0), (1000, 0)], 2: [(10, 0), (1010, 0)]}
    variances = {1: [100.0, 100.0], 2: [100.0, 100.0]}
    tied = View(positions, variances, ties=[(1000.0, 0.0), (1005.0, 0.0)])
    assert InformationGain(reductions=(1,)).choose(1, 2, tied, 1) == [ImagePick(0, 1)]
    far = View({1: [(0, 0)], 2: [(5000, 0)]}, {1: [1.0], 2: [1.0]})
    assert InformationGain().choose(1, 2, far, 1) == []


def test_a_flat_frame_is_not_worth_sending():
    view = View(
        {1: [(0, 0), (5, 0)], 2: [(0, 0)]}, {1: [50.0, 50.0], 2: [50.0]}, textures={0: 0.0, 1: 1.0}
    )
    assert InformationGain(reductions=(1,)).choose(1, 2, view, 1) == [ImagePick(1, 1)]


def test_half_images_where_a_coarse_edge_is_worth_its_bytes():
    # a very uncertain pair: a half image gives most of the gain for a third of the bytes
    unsure = View({1: [(0, 0)], 2: [(0, 0)]}, {1: [900.0], 2: [900.0]})
    assert InformationGain().choose(1, 2, unsure, 1) == [ImagePick(0, 2)]
    # nearly certain: only the whole image's precision adds enough
    sure = View({1: [(0, 0)], 2: [(0, 0)]}, {1: [0.3], 2: [0.3]}, costs=(900, 700))
    assert InformationGain().choose(1, 2, sure, 1) == [ImagePick(0, 1)]


def test_the_link_rate_sets_the_resolution():
    mission = load_mission(builtin_missions()["paper"], ["strategy.name=gain"])
    assert image_reductions(mission) == (1,)
    slow = load_mission(builtin_missions()["paper"], ["link.rate_bps=600"])
    assert image_reductions(slow) == (2,)
    forced = load_mission(builtin_missions()["paper"], ["strategy.image_size=full"])
    assert image_reductions(forced) == (1,)
    strategy = make_strategy(slow.strategy.model_copy(update={"name": "gain"}), (2,))
    assert isinstance(strategy, InformationGain) and strategy.reductions == (2,)


def test_a_team_sends_with_it_and_registers_what_it_sent():
    mission = random_mission(7, robots=3, scene_size_px=(1024, 768), max_frames=40)
    data = mission.model_dump()
    data["strategy"]["name"] = "gain"
    data["link"]["rate_bps"] = 1200.0
    run = run_team(type(mission).model_validate(data))
    sent = sum(
        a.state.strategy.counters.sent_whole + a.state.strategy.counters.sent_half
        for a in run.agents.values()
    )
    received = sum(a.state.counters.images_received for a in run.agents.values())
    useful = sum(a.state.counters.images_useful for a in run.agents.values())
    assert sent > 0 and received > 0 and useful > 0
