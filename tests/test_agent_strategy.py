"""Exchange strategies (Algorithm 1 against a hand-worked example) and the outbox."""

from __future__ import annotations

import numpy as np
import pytest

from uwmap.common.wire import PRIORITY_BULK, PRIORITY_GRAPH
from uwmap.mission.model import StrategyConfig
from uwmap.robot_agent.build import make_strategy
from uwmap.robot_agent.outbox import ChannelState, Outbox
from uwmap.robot_agent.strategy import (
    FullExchange,
    ImagePick,
    NearestToPeer,
    NoExchange,
    select_nearest,
)


class View:
    """Fixed estimates: robot -> (indices, positions)."""

    def __init__(self, positions: dict[int, list[tuple[float, float]]]) -> None:
        self._positions = positions

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]:
        xy = self._positions.get(robot, [])
        return list(range(len(xy))), np.array(xy, dtype=float).reshape(-1, 2)


# Own vertices v0 (0, 0), v1 (100, 0), v2 (200, 0); peer 2 at (190, 50) and (400, 0).
# Distance of each to the nearest peer vertex, by hand:
#   v0: min(sqrt(190^2 + 50^2), 400) = 196.47;  v1: sqrt(90^2 + 50^2) = 102.96;
#   v2: sqrt(10^2 + 50^2) = 50.99.
VIEW = View({1: [(0, 0), (100, 0), (200, 0)], 2: [(190, 50), (400, 0)]})


def test_algorithm_1_hand_worked_example():
    strategy = NearestToPeer(d_max_px=128.0)
    assert strategy.choose(1, 2, VIEW, max_images=1) == [ImagePick(2)]  # 50.99, nearest
    assert strategy.choose(1, 2, VIEW, max_images=1) == [ImagePick(1)]  # 102.96 < 128
    assert strategy.choose(1, 2, VIEW, max_images=1) == []  # v0 at 196.47 >= d_max
    assert strategy.sent == {2: {1, 2}}
    # S_j is per peer: another peer starts from an empty set
    view3 = View({1: VIEW.positions(1)[1].tolist(), 3: [(0, 10)]})
    assert strategy.choose(1, 3, view3, max_images=5) == [ImagePick(0)]  # one a step at most


def test_algorithm_1_thresholds_ties_and_empty_peers():
    assert select_nearest(VIEW.positions(1), VIEW.positions(2), set(), 50.0) is None
    assert select_nearest(VIEW.positions(1), VIEW.positions(2), set(), 51.0) == 2
    assert select_nearest(VIEW.positions(1), ([], np.zeros((0, 2))), set(), 1e9) is None
    tie = View({1: [(10, 0), (-10, 0)], 2: [(0, 0)]})
    assert select_nearest(tie.positions(1), tie.positions(2), set(), 128.0) == 0  # first wins
    assert select_nearest(tie.positions(1), tie.positions(2), {0, 1}, 128.0) is None


def test_full_sends_everything_and_none_nothing():
    full = FullExchange()
    assert full.choose(1, 2, VIEW, max_images=2) == [ImagePick(0), ImagePick(1)]
    assert full.choose(1, 2, VIEW, max_images=2) == [ImagePick(2)]
    assert full.choose(1, 3, VIEW, max_images=9) == [ImagePick(0), ImagePick(1), ImagePick(2)]
    none = NoExchange()
    assert none.choose(1, 2, VIEW, max_images=9) == [] and not none.sends_updates
    assert isinstance(make_strategy(StrategyConfig(name="multi", d_max_px=64)), NearestToPeer)
    assert make_strategy(StrategyConfig(name="none")).name == "none"


def test_outbox_respects_the_backlog_and_shares_airtime():
    outbox = Outbox(1, [2, 3], default_capacity_bytes_per_step=600.0, horizon_steps=4.0)
    update = b"u" * 92
    for _ in range(30):
        outbox.queue_graph(update)
    asked: list[tuple[int, int]] = []

    def pick(peer: int, count: int) -> list[bytes]:
        asked.append((peer, count))
        return [b"i" * 1200]

    # peer 2's channel already holds 2000 of its 2400 bytes: a few segments, no more
    outbox.set_channels({2: ChannelState(2000, 600.0), 3: ChannelState(0, 600.0)})
    out = outbox.step(0, pick)
    for peer, queued in ((2, 2000), (3, 0)):
        handed = [len(e.encode()) for e in out if e.dst == peer]
        # segments go while the horizon is not full: at most one segment beyond it
        assert queued + sum(handed[:-1]) < 2400 <= queued + sum(handed) + 256
    # both classes waited on peer 3's link: images got their share, graph the larger one
    to3 = [e for e in out if e.dst == 3]
    graph = sum(len(e.payload) for e in to3 if e.priority == PRIORITY_GRAPH)
    bulk = sum(len(e.payload) for e in to3 if e.priority == PRIORITY_BULK)
    assert 0 < bulk < graph
    assert asked == [(2, 1), (3, 1)]  # once per peer and step, when no image was waiting
    assert sum(len(e.encode()) for e in out) == outbox.counters.bytes_sent

    # without a new report, only what one step drains: what was handed over counts as queued
    out = outbox.step(1, pick)
    for peer in (2, 3):
        handed = sum(len(e.encode()) for e in out if e.dst == peer)
        assert 0 < handed <= 600 + 256
    assert asked[2:] == []  # the first images are still going out: no new one asked for
    seqs = [e.seq for e in out]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert outbox.tx_total == outbox.counters.envelopes_sent


def test_an_image_crosses_a_slow_link_over_many_steps():
    # 300 bit/s: 37.5 B per step; a 1,200-byte image cannot go in one step, yet it goes
    outbox = Outbox(1, [2], default_capacity_bytes_per_step=37.5, frame_bytes=64)
    image = bytes(range(256)) * 5  # 1,280 B
    sent = []
    for step in range(200):
        out = outbox.step(step, lambda peer, n: [image] if not sent else [])
        sent.extend(e for e in out if e.priority == PRIORITY_BULK)
        outbox.set_channels({2: ChannelState(0, 37.5)})  # the shaper drained it
    assert outbox.counters.images_sent == 1
    segments = len(sent)
    assert segments >= 1280 // 64  # many segments, each one modem frame
    assert all(len(e.payload) <= 64 for e in sent)


@pytest.mark.parametrize(
    ("rate_bps", "gain_share"),
    [(300, 0.5), (1199, 0.5), (1200, 2 / 3), (2399, 2 / 3), (2400, 0.5), (4800, 0.5)],
)
def test_gain_gives_images_half_of_a_busy_link_but_a_third_from_1200_bit_s(rate_bps, gain_share):
    """The strategy says how graph messages and images share a peer's bytes while both
    wait (gain: half for images, but a third on links from 1200 up to 2400 bit/s, where
    whole images meet graph messages that need most of the link; Algorithm 1: a third);
    the agent's outbox shares them so."""
    from uwmap.mission.loading import load_mission
    from uwmap.robot_agent.build import build_agent

    shares = {}
    for name in ("multi", "gain"):
        mission = load_mission(overrides=[f"strategy.name={name}", f"link.rate_bps={rate_bps}"])
        shares[name] = build_agent(mission, mission.robot_ids[0]).state.outbox.graph_share
    assert shares == {"multi": pytest.approx(2 / 3), "gain": pytest.approx(gain_share)}
