"""Property tests: random traffic never beats a channel's capacity in any step, and every
byte offered is delivered, lost, dropped, refused or still queued. Plus the step gate."""

from __future__ import annotations

import math

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from uwmap.common.wire import Envelope
from uwmap.link_shaper.factory import shaper_from_link_config
from uwmap.link_shaper.gate import StepGate
from uwmap.mission.model import LinkConfig

ROBOTS = [1, 2, 3, 4]

links = st.fixed_dictionaries(
    {
        "rate_bps": st.integers(20, 2000).map(lambda capacity: 8.0 * capacity),
        "topology": st.sampled_from(["mesh", "hub", "shared"]),
        "duplex": st.sampled_from(["half", "full"]),
        "frame_bytes": st.integers(16, 300),
        "frame_overhead_bytes": st.integers(0, 20),
        "queue_limit_bytes": st.integers(300, 5000),  # holds a frame (the mission says so)
        "drop_policy": st.sampled_from(["tail", "oldest"]),
        "loss": st.fixed_dictionaries(
            {
                "model": st.sampled_from(["none", "bernoulli", "gilbert_elliott"]),
                "probability": st.floats(0, 0.5),
            }
        ),
        "outages": st.lists(
            st.fixed_dictionaries({"start_s": st.integers(0, 10), "end_s": st.integers(11, 14)}),
            max_size=1,
        ),
        "seed": st.integers(0, 100),
    }
)
offers = st.tuples(
    st.sampled_from([*ROBOTS, 9]),  # robot of the key; 9 is unknown
    st.sampled_from([*ROBOTS, 7]),  # destination; 7 is unknown
    st.integers(0, 3000),  # payload bytes
    st.integers(0, 2),  # priority; 2 is malformed
    st.booleans(),  # truncate the envelope
)
traffic = st.lists(st.lists(offers, max_size=12), min_size=1, max_size=14)


@settings(max_examples=60, deadline=None)
@given(link=links, steps=traffic)
def test_capacity_is_never_exceeded_and_bytes_are_conserved(link: dict, steps: list) -> None:
    config = LinkConfig(**link, hub_robot=2)
    shaper = shaper_from_link_config(config, ROBOTS, 1.0)
    shaper.advance(0, 0.0)
    capacity_per_transmitter = config.rate_bps / 8
    ledger: dict[str, dict[str, int]] = {}
    seq = 0
    for k, step_offers in enumerate(steps, start=1):
        for robot, dst, size, priority, truncate in step_offers:
            seq += 1
            raw = Envelope(robot, dst, seq, 0, bytes(size)).encode()
            raw = raw[:4] if truncate else raw[:9] + bytes([priority]) + raw[10:]
            shaper.offer(None if robot == 9 else robot, raw)
        for row in shaper.advance(k, float(k)).stats.channels:
            transmitters = (
                1 if config.duplex == "half" else (len(ROBOTS) if row.channel == "shared" else 2)
            )
            assert row.sent_bytes <= transmitters * capacity_per_transmitter
            totals = ledger.setdefault(
                row.channel,
                dict.fromkeys(["offered", "delivered", "lost", "dropped", "refused"], 0),
            )
            for name in totals:
                totals[name] += getattr(row, f"{name}_bytes")
            totals["queued"] = row.queued_bytes
    _assert_conserved(ledger, shaper)


def _assert_conserved(ledger: dict[str, dict[str, int]], shaper) -> None:
    for channel, t in ledger.items():
        accounted = t["delivered"] + t["lost"] + t["dropped"] + t["refused"] + t["queued"]
        assert t["offered"] == accounted, channel
    e2e = shaper.totals
    assert e2e.offered_bytes == (
        e2e.delivered_bytes
        + e2e.lost_bytes
        + e2e.dropped_bytes
        + e2e.refused_bytes
        + shaper.queued_bytes()
    )


tdma_links = st.fixed_dictionaries(
    {
        "rate_bps": st.integers(20, 2000).map(lambda capacity: 8.0 * capacity),
        "topology": st.sampled_from(["shared", "mesh", "hub"]),
        "frame_bytes": st.integers(16, 300),
        "frame_overhead_bytes": st.integers(0, 20),
        "queue_limit_bytes": st.integers(300, 5000),  # holds a frame (the mission says so)
        "tdma_slot_s": st.one_of(st.none(), st.floats(0.05, 3.0)),
        "tdma_guard_s": st.floats(0.0, 0.5),
        "loss": st.fixed_dictionaries(
            {"model": st.sampled_from(["none", "bernoulli"]), "probability": st.floats(0, 0.5)}
        ),
        "seed": st.integers(0, 100),
    }
)
tdma_traffic = st.lists(
    st.lists(
        st.tuples(st.sampled_from(ROBOTS), st.sampled_from(ROBOTS), st.integers(0, 2000)),
        max_size=10,
    ),
    min_size=1,
    max_size=14,
)


