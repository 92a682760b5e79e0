"""Unit tests of the link shaper's pure parts: budget, channels, queues, routes, ledger."""

from __future__ import annotations

import pytest

from uwmap.common.errors import MissionError
from uwmap.common.wire import BROADCAST, PRIORITY_BULK, PRIORITY_GRAPH, BacklogReport, Envelope
from uwmap.link_shaper.factory import shaper_from_link_config
from uwmap.link_shaper.shaper import LinkShaper
from uwmap.link_shaper.stats_wire import StatsReport
from uwmap.link_shaper.token_bucket import TokenBucket
from uwmap.mission.model import LinkConfig

ROBOTS = [1, 2, 3, 4]


def make(robots: list[int] = ROBOTS, **link: object) -> LinkShaper:
    shaper = shaper_from_link_config(LinkConfig(**link), robots, 1.0)
    shaper.advance(0, 0.0)
    return shaper


def env(src: int, dst: int, size: int, priority: int = PRIORITY_BULK, seq: int = 0) -> bytes:
    return Envelope(src, dst, seq, priority, bytes([seq % 256]) * size).encode()


def run_until_delivered(shaper: LinkShaper, steps: int) -> list[list[tuple[int, bytes]]]:
    """Deliveries at ticks 1..steps."""
    return [shaper.advance(k, float(k)).deliveries for k in range(1, steps + 1)]


def row(shaper_output_stats: StatsReport, channel: str):
    return next(r for r in shaper_output_stats.channels if r.channel == channel)


# --- token bucket ------------------------------------------------------------------


def test_bucket_accrues_whole_bytes_of_mission_time() -> None:
    bucket = TokenBucket(rate_bps=4800, burst_bytes=0)
    bucket.advance(1.0)
    assert bucket.available == 600
    bucket.take(100)
    bucket.advance(0.5)  # time never runs backwards
    assert bucket.available == 500
    bucket.forfeit_idle()  # an idle line saves nothing
    assert bucket.available == 0
    bucket.advance(1.1)
    assert bucket.available == 60


def test_bucket_refuses_burst_above_one_frame_and_overspending() -> None:
    with pytest.raises(ValueError, match="exceeds one modem frame"):
        TokenBucket(rate_bps=4800, burst_bytes=300, max_burst_bytes=256)
    bucket = TokenBucket(rate_bps=4800, burst_bytes=256, max_burst_bytes=256)
    bucket.advance(10.0)
    bucket.forfeit_idle()
    assert bucket.available == 256
    with pytest.raises(ValueError):
        bucket.take(257)


def test_bucket_float_steps_add_no_byte() -> None:
    bucket = TokenBucket(rate_bps=4800)
    t = 0.0
    for _ in range(1000):
        t += 0.1
        bucket.advance(t)
    assert bucket.available == 60_000


# --- transmission ------------------------------------------------------------------


def test_message_holds_the_line_for_its_bytes() -> None:
    shaper = make()
    shaper.offer(1, env(1, 2, 1200))
    out1 = shaper.advance(1, 1.0)
    assert out1.deliveries == [] and row(out1.stats, "1-2").sent_bytes == 600
    out2 = shaper.advance(2, 2.0)
    assert [dst for dst, _ in out2.deliveries] == [2]
    assert row(out2.stats, "1-2").delivered_bytes == 1200


def test_frame_overhead_costs_airtime() -> None:
    shaper = make(frame_overhead_bytes=10)  # 5 fragments: 1200 + 50 bytes of airtime
    shaper.offer(1, env(1, 2, 1200))
    deliveries = run_until_delivered(shaper, 3)
    assert [len(d) for d in deliveries] == [0, 0, 1]


def test_half_duplex_directions_share_one_budget() -> None:
    half = make()
    half.offer(1, env(1, 2, 600))
    half.offer(2, env(2, 1, 600))
    out = half.advance(1, 1.0)
    assert len(out.deliveries) == 0 and row(out.stats, "1-2").sent_bytes == 600
    assert len(half.advance(2, 2.0).deliveries) == 2
    full = make(duplex="full")
    full.offer(1, env(1, 2, 600))
    full.offer(2, env(2, 1, 600))
    out = full.advance(1, 1.0)
    assert len(out.deliveries) == 2 and row(out.stats, "1-2").capacity_bytes == 1200


def test_mesh_channels_are_independent() -> None:
    shaper = make()
    for dst in (2, 3, 4):
        shaper.offer(1, env(1, dst, 600))
    assert len(shaper.advance(1, 1.0).deliveries) == 3


