"""Broadcast on a channel the whole team hears: one transmission per segment, taken by every
peer; each peer acknowledges on its own and a segment goes again only while some peer
lacks it; a peer that never acknowledges gets its messages over its own stream and stalls
nobody else; every message arrives exactly once at every peer, and the shaper carries a
broadcast once, to every robot, and refuses it where the channels do not reach all."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from uwmap.common.wire import BROADCAST, PRIORITY_GRAPH, Envelope
from uwmap.link_shaper.factory import shaper_from_link_config
from uwmap.mission.model import LinkConfig
from uwmap.robot_agent import reliable as R
from uwmap.robot_agent.outbox import ChannelState, Outbox

ROBOTS = (1, 2, 3, 4)
CAPACITY = 150.0  # bytes a step of one robot's airtime


def _team(team_key: bytes | None = None) -> dict[int, Outbox]:
    return {
        r: Outbox(
            r,
            [p for p in ROBOTS if p != r],
            default_capacity_bytes_per_step=CAPACITY,
            frame_bytes=128,
            team_key=team_key,
            broadcast=True,
        )
        for r in ROBOTS
    }


def _run(
    seed: int,
    loss: float,
    *,
    deaf: frozenset[int] = frozenset(),
    messages: int = 30,
    steps: int = 3000,
    team_key: bytes | None = None,
    senders: tuple[int, ...] = (1,),
) -> dict:
    """Robot 1 broadcasts Updates and images to robots 2-4, who only acknowledge (or, with
    ``senders``, each of those broadcasts Updates too); each copy of an envelope is lost on
    its own (a receiver's modem). ``deaf``: robots that hear nothing robot 1 broadcasts
    (they still hear what is addressed to them)."""
    rng = random.Random(seed)
    boxes = _team(team_key)
    sent: list[bytes] = []
    by: dict[int, list[bytes]] = {r: [] for r in ROBOTS}  # what each robot sent
    got: dict[int, list[bytes]] = {r: [] for r in ROBOTS}
    acks_per_step: list[int] = []  # envelopes of acks alone a robot handed in one step
    in_flight: list[tuple[int, float, int, bytes]] = []  # (due, order, receiver, envelope)
    handed = {r: 0 for r in ROBOTS}
    envelopes: list[Envelope] = []
    images = [rng.randbytes(rng.randint(200, 700)) for _ in range(messages // 5)]
    for step in range(steps):
        for robot, box in boxes.items():
            if robot in senders and step < messages:
                update = f"update {robot} {step} ".encode() + rng.randbytes(rng.randint(20, 100))
                box.queue_graph(update)  # to every peer: one broadcast
                by[robot].append(update)
                if robot == 1:
                    sent.append(update)

            def pick(peer: int, count: int, robot: int = robot, step: int = step) -> list[bytes]:
                if robot != 1 or step % 5 or not images:
                    return []
                sent.append(images[-1])
                return [images.pop()]

            handed_now = box.step(step, pick)
            if team_key is None:  # (a MAC'd payload does not decode as it is)
                acks_per_step.append(sum(R.decode(e.payload).segment is None for e in handed_now))
            for envelope in handed_now:
                raw = envelope.encode()
                handed[robot] += len(raw)
                if robot == 1:
                    envelopes.append(envelope)
                receivers = (
                    [p for p in ROBOTS if p != robot]
                    if envelope.dst == BROADCAST
                    else [envelope.dst]
                )
                for receiver in receivers:
                    if envelope.dst == BROADCAST and receiver in deaf:
                        continue
                    if rng.random() >= loss:
                        in_flight.append((step + 1, rng.random(), receiver, raw))
            box.set_channels({BROADCAST: ChannelState(0, CAPACITY)})
        arriving = sorted(item for item in in_flight if item[0] <= step + 1)
        in_flight = [item for item in in_flight if item[0] > step + 1]
        for _, _, receiver, raw in arriving:
            envelope = Envelope.decode(raw)
            message = boxes[receiver].take(
                envelope.src, envelope.payload, step + 1, broadcast=envelope.dst == BROADCAST
            )
            if message is not None:
                got[receiver].append(message)
        expected = {r: sum(len(by[o]) for o in ROBOTS if o != r) for r in ROBOTS}
        expected[2] += len(sent) - len(by[1])  # robot 1's images
        expected[3] += len(sent) - len(by[1])
        expected[4] += len(sent) - len(by[1])
        done = step >= messages and all(len(got[r]) == expected[r] for r in ROBOTS)
        settled = all(boxes[s].unacked(p) == 0 for s in ROBOTS for p in ROBOTS if p != s)
        if done and not in_flight and settled:
            break
    return {
        "sent": sent,
        "by": by,
        "got": got,
        "boxes": boxes,
        "handed": handed,
        "envelopes": envelopes,
        "acks_per_step": acks_per_step,
    }


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), loss=st.floats(0.0, 0.4))
def test_every_peer_gets_every_broadcast_message_exactly_once(seed, loss) -> None:
    run = _run(seed, loss)
    box = run["boxes"][1]
    for peer in (2, 3, 4):
        assert sorted(run["got"][peer]) == sorted(run["sent"])  # nothing missing, none twice
        assert box.unacked(peer) == 0  # and the sender knows each has it
    for robot in ROBOTS:
        assert run["boxes"][robot].counters.bytes_sent == run["handed"][robot]  # all counted


def test_without_loss_each_segment_is_on_the_air_once_for_all_peers() -> None:
    run = _run(3, 0.0)
    box = run["boxes"][1]
    data = [e for e in run["envelopes"] if e.dst == BROADCAST]
    # every segment robot 1 sent went once, to all: nothing per peer, nothing again
    assert len(data) == box.counters.segments_sent and box.counters.resent_msgs == 0
    assert all(e.dst == BROADCAST for e in run["envelopes"])
    assert box.counters.repaired_msgs == 0
    # a peer's acks to robot 1 (of its broadcast) stay a few bytes each
    for peer in (2, 3, 4):
        acks = run["boxes"][peer].counters
        assert acks.acks_sent > 0
        assert acks.bytes_by_peer[1] <= acks.acks_sent * (
            Envelope.HEADER_BYTES + 1 + R.MAX_ACK_BYTES
        )


def test_acks_owed_to_several_peers_go_in_one_team_ack_a_step() -> None:
    run = _run(5, 0.2, senders=ROBOTS, messages=40)
    for robot in ROBOTS:  # every robot's Updates reached every other robot, once each
        others = [m for o in ROBOTS if o != robot for m in run["by"][o]]
        updates = [m for m in run["got"][robot] if m.startswith(b"update ")]
        assert sorted(updates) == sorted(others)
        assert all(run["boxes"][robot].unacked(p) == 0 for p in ROBOTS if p != robot)
    assert max(run["acks_per_step"]) == 1  # a robot's acks alone: one envelope a step
    team_acks = [
        e for e in run["envelopes"] if R.decode(e.payload).team_acks and e.dst == BROADCAST
    ]
    assert team_acks  # robot 1 acknowledged the three others' broadcasts in one
    entries = R.decode(team_acks[0].payload).team_acks
    assert len(entries) >= 2 and all(heard is not None for _, _, heard in entries)


def test_a_team_ack_round_trips_and_each_peer_takes_only_its_own_part() -> None:
    acks = {2: (None, R.Ack(7, ((9, 11),))), 4: (R.Ack(3), R.Ack(70_000))}
    payload = R.team_ack(ROBOTS, acks)
    # type, width, two bitmaps of one byte, then 2's broadcast ack, 4's own-stream and broadcast
    assert len(payload) == 4 + (3 + 4) + 3 + 3
    decoded = R.decode(payload)
    assert decoded.broadcast and decoded.segment is None
    assert decoded.team_acks == (
        (1, None, (7, ((2, 2),))),
        (3, (3, ()), (70_000 % 65_536, ())),
    )
    # robot 3, who sent this team ack, applies nothing that names 2 or 4 to itself
    boxes = _team()
    boxes[4].queue_graph(b"for all")
    boxes[4].queue_graph(b"for 3 only", [3])
    boxes[4].step(0, lambda peer, n: [])
    before = {p: boxes[4].unacked(p) for p in (1, 2, 3)}
    boxes[4].take(3, R.team_ack(ROBOTS, {1: (R.Ack(5), R.Ack(5))}), 1, broadcast=True)
    assert {p: boxes[4].unacked(p) for p in (1, 2, 3)} == before  # not for robot 4
    boxes[4].take(3, R.team_ack(ROBOTS, {4: (R.Ack(1), R.Ack(1))}), 1, broadcast=True)
    assert boxes[4].unacked(3) == 0 and boxes[4].unacked(2) == before[2] == 1


def test_a_segment_lost_to_one_peer_goes_again_until_that_peer_has_it() -> None:
    box = _team()[1]
    box.queue_graph(b"u" * 40)
    (first,) = box.step(0, lambda peer, n: [])
    assert first.dst == BROADCAST
    segment = R.decode(first.payload).segment
    assert segment is not None
    # peers 2 and 3 hold it, peer 4 lost it
    for peer in (2, 3):
        box.take(peer, R.acks_alone(None, R.Ack(segment.seq + 1)), step=3)
    assert box.unacked(2) == box.unacked(3) == 0 and box.unacked(4) == 1
    box.set_channels({BROADCAST: ChannelState(0, CAPACITY)})
    again, step = [], 0
    while not again:  # once overdue, it goes again, on the broadcast: one airtime
        step += 1
        again = box.step(step, lambda peer, n: [])
        assert step < 64
    assert [e.dst for e in again] == [BROADCAST]
    assert R.decode(again[0].payload).segment == segment
    box.take(4, R.acks_alone(None, R.Ack(segment.seq + 1)), step=step + 2)
    assert box.unacked(4) == 0 and box.counters.repaired_msgs == 0
    assert not [e for k in range(step + 1, step + 140) for e in box.step(k, lambda p, n: [])]


def test_a_peer_that_never_hears_the_broadcast_gets_it_over_its_own_stream() -> None:
    run = _run(7, 0.1, deaf=frozenset({4}), messages=40)
    box = run["boxes"][1]
    for peer in (2, 3, 4):  # robot 4 too, exactly once, as repairs
        assert sorted(run["got"][peer]) == sorted(run["sent"])
        assert box.unacked(peer) == 0
    # each to robot 4 (and a few to a peer that lost a segment three times over)
    assert len(run["sent"]) <= box.counters.repaired_msgs < len(run["sent"]) + 5
    unicast = [e for e in run["envelopes"] if e.dst != BROADCAST]
    assert sum(e.dst == 4 for e in unicast) > 0.9 * len(unicast)


def test_a_message_that_comes_both_as_a_repair_and_on_the_broadcast_is_taken_once() -> None:
    heard = R.BroadcastReceiveStream()
    message = b"m" * 30
    assert heard.on_repair(5, message) == message
    assert heard.on_segment(R.Segment(5, 0, 1, message)) is None  # the broadcast copy
    assert heard.on_segment(R.Segment(6, 0, 1, b"next")) == b"next"  # the next one is new
    assert heard.on_segment(R.Segment(0, 0, 1, b"zero")) == b"zero"
    assert heard.on_repair(0, b"zero") is None  # and the other way round


def test_the_floor_moves_a_receiver_past_a_hole_nobody_will_fill() -> None:
    heard = R.BroadcastReceiveStream()
    heard.on_segment(R.Segment(0, 0, 1, b"a"))
    heard.on_segment(R.Segment(2, 0, 2, b"b"))  # 1 lost; 2 is half of a message 2-3
    heard.on_segment(R.Segment(5, 1, 2, b"c"))  # half of 4-5: 4 lost
    assert heard.ack().cumulative == 1
    heard.on_floor(2)  # 1 is settled: it came to us, or will, as a repair
    assert heard.ack() == R.Ack(3, ((5, 6),))  # 2 was held
    assert heard.on_segment(R.Segment(3, 1, 2, b"d")) == b"bd"  # 2-3 still completes
    heard.on_floor(5)  # and 4: the message 4-5 cannot complete here
    assert heard.ack() == R.Ack(6) and not heard.partial


def test_the_shaper_carries_a_broadcast_once_to_every_other_robot() -> None:
    link = LinkConfig(topology="shared", rate_bps=4800.0)
    shaper = shaper_from_link_config(link, list(ROBOTS), 1.0)
    shaper.advance(0, 0.0)
    envelope = Envelope(2, BROADCAST, 0, PRIORITY_GRAPH, b"x" * 100)
    assert shaper.offer(2, envelope.encode()) == "queued"
    out = shaper.advance(1, 1.0)
    assert sorted(dst for dst, _ in out.deliveries) == [1, 3, 4]
    assert all(raw == envelope.encode() for _, raw in out.deliveries)
    (row,) = [r for r in out.stats.channels if r.channel == "shared"]
    assert row.sent_bytes == 100  # one airtime
    assert row.delivered_msgs == 1 and shaper.totals.delivered_bytes == 100
    assert shaper.totals.offered_bytes == 100
    # another robot's key cannot broadcast in robot 2's name
    assert shaper.offer(3, envelope.encode()) == "src_mismatch"


def test_a_broadcast_lost_to_some_receivers_reaches_the_others() -> None:
    link = LinkConfig(
        topology="shared", rate_bps=4800.0, loss={"model": "bernoulli", "probability": 0.5}
    )
    shaper = shaper_from_link_config(link, list(ROBOTS), 1.0)
    shaper.advance(0, 0.0)
    heard: list[int] = []
    for k in range(40):
        shaper.offer(1, Envelope(1, BROADCAST, k, PRIORITY_GRAPH, b"y" * 50).encode())
        heard += [dst for dst, _ in shaper.advance(k + 1, k + 1.0).deliveries]
    assert set(heard) == {2, 3, 4}
    assert 40 < len(heard) < 120  # each copy on its own: some robots missed some
    totals = shaper.totals
    assert totals.offered_bytes == totals.delivered_bytes + totals.lost_bytes


def test_a_broadcast_on_a_mesh_or_hub_is_refused() -> None:
    for link in (LinkConfig(), LinkConfig(topology="hub", hub_robot=1)):
        shaper = shaper_from_link_config(link, list(ROBOTS), 1.0)
        envelope = Envelope(2, BROADCAST, 0, PRIORITY_GRAPH, b"z" * 10)
        assert shaper.offer(2, envelope.encode()) == "no_broadcast"
        assert shaper.totals.refused_bytes == 10


def test_an_authenticated_broadcast_is_taken_and_a_forged_one_refused() -> None:
    import pytest

    from uwmap.common.errors import WireError

    key = b"k" * 16
    run = _run(11, 0.2, team_key=key, messages=15)
    for peer in (2, 3, 4):
        assert sorted(run["got"][peer]) == sorted(run["sent"])
    box = _team(key)[2]
    forged = R.Segment(0, 0, 1, b"forged").encode_broadcast() + b"\0\0\0\0"
    with pytest.raises(WireError) as refused:
        box.take(1, forged, 0, broadcast=True)
    assert refused.value.reason == "bad_mac"
    # a robot's segment to one peer, taken as a broadcast: its MAC names that peer
    unicast = _team(key)[1]
    unicast.queue_graph(b"only for 2", [2])
    (envelope,) = unicast.step(0, lambda peer, n: [])
    assert envelope.dst == 2
    with pytest.raises(WireError):
        box.take(1, envelope.payload, 0, broadcast=True)


def test_random_teams_on_the_shared_channel_run_to_their_end_with_every_chain_heard() -> None:
    from uwmap.common.vertex import VertexRef
    from uwmap.launch.in_process import run_team
    from uwmap.launch.run import mission_for_strategy
    from uwmap.mission.model import Mission
    from uwmap.mission.random_mission import random_mission

    for seed, robots, strategy, mac, loss in [
        (5, 5, "multi", "none", 0.3),
        (6, 3, "gain", "tdma", 0.1),
    ]:
        data = random_mission(seed, robots=robots, scene_size_px=(1024, 768), max_frames=20)
        data = data.model_dump()
        data["link"].update(topology="shared", mac=mac)
        data["link"]["loss"] = {"model": "bernoulli", "probability": loss}
        data["clock"]["drain_steps"] = 150
        mission = mission_for_strategy(Mission.model_validate(data), strategy)
        run = run_team(mission)  # no agent raises
        for robot, agent in run.agents.items():
            assert agent.state.outbox.counters.broadcast_messages > 0
            for other, taken in run.frames_taken.items():
                if taken and other != robot:  # every peer's chain reached it, to its end
                    assert agent.state.graph.has_vertex(VertexRef(other, taken[-1]))