@settings(max_examples=60, deadline=None)
@given(link=tdma_links, steps=tdma_traffic, tick_s=st.sampled_from([1.0, 0.5, 0.3]))
def test_tdma_robots_send_only_in_their_slots(link: dict, steps: list, tick_s: float) -> None:
    """Every frame on the air lies wholly in its sender's window (slot in id order, less
    the guard); no tick carries more than the one line's capacity; every byte accounted."""
    try:
        config = LinkConfig(**link, mac="tdma", hub_robot=2)
    except ValueError:
        assume(False)  # a slot that cannot hold a frame is refused (tested elsewhere)
    shaper = shaper_from_link_config(config, ROBOTS, tick_s)
    frames: list[tuple[tuple[int, ...], int, float, float]] = []
    for key, channel in shaper.channels.items():

        def record(tx, start_s, end_s, result, *, _key=key, _done=channel._fragment_done):
            frames.append((_key, tx.senders[0], start_s, end_s))
            _done(tx, start_s, end_s, result)

        channel._fragment_done = record
    shaper.advance(0, 0.0)
    ledger: dict[str, dict[str, int]] = {}
    seq = 0
    for k, step_offers in enumerate(steps, start=1):
        for src, dst, size in step_offers:
            if src != dst:
                seq += 1
                shaper.offer(src, Envelope(src, dst, seq, seq % 2, bytes(size)).encode())
        for row in shaper.advance(k, k * tick_s).stats.channels:
            assert row.sent_bytes <= math.floor(config.rate_bps / 8 * tick_s) + 1
            totals = ledger.setdefault(
                row.channel,
                dict.fromkeys(["offered", "delivered", "lost", "dropped", "refused"], 0),
            )
            for name in totals:
                totals[name] += getattr(row, f"{name}_bytes")
            totals["queued"] = row.queued_bytes
    slot_s, guard_s = config.slot_s, config.tdma_guard_s
    byte_s = 8.0 / config.rate_bps  # a slot starts on the byte that holds its instant
    for key, robot, start_s, end_s in frames:
        slot = math.floor((start_s + byte_s) / slot_s + 1e-9)
        assert key[slot % len(key)] == robot
        assert end_s <= slot * slot_s + slot_s - guard_s + 1e-9
    _assert_conserved(ledger, shaper)


def test_saturated_channel_uses_its_whole_capacity() -> None:
    shaper = shaper_from_link_config(LinkConfig(frame_overhead_bytes=4), ROBOTS, 1.0)
    shaper.advance(0, 0.0)
    sent = []
    for k in range(1, 30):
        for src, dst in [(1, 2), (2, 1)]:
            shaper.offer(src, Envelope(src, dst, k, 1, bytes(1000)).encode())
        sent.append(
            next(
                r for r in shaper.advance(k, float(k)).stats.channels if r.channel == "1-2"
            ).sent_bytes
        )
    assert sent == [600] * len(sent)


# --- the step gate -----------------------------------------------------------------


def test_gate_waits_for_done_reports_and_their_envelopes() -> None:
    gate = StepGate((1, 2))
    assert gate.missing(0) == []  # the first tick waits for nobody
    gate.processed(0)
    assert {m.robot for m in gate.missing(1)} == {1, 2}
    gate.on_done(1, 0, 2)
    gate.on_done(2, 0, 0)
    assert [m.robot for m in gate.missing(1)] == [1]
    gate.on_envelope(1)
    gate.on_envelope(1)
    assert gate.missing(1) == []


def test_gate_gives_up_on_a_dead_agent_and_takes_it_back() -> None:
    gate = StepGate((1, 2))
    gate.processed(0)
    gate.on_done(1, 0, 0)
    assert "robot 2 did not report step 0 done" in gate.missing(1)[0].describe(1)
    gate.give_up([2])
    gate.on_done(1, 1, 0)
    assert gate.missing(2) == []  # robot 2 is not waited for any more
    for _ in range(5):
        gate.on_envelope(2)
    gate.on_done(2, 1, 5)
    gate.on_done(2, 2, 5)  # back, and counted again
    gate.on_done(1, 2, 0)
    assert gate.missing(3) == []
    gate.on_envelope(2)  # a restarted agent's first envelope, ahead of its report
    gate.on_done(2, 3, 1, boot_id=7)  # a new boot id: it counts from 0 again
    gate.on_done(1, 3, 0)
    assert gate.missing(4) == []
    gate.on_done(2, 4, 3, boot_id=7)  # two more announced
    gate.on_done(1, 4, 0)
    gate.on_envelope(2)
    assert [m.robot for m in gate.missing(5)] == [2]
    gate.on_envelope(2)
    assert gate.missing(5) == []


def test_a_lower_count_without_a_new_boot_id_is_no_restart() -> None:
    gate = StepGate((1,))
    gate.processed(0)
    for _ in range(3):
        gate.on_envelope(1)
    gate.on_done(1, 0, 3, boot_id=5)
    gate.on_done(1, 1, 2, boot_id=5)  # the same process: no new base, nothing owed
    assert gate.missing(2) == []
    gate.on_done(1, 2, 4, boot_id=5)
    assert [m.robot for m in gate.missing(3)] == [1]


def test_gate_forgives_envelopes_that_never_came_and_waits_for_the_next_step_again() -> None:
    gate = StepGate((1, 2))
    gate.processed(0)
    gate.on_done(1, 0, 3)  # robot 1 announces three envelopes; one is lost on the way
    gate.on_envelope(1)
    gate.on_envelope(1)
    gate.on_done(2, 0, 0)
    assert "only 2 of its 3 envelopes arrived" in gate.missing(1)[0].describe(1)
    gate.give_up([1], step=1)
    assert gate.missing(1) == []
    gate.processed(1)
    gate.on_done(1, 1, 5)  # two more announced: the next step waits for exactly those
    gate.on_done(2, 1, 0)
    assert [m.robot for m in gate.missing(2)] == [1]
    gate.on_envelope(1)
    gate.on_envelope(1)
    assert gate.missing(2) == []  # not stuck a whole timeout on the lost one