def test_lost_fragment_loses_the_whole_message() -> None:
    class SecondFragmentLost:
        def __init__(self) -> None:
            self.n = 0

        def lost(self) -> bool:
            self.n += 1
            return self.n == 2

    shaper = make()
    shaper.channels[(1, 2)].loss = SecondFragmentLost()
    shaper.offer(1, env(1, 2, 600))  # fragments 256 + 256 + 88
    shaper.offer(1, env(1, 2, 100))
    out = shaper.advance(1, 1.0)
    out2 = shaper.advance(2, 2.0)
    assert out.deliveries == [] and len(out2.deliveries) == 1
    stats = row(out.stats, "1-2")
    assert stats.lost_bytes == 600 and stats.lost_msgs == 1 and stats.sent_bytes == 600


def test_graph_updates_never_wait_behind_images() -> None:
    shaper = make()
    shaper.offer(1, env(1, 2, 2000, PRIORITY_BULK, seq=1))
    shaper.offer(1, env(1, 2, 92, PRIORITY_GRAPH, seq=2))
    first = shaper.advance(1, 1.0).deliveries
    assert [Envelope.decode(e).seq for _, e in first] == [2]
    # An update handed over while the image is on the air waits one fragment at most.
    shaper.offer(1, env(1, 2, 92, PRIORITY_GRAPH, seq=3))
    second = shaper.advance(2, 2.0).deliveries
    assert [Envelope.decode(e).seq for _, e in second] == [3]


def test_tail_drop_and_oversized_refusal() -> None:
    shaper = make(queue_limit_bytes=1000)
    assert [shaper.offer(1, env(1, 2, 400)) for _ in range(3)] == ["queued", "queued", "dropped"]
    assert shaper.offer(1, env(1, 2, 1001)) == "oversized"
    stats = row(shaper.advance(1, 1.0).stats, "1-2")
    assert (stats.dropped_bytes, stats.refused_bytes, stats.offered_bytes) == (400, 1001, 2201)


def test_drop_oldest_evicts_images_before_updates() -> None:
    shaper = make(queue_limit_bytes=1000, drop_policy="oldest")
    shaper.offer(1, env(1, 2, 500, PRIORITY_GRAPH, seq=1))
    shaper.offer(1, env(1, 2, 400, PRIORITY_BULK, seq=2))
    assert shaper.offer(1, env(1, 2, 400, PRIORITY_BULK, seq=3)) == "queued"  # evicts seq 2
    assert shaper.offer(1, env(1, 2, 600, PRIORITY_BULK, seq=4)) == "dropped"  # spares graph
    assert shaper.offer(1, env(1, 2, 300, PRIORITY_GRAPH, seq=5)) == "queued"  # evicts seq 3
    seqs = [Envelope.decode(e).seq for d in run_until_delivered(shaper, 3) for _, e in d]
    assert seqs == [1, 5]
    assert shaper.totals.dropped_bytes == 400 + 600 + 400


def test_seeded_loss_is_reproducible() -> None:
    def lost_seqs(seed: int, model: str) -> list[int]:
        shaper = make(seed=seed, loss={"model": model, "probability": 0.3, "loss_bad": 0.9})
        for seq in range(200):
            shaper.offer(1, env(1, 2, 30, seq=seq))
        delivered = {Envelope.decode(e).seq for d in run_until_delivered(shaper, 12) for _, e in d}
        return [seq for seq in range(200) if seq not in delivered]

    for model in ("bernoulli", "gilbert_elliott"):
        assert lost_seqs(7, model) == lost_seqs(7, model)
        assert lost_seqs(7, model) != lost_seqs(8, model)
    assert 30 < len(lost_seqs(7, "bernoulli")) < 90


def test_outage_loses_what_is_on_the_air() -> None:
    shaper = make(outages=[{"robots": (1, 2), "start_s": 1.0, "end_s": 2.0}])
    delivered = []
    for k in range(1, 4):
        shaper.offer(1, env(1, 2, 100, seq=k))
        shaper.offer(1, env(1, 3, 100, seq=k))
        out = shaper.advance(k, float(k))
        delivered += [(dst, Envelope.decode(e).seq) for dst, e in out.deliveries]
    # seq k goes on the air in step k, i.e. from mission time k - 1: only seq 2 is hit.
    assert (2, 1) in delivered and (2, 2) not in delivered and (2, 3) in delivered
    assert {seq for dst, seq in delivered if dst == 3} == {1, 2, 3}
    assert shaper.totals.lost_msgs == 1


def test_outage_must_name_a_channel() -> None:
    link = LinkConfig(
        topology="hub", hub_robot=1, outages=[{"robots": (2, 3), "start_s": 0, "end_s": 1}]
    )
    with pytest.raises(MissionError, match="not a channel"):
        shaper_from_link_config(link, ROBOTS, 1.0)


def test_unlimited_delivers_at_once_and_accounts_every_byte() -> None:
    shaper = make(unlimited=True, frame_overhead_bytes=4)
    for seq in range(10):
        shaper.offer(1, env(1, 2, 1200, seq=seq))
    out = shaper.advance(1, 1.0)
    stats = row(out.stats, "1-2")
    assert len(out.deliveries) == 10 and stats.delivered_bytes == 12_000
    assert stats.sent_bytes == 12_000 + 10 * 5 * 4 and stats.capacity_bytes == 600
    assert out.stats.unlimited


