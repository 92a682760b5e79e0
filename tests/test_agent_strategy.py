"""Exchange strategies (Algorithm 1 against a hand-worked example) and the outbox."""

from __future__ import annotations

import numpy as np

from uwmap.common.wire import PRIORITY_BULK, PRIORITY_GRAPH, Envelope
from uwmap.mission.model import StrategyConfig
from uwmap.robot_agent.outbox import ChannelState, Outbox
from uwmap.robot_agent.strategy import (
    FullExchange,
    NearestToPeer,
    NoExchange,
    make_strategy,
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
    assert strategy.choose(1, 2, VIEW, max_images=1) == [2]  # 50.99, nearest
    assert strategy.choose(1, 2, VIEW, max_images=1) == [1]  # 102.96 < 128
    assert strategy.choose(1, 2, VIEW, max_images=1) == []  # v0 at 196.47 >= d_max
    assert strategy.sent == {2: {1, 2}}
    # S_j is per peer: another peer starts from an empty set
    view3 = View({1: VIEW.positions(1)[1].tolist(), 3: [(0, 10)]})
    assert strategy.choose(1, 3, view3, max_images=5) == [0]  # one image per step at most


def test_algorithm_1_thresholds_ties_and_empty_peers():
    assert select_nearest(VIEW.positions(1), VIEW.positions(2), set(), 50.0) is None
    assert select_nearest(VIEW.positions(1), VIEW.positions(2), set(), 51.0) == 2
    assert select_nearest(VIEW.positions(1), ([], np.zeros((0, 2))), set(), 1e9) is None
    tie = View({1: [(10, 0), (-10, 0)], 2: [(0, 0)]})
    assert select_nearest(tie.positions(1), tie.positions(2), set(), 128.0) == 0  # first wins
    assert select_nearest(tie.positions(1), tie.positions(2), {0, 1}, 128.0) is None


def test_full_sends_everything_and_none_nothing():
    full = FullExchange()
    assert full.choose(1, 2, VIEW, max_images=2) == [0, 1]
    assert full.choose(1, 2, VIEW, max_images=2) == [2]
    assert full.choose(1, 3, VIEW, max_images=9) == [0, 1, 2]
    none = NoExchange()
    assert none.choose(1, 2, VIEW, max_images=9) == [] and not none.sends_updates
    assert isinstance(make_strategy(StrategyConfig(name="multi", d_max_px=64)), NearestToPeer)
    assert make_strategy(StrategyConfig(name="none")).name == "none"


def test_outbox_sends_graph_first_and_respects_the_backlog():
    outbox = Outbox(1, [2, 3], default_capacity_bytes_per_step=600.0, horizon_steps=4.0)
    update = b"u" * 92
    for _ in range(30):
        outbox.queue_graph(update)
    asked: list[tuple[int, int]] = []

    def pick(peer: int, count: int) -> list[bytes]:
        asked.append((peer, count))
        return [b"i" * 1200]

    # peer 2's channel already holds 2000 of its 2400 bytes: 3 updates fit, no image
    outbox.set_channels({2: ChannelState(2000, 600.0), 3: ChannelState(0, 600.0)})
    out = outbox.step(pick)
    to2 = [e for e in out if e.dst == 2]
    assert len(to2) == (2400 - 2000) // (92 + Envelope.HEADER_BYTES)
    assert all(e.priority == PRIORITY_GRAPH for e in to2)
    to3 = [e for e in out if e.dst == 3]
    assert len(to3) == 2400 // (92 + Envelope.HEADER_BYTES)  # budget full of updates
    assert asked == []  # images never overtake queued graph messages
    assert sum(len(e.encode()) for e in out) == outbox.counters.bytes_sent

    # without a new report, only what one step drains: what was handed over counts as queued
    out = outbox.step(pick)
    for peer in (2, 3):
        handed = sum(len(e.encode()) for e in out if e.dst == peer)
        assert 0 < handed <= 600 + 92 + Envelope.HEADER_BYTES  # plus last step's slack

    # once peer 2's graph queue is empty and its channel drained, one image fits
    outbox.graph_queues[2].clear()
    outbox.set_channels({2: ChannelState(0, 600.0), 3: ChannelState(2400, 600.0)})
    out = outbox.step(pick)
    images = [e for e in out if e.priority == PRIORITY_BULK]
    assert [e.dst for e in images] == [2] and asked == [(2, 1)]
    seqs = [e.seq for e in out]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert outbox.tx_total == outbox.counters.envelopes_sent