def test_hub_relay_costs_airtime_on_both_channels() -> None:
    shaper = make(topology="hub", hub_robot=1)
    assert [r.channel for r in shaper.advance(0, 0.0).stats.channels] == [
        "1-2",
        "1-3",
        "1-4",
        "unrouted",
    ]
    shaper.offer(2, env(2, 3, 300))
    out1 = shaper.advance(1, 1.0)
    out2 = shaper.advance(2, 2.0)
    assert out1.deliveries == [] and [dst for dst, _ in out2.deliveries] == [3]
    assert row(out1.stats, "1-2").sent_bytes == 300 and row(out2.stats, "1-3").sent_bytes == 300
    assert shaper.totals.delivered_bytes == 300


def test_shared_channel_carries_everyone_on_one_budget() -> None:
    shaper = make(topology="shared")
    for src, dst in [(1, 2), (3, 4), (2, 4), (4, 1)]:
        shaper.offer(src, env(src, dst, 200))
    out = shaper.advance(1, 1.0)
    assert len(out.deliveries) == 3 and row(out.stats, "shared").sent_bytes == 600
    assert [dst for dst, _ in shaper.advance(2, 2.0).deliveries] == [1]


def test_propagation_delay_from_positions() -> None:
    shaper = make(propagation_delay=True, metres_per_px=1.0)
    shaper.set_position(1, 0.0, 0.0)
    shaper.set_position(2, 1500.0, 0.0)  # 1500 m: one second of travel
    shaper.offer(1, env(1, 2, 60))
    shaper.offer(1, env(1, 3, 60))  # position unknown: no delay
    assert [dst for dst, _ in shaper.advance(1, 1.0).deliveries] == [3]
    out = shaper.advance(2, 2.0)
    assert [dst for dst, _ in out.deliveries] == [2]


def test_bad_envelopes_are_refused_and_counted_by_reason() -> None:
    shaper = make()
    outcomes = [
        shaper.offer(1, b"\x01\x02"),
        shaper.offer(1, b"\x09" + env(1, 2, 5)[1:]),
        shaper.offer(1, env(1, 9, 5)),
        shaper.offer(1, env(2, 3, 5)),
        shaper.offer(None, env(1, 2, 5)),
        shaper.offer(1, env(1, 2, 20_000)),
    ]
    assert outcomes == [
        "truncated",
        "bad_version",
        "unknown_dst",
        "src_mismatch",
        "unknown_src",
        "oversized",
    ]
    stats = shaper.advance(1, 1.0).stats
    decoded = StatsReport.decode(stats.encode())
    assert decoded == stats
    assert {r.reason: r.msgs for r in decoded.refusals} == {
        "truncated": 1,
        "bad_version": 1,
        "unknown_dst": 1,
        "src_mismatch": 1,
        "unknown_src": 1,
        "oversized": 1,
    }
    assert row(decoded, "unrouted").refused_msgs == 5
    assert shaper.totals.refused_msgs == 6


def test_backlog_reports_queued_bytes_per_channel() -> None:
    shaper = make()
    shaper.offer(1, env(1, 2, 1000))
    shaper.offer(1, env(1, 3, 50))
    out = shaper.advance(1, 1.0)
    report = next(r for r in out.backlogs if r.robot == 1)
    assert BacklogReport.decode(report.encode()) == report
    assert report.step == 1 and report.delivered == 0
    assert {c.peer: c.queued_bytes for c in report.channels} == {2: 1000, 3: 0, 4: 0}
    assert all(c.capacity_bytes_per_step == 600 for c in report.channels)
    assert next(r for r in out.backlogs if r.robot == 3).delivered == 1


def test_backlog_reports_split_a_shared_channel_among_peers() -> None:
    shaper = make(topology="shared")
    shaper.offer(1, env(1, 2, 1000))
    shaper.offer(1, env(1, 3, 400))
    report = next(r for r in shaper.advance(1, 1.0).backlogs if r.robot == 1)
    # 600 B/s shared by 4 robots, robot 1's turn split among its 3 peers; each message
    # still queued (the first is on the air) counted once, under its own destination; and
    # the broadcast entry: all robot 1 holds there, its whole turn of the line
    queued = {c.peer: c.queued_bytes for c in report.channels}
    assert queued == {BROADCAST: 1400, 2: 1000, 3: 400, 4: 0}
    capacity = {c.peer: c.capacity_bytes_per_step for c in report.channels}
    assert capacity == {BROADCAST: 150, 2: 50, 3: 50, 4: 50}


def test_backlog_reports_of_a_hub_count_the_spoke_channel_once() -> None:
    shaper = make(topology="hub", hub_robot=1)
    shaper.offer(2, env(2, 3, 300))
    shaper.offer(2, env(2, 1, 900))
    out = shaper.advance(1, 1.0)
    # the spoke's one channel carries all three peers' traffic: a third of it each; 2 -> 3
    # is through its first hop, held by the hub's modem on the channel to 3, and is still
    # robot 2's on its way to 3
    spoke = next(r for r in out.backlogs if r.robot == 2)
    assert {c.peer: c.queued_bytes for c in spoke.channels} == {1: 900, 3: 300, 4: 0}
    assert all(c.capacity_bytes_per_step == 200 for c in spoke.channels)
    hub = next(r for r in out.backlogs if r.robot == 1)
    assert {c.peer: c.queued_bytes for c in hub.channels} == {2: 0, 3: 300, 4: 0}
    spoke = next(r for r in shaper.advance(2, 2.0).backlogs if r.robot == 2)
    assert {c.peer: c.queued_bytes for c in spoke.channels} == {1: 0, 3: 0, 4: 0}
    assert all(c.capacity_bytes_per_step == 600 for c in hub.channels)


# --- TDMA ----------------------------------------------------------------------------


def tdma(**link: object) -> LinkShaper:
    return make(topology="shared", mac="tdma", **link)


def test_tdma_robots_send_only_in_their_slots_in_id_order() -> None:
    shaper = tdma(tdma_slot_s=1.0, frame_bytes=200)  # a slot: 600 B, three frames
    for src in (4, 2, 3, 1):
        dst = 1 if src != 1 else 2
        shaper.offer(src, env(src, dst, 1200, seq=src))
    senders, sent = [], []
    for k in range(1, 9):
        out = shaper.advance(k, float(k))
        senders.append([Envelope.decode(raw).src for _, raw in out.deliveries])
        sent.append(row(out.stats, "shared").sent_bytes)
    # slot k-1 belongs to robot k: each message needs two of its robot's slots
    assert senders == [[], [], [], [], [1], [2], [3], [4]]
    assert sent == [600] * 8
    assert shaper.totals.delivered_bytes == 4 * 1200


def test_tdma_frame_never_straddles_a_slot_and_the_guard_stays_silent() -> None:
    # slot 1 s, guard 0.25 s: 450 B a slot; frames of 256 B, one a slot
    shaper = tdma(tdma_slot_s=1.0, tdma_guard_s=0.25)
    shaper.offer(1, env(1, 2, 512))
    sent = [row(shaper.advance(k, float(k)).stats, "shared").sent_bytes for k in range(1, 9)]
    assert sent == [256, 0, 0, 0, 256, 0, 0, 0]
    assert shaper.totals.delivered_bytes == 512


def test_tdma_default_slot_is_one_frame_and_reports_the_slot_share() -> None:
    shaper = tdma(tdma_guard_s=0.1)
    slot_s = 256 * 8 / 4800 + 0.1
    report = next(r for r in shaper.advance(1, 1.0).backlogs if r.robot == 2)
    share = 256 / (4 * slot_s)  # a frame per cycle of 4 slots
    assert [c.peer for c in report.channels] == [BROADCAST, 1, 3, 4]
    whole, *per_peer = report.channels
    assert whole.capacity_bytes_per_step == pytest.approx(share, rel=1e-6)  # a broadcast's
    assert all(c.capacity_bytes_per_step == pytest.approx(share / 3, rel=1e-6) for c in per_peer)


def test_tdma_graph_update_goes_first_in_the_next_slot() -> None:
    shaper = tdma(tdma_slot_s=1.0, frame_bytes=200)
    shaper.offer(1, env(1, 2, 1200))  # 600 B in slot 0, the rest in slot 4
    shaper.advance(1, 1.0)
    shaper.offer(1, env(1, 3, 100, priority=PRIORITY_GRAPH))
    out = [shaper.advance(k, float(k)).deliveries for k in range(2, 6)]
    assert [[dst for dst, _ in d] for d in out] == [[], [], [], [3]]
    # slot 4 took the update and two of the image's three frames left (700 B > 600)
    later = [shaper.advance(k, float(k)).deliveries for k in range(6, 10)]
    assert [[dst for dst, _ in d] for d in later] == [[], [], [], [2]]


def test_tdma_is_a_half_duplex_option_and_a_slot_holds_a_frame() -> None:
    with pytest.raises(ValueError, match="duplex"):
        LinkConfig(mac="tdma", duplex="full")
    with pytest.raises(ValueError, match="must hold one modem frame"):
        LinkConfig(mac="tdma", tdma_slot_s=0.4, rate_bps=4800)
    assert LinkConfig(mac="tdma", rate_bps=300).slot_s == pytest.approx(256 * 8 / 300)
