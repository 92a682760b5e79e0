"""Reliable delivery between two outboxes over a link that loses, repeats and reorders:
every message arrives exactly once, only lost segments are sent again, the bytes balance."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwmap.common.errors import WireError
from uwmap.common.wire import Envelope
from uwmap.link_shaper.factory import shaper_from_link_config
from uwmap.mission.model import LinkConfig
from uwmap.robot_agent import reliable as R
from uwmap.robot_agent.outbox import (
    ACK_ALONE_BYTES,
    ACK_ALONE_SHARE,
    MAC_BYTES,
    ChannelState,
    Outbox,
)

CAPACITY = 150.0  # bytes per step: a slow link, so messages cross over many steps


def _run(
    seed: int,
    loss: float,
    duplicate: float,
    max_delay: int,
    messages: int,
    image_every: int,
    steps: int = 4000,
    team_key: bytes | None = None,
) -> dict:
    """Robots 1 and 2 exchange Updates and images through a link that drops, repeats and
    delays each envelope at random; returns what each delivered and what was sent."""
    rng = random.Random(seed)
    boxes = {
        r: Outbox(
            r, [3 - r], default_capacity_bytes_per_step=CAPACITY, frame_bytes=64, team_key=team_key
        )
        for r in (1, 2)
    }
    sent: dict[int, list[bytes]] = {1: [], 2: []}
    got: dict[int, list[bytes]] = {1: [], 2: []}
    in_flight: list[tuple[int, int, bytes]] = []  # (due step, order, payload of an envelope)
    handed_bytes = {1: 0, 2: 0}
    images = {
        r: [rng.randbytes(rng.randint(300, 1300)) for _ in range(messages // 5)] for r in (1, 2)
    }
    for step in range(steps):
        for robot, box in boxes.items():
            if step < messages:  # one Update a step for a while
                update = f"update {robot} {step} ".encode() + rng.randbytes(rng.randint(20, 120))
                box.queue_graph(update)
                sent[robot].append(update)

            def pick(peer: int, count: int, robot: int = robot, step: int = step) -> list[bytes]:
                if step % image_every or not images[robot]:
                    return []
                image = images[robot].pop()
                sent[robot].append(image)
                return [image]

            for envelope in box.step(step, pick):
                handed_bytes[robot] += len(envelope.encode())
                if rng.random() < loss:
                    continue
                copies = 2 if rng.random() < duplicate else 1
                for _ in range(copies):
                    due = step + 1 + rng.randint(0, max_delay)
                    in_flight.append((due, rng.random(), envelope.encode()))
            box.set_channels({3 - robot: ChannelState(0, CAPACITY)})
        arriving = sorted(item for item in in_flight if item[0] <= step + 1)
        in_flight = [item for item in in_flight if item[0] > step + 1]
        for _, _, raw in arriving:
            envelope = Envelope.decode(raw)
            message = boxes[envelope.dst].take(envelope.src, envelope.payload, step + 1)
            if message is not None:
                got[envelope.dst].append(message)
        done = all(len(got[3 - r]) == len(sent[r]) for r in (1, 2)) and step >= messages
        if done and not in_flight and all(b.unacked(3 - r) == 0 for r, b in boxes.items()):
            break
    return {"sent": sent, "got": got, "boxes": boxes, "handed": handed_bytes, "step": step}


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    loss=st.floats(0.0, 0.5),
    duplicate=st.floats(0.0, 0.3),
    max_delay=st.integers(0, 6),
)
def test_every_message_arrives_exactly_once(seed, loss, duplicate, max_delay) -> None:
    run = _run(seed, loss, duplicate, max_delay, messages=60, image_every=7)
    for robot in (1, 2):
        # exactly once: the same multiset, nothing missing, nothing twice
        assert sorted(run["got"][3 - robot]) == sorted(run["sent"][robot])
        box = run["boxes"][robot]
        assert box.unacked(3 - robot) == 0  # and the sender knows it
        assert box.counters.bytes_sent == run["handed"][robot]  # every byte counted
        if loss == 0 and duplicate == 0 and max_delay == 0:
            assert box.counters.resent_msgs == 0


def test_only_the_lost_segment_is_sent_again() -> None:
    stream = R.SendStream(body_bytes=10)
    assert stream.push(bytes(35), "bulk") == 4  # one image, four segments
    receive = R.ReceiveStream()
    segments = [stream.queues["bulk"].popleft() for _ in range(4)]
    for segment in segments:
        stream.handed(segment, step=0, allowance_steps=3)
    for segment in (segments[0], segments[1], segments[3]):  # fragment 2 is lost
        assert receive.on_segment(segment) is None
    ack = receive.ack()
    assert ack.cumulative == 2 and ack.holds(3) and not ack.holds(2)
    assert ack.ranges == ((3, 4),)
    assert stream.on_ack(ack.cumulative, ((1, 1),)) == 3
    stream.mark_due(step=2)
    assert stream.next_due() is None  # not yet due
    stream.mark_due(step=3)
    assert stream.next_due() == segments[2]  # only the lost one, not the whole image
    stream.handed(segments[2], step=3, allowance_steps=3)
    assert stream.counters.resent == 1 and stream.counters.resent_bytes == 10 + 5
    assert receive.on_segment(segments[2]) == bytes(35)  # the image, whole, once
    assert receive.on_segment(segments[2]) is None and receive.counters.duplicates == 1


def test_a_segment_overtaken_by_a_later_one_of_its_class_is_due_at_once() -> None:
    """The link keeps each class in order: once a later segment of the class is
    acknowledged, an earlier one still unacknowledged was lost and goes again at once,
    not after its allowance; a later segment of the other class says nothing of it."""
    stream, receive = R.SendStream(body_bytes=10), R.ReceiveStream()
    for _ in range(3):
        stream.push(bytes(5), "graph")
    stream.push(bytes(5), "bulk")
    graph = [stream.queues["graph"].popleft() for _ in range(3)]
    bulk = stream.queues["bulk"].popleft()
    for segment in (*graph, bulk):
        stream.handed(segment, step=0, allowance_steps=20)
    receive.on_segment(bulk)  # the bulk segment overtook every graph one
    ack = receive.ack()
    stream.on_ack(ack.cumulative, _wire_ranges(ack), step=2)
    stream.mark_due(step=2)
    assert stream.next_due() is None
    receive.on_segment(graph[1])  # graph[0] was lost, graph[2] is still on its way
    ack = receive.ack()
    stream.on_ack(ack.cumulative, _wire_ranges(ack), step=3)
    stream.mark_due(step=3)
    assert stream.next_due() == graph[0]
    assert stream.outstanding[graph[2].seq].due_step == 20


def test_an_ack_of_a_segment_sent_twice_makes_none_handed_between_look_lost() -> None:
    """A segment sent again because its ack was late, then acknowledged: the ack may be
    for its first copy, so the segments handed between its two copies are not taken for
    overtaken (as they were, and each needless resend set off more of them)."""
    stream, receive = R.SendStream(body_bytes=10), R.ReceiveStream()
    for _ in range(3):
        stream.push(bytes(5), "bulk")
    first, second, third = (stream.queues["bulk"].popleft() for _ in range(3))
    stream.handed(first, step=0, allowance_steps=4)
    stream.handed(second, step=1, allowance_steps=20)
    stream.mark_due(step=4)
    assert stream.next_due() == first
    stream.handed(first, step=4, allowance_steps=4)  # late, not lost: sent again
    stream.handed(third, step=4, allowance_steps=20)
    receive.on_segment(first)  # the first copy arrives
    ack = receive.ack()
    stream.on_ack(ack.cumulative, _wire_ranges(ack), step=5)
    stream.mark_due(step=5)
    assert stream.next_due() is None
    assert stream.outstanding[second.seq].due_step == 21


def test_an_image_segment_waits_for_its_own_class_round_trip() -> None:
    """At the modem, images wait behind every graph message, even those handed after
    them: their round trips are timed apart from the graph's, and a segment of either
    class waits as long as its own class has taken."""
    stream = R.SendStream(body_bytes=10)
    step = 0
    for _ in range(8):
        stream.push(bytes(5), "graph")
        stream.push(bytes(5), "bulk")
        graph, bulk = stream.queues["graph"].popleft(), stream.queues["bulk"].popleft()
        stream.handed(graph, step=step, allowance_steps=3)
        stream.handed(bulk, step=step, allowance_steps=3)
        stream.on_ack(graph.seq + 1, step=step + 2)  # the graph back in 2 steps
        stream.on_ack(bulk.seq + 1, step=step + 12)  # the image in 12
        step += 12
    assert stream.measured_allowance("graph") <= 4
    assert stream.measured_allowance("bulk") >= 12
    stream.push(bytes(5), "bulk")
    bulk = stream.queues["bulk"].popleft()
    stream.handed(bulk, step=step, allowance_steps=3)
    assert stream.outstanding[bulk.seq].due_step >= step + 12


def test_a_lossless_slow_link_carries_updates_and_images_without_resends() -> None:
    """Two robots on a lossless half-duplex link at 1200 bit/s, through the link shaper,
    each with an Update every step and an image when the strategy is asked: nothing is
    sent twice while they do. (Images waiting behind the graph messages timed out on the
    graph's round trip, and more than a third of the images' bytes went twice.)"""
    link = LinkConfig(rate_bps=1200, frame_bytes=256)
    shaper = shaper_from_link_config(link, [1, 2], 1.0)
    capacity = 1200 / 8 / 2  # a half-duplex channel's share of each end
    boxes = {r: Outbox(r, [3 - r], default_capacity_bytes_per_step=capacity) for r in (1, 2)}
    rng = random.Random(5)
    images = {r: 0 for r in (1, 2)}
    got = {1: 0, 2: 0}
    backlogs: dict = {}
    resent_while_busy = {}
    for step in range(400):
        if step == 300:  # (an idle link's probe may then send an ack's segment early)
            resent_while_busy = {r: box.counters.resent_msgs for r, box in boxes.items()}
        output = shaper.advance(step, float(step))
        backlogs = {report.robot: report for report in output.backlogs}
        for dst, raw in output.deliveries:
            envelope = Envelope.decode(raw)
            if boxes[dst].take(envelope.src, envelope.payload, step) is not None:
                got[dst] += 1
        for robot, box in boxes.items():
            if robot in backlogs:
                box.set_channels(
                    {
                        c.peer: ChannelState(c.queued_bytes, c.capacity_bytes_per_step)
                        for c in backlogs[robot].channels
                    }
                )
            if step < 300:
                box.queue_graph(rng.randbytes(rng.randint(30, 50)))

            def pick(peer: int, count: int, robot: int = robot, step: int = step) -> list[bytes]:
                if step >= 300:
                    return []
                images[robot] += 1
                return [rng.randbytes(530)]

            for envelope in box.step(step, pick):
                shaper.offer(robot, envelope.encode())
    assert min(images.values()) >= 10
    assert got[1] > 300 and got[2] > 300
    assert resent_while_busy == {1: 0, 2: 0}
    for box in boxes.values():
        assert box.unacked(3 - box.robot) == 0


def test_on_a_slow_link_acks_alone_keep_to_their_share_and_cause_no_resends() -> None:
    """Robot 1 sends an Update every fourth step over a lossless 300 bit/s link; robot 2
    has nothing to carry its acks. One ack alone a step was a fifth of such a link's bytes:
    now they keep within ``ACK_ALONE_SHARE`` of its capacity, and the sender, waiting as
    long as they are held, sends nothing twice."""
    link = LinkConfig(rate_bps=300, frame_bytes=256)
    shaper = shaper_from_link_config(link, [1, 2], 1.0)
    capacity = 300 / 8 / 2
    boxes = {r: Outbox(r, [3 - r], default_capacity_bytes_per_step=capacity) for r in (1, 2)}
    rng = random.Random(3)
    got = 0
    steps = 600
    for step in range(steps + 60):
        output = shaper.advance(step, float(step))
        for dst, raw in output.deliveries:
            envelope = Envelope.decode(raw)
            got += boxes[dst].take(envelope.src, envelope.payload, step) is not None
        for report in output.backlogs:
            boxes[report.robot].set_channels(
                {
                    c.peer: ChannelState(c.queued_bytes, c.capacity_bytes_per_step)
                    for c in report.channels
                }
            )
        if step < steps and step % 4 == 0:
            boxes[1].queue_graph(rng.randbytes(20))
        for robot, box in boxes.items():
            for envelope in box.step(step, lambda peer, count: []):
                shaper.offer(robot, envelope.encode())
    reported = boxes[2].capacity_bytes_per_step(1)  # the channel's, both ends
    interval = boxes[2].ack_interval_steps(1)
    assert interval == int(ACK_ALONE_BYTES / (ACK_ALONE_SHARE * reported)) > 1
    assert got == steps // 4
    acks = boxes[2].counters
    assert acks.acks_sent <= (steps + 60) // interval + 1
    assert acks.bytes_sent <= ACK_ALONE_BYTES * ((steps + 60) // interval + 1)
    assert acks.bytes_sent <= 2 * ACK_ALONE_SHARE * reported * (steps + 60)
    assert boxes[1].counters.resent_msgs == 0
    assert boxes[1].unacked(2) == 0


def test_a_duplicate_is_acknowledged_at_once_between_acks_alone() -> None:
    """A segment that comes twice means its sender missed our ack: the ack goes alone in
    that step, not at the next ack alone's turn."""
    capacity = 300 / 8 / 2
    sender = Outbox(1, [2], default_capacity_bytes_per_step=capacity)
    receiver = Outbox(2, [1], default_capacity_bytes_per_step=capacity)
    sender.queue_graph(b"an Update")
    (envelope,) = sender.step(0, lambda peer, count: [])
    receiver.take(1, envelope.payload, 1)
    assert len(receiver.step(1, lambda peer, count: [])) == 1  # the first ack: at once
    receiver.take(1, envelope.payload, 2)  # as if our ack were lost
    assert len(receiver.step(2, lambda peer, count: [])) == 1
    assert receiver.ack_interval_steps(1) > 2
    sender.queue_graph(b"another Update")
    (envelope,) = sender.step(3, lambda peer, count: [])
    receiver.take(1, envelope.payload, 4)
    assert receiver.step(4, lambda peer, count: []) == []  # new, not a duplicate: it waits
    assert receiver.receive[1].ack_owed


def _wire_ranges(ack: R.Ack) -> tuple[tuple[int, int], ...]:
    return tuple((start - ack.cumulative, end - start) for start, end in ack.ranges)


def test_sequence_numbers_wrap_on_the_wire() -> None:
    stream, receive = R.SendStream(body_bytes=4), R.ReceiveStream()
    stream.next_seq = receive.cumulative = 65_530  # near the 16-bit wrap
    for k in range(20):
        stream.push(k.to_bytes(2, "little"), "graph")
    got = []
    while stream.queues["graph"]:
        segment = stream.queues["graph"].popleft()
        stream.handed(segment, 0, 3)
        decoded = R.decode(segment.encode(receive.ack()))
        assert decoded.segment is not None
        message = receive.on_segment(decoded.segment)
        got.append(int.from_bytes(message, "little"))
    assert got == list(range(20)) and receive.cumulative == 65_550
    ack = receive.ack()
    assert stream.on_ack(ack.cumulative % 65_536, ()) == 20


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "truncated"),
        (b"\x01abc", "bad_type"),
        (bytes([R.SEGMENT, 0, 0]), "truncated"),
        (bytes([R.SEGMENT, 0, 0, 2, 2]) + b"x", "bad_fragment"),
        (bytes([R.SEGMENT, 0, 0, 0, 0]) + b"x", "bad_fragment"),
        (bytes([R.SEGMENT, 0, 0, 0, 1]), "truncated"),
        (bytes([R.ACK, 0, 0, 9]) + bytes(36), "bad_ack"),
        (bytes([R.ACK, 0, 0, 2, 1, 0, 1, 0]), "truncated"),
        (bytes([R.ACK, 0, 0, 1, 0, 0, 1, 0]), "bad_ack"),  # a range at offset 0
        (bytes([R.ACK, 0, 0, 2, 2, 0, 2, 0, 3, 0, 1, 0]), "bad_ack"),  # ranges overlap
        (bytes([R.ACK, 0, 0, 0, 7]), "bad_length"),
        (bytes([R.TEAM_ACK]), "truncated"),
        (bytes([R.TEAM_ACK, 0]), "bad_ack"),  # no bitmap
        (bytes([R.TEAM_ACK, 33]) + bytes(66), "bad_ack"),  # wider than any team
        (bytes([R.TEAM_ACK, 1, 0]), "truncated"),
        (bytes([R.TEAM_ACK, 1, 0, 0]), "bad_ack"),  # for nobody
        (bytes([R.TEAM_ACK, 1, 2, 0, 0, 0]), "truncated"),  # robot 1's block cut short
        (bytes([R.TEAM_ACK, 1, 2, 0, 0, 0, 0, 9]), "bad_length"),
        (bytes([R.TEAM_ACK, 1, 0, 2, 0, 0, 9]) + bytes(36), "bad_ack"),  # 9 ranges
    ],
)
def test_malformed_link_payloads_are_refused_by_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(WireError) as error:
        R.decode(payload)
    assert error.value.reason == reason


def test_a_receiver_keeps_bounded_state_against_segments_from_the_future() -> None:
    receive = R.ReceiveStream()
    for seq in range(0, 60_000, 7):  # mostly far ahead of anything held
        receive.on_segment(R.Segment(seq % 65_536, 0, 2, b"x"))
    assert len(receive.partial) <= R.MAX_PARTIAL_MESSAGES
    assert len(receive.above) <= R.RECEIVE_WINDOW
    assert receive.counters.out_of_window > 0


def test_the_last_segment_lost_goes_again_as_soon_as_the_link_is_idle() -> None:
    """Nothing later can show the loss of an exchange's last segment, and its allowance
    may be long (a queue measured earlier): on an idle link it goes again after the
    empty queue's round trip, not after the allowance."""
    box = Outbox(1, [2], default_capacity_bytes_per_step=CAPACITY, frame_bytes=64)
    stream = box.send[2]
    stream.round_trips["graph"] = R.RoundTrip(30.0, 5.0)  # measured earlier
    box.queue_graph(b"the last update", [2])
    handed = {0: box.step(0, lambda peer, n: [])}
    assert len(handed[0]) == 1  # ... and lost on the way
    entry = next(iter(stream.outstanding.values()))
    assert entry.due_step >= 50
    for step in range(1, 10):
        handed[step] = box.step(step, lambda peer, n: [])
    again = [step for step, envelopes in handed.items() if envelopes and step > 0]
    assert again and again[0] <= 5, again
    assert box.counters.resent_msgs == len(again)


def test_after_an_outage_a_stale_report_of_a_long_queue_does_not_stall_the_stream() -> None:
    """An outage longer than the longest allowance (the window full, every allowance at
    its cap), then recovery during which no report of the shaper's comes in time to be
    read (in realtime a report reaches the agent after the step it belongs to), the
    last one read having shown a queue beyond the horizon (the half-duplex channel busy
    with the peer's own backlog). The sender must not wait for a report that never
    comes: it reckons its queue drains, and every segment is acknowledged within a
    bounded number of steps."""
    outage = range(5, 5 + R.MAX_ALLOWANCE_STEPS + 30)
    reports_until = outage.stop + 3  # then no report is read in time again
    messages = outage.stop + 10
    sender = Outbox(2, [1], default_capacity_bytes_per_step=CAPACITY, frame_bytes=64)
    receiver = Outbox(1, [2], default_capacity_bytes_per_step=CAPACITY, frame_bytes=64)
    sent, got = [], []
    queue: list[Envelope] = []  # at the shaper, 2 -> 1, in order
    credit, acks = 0.0, []
    for step in range(messages + 200):
        if step < reports_until:
            queued = sum(len(e.payload) for e in queue)
            if step == reports_until - 1:
                queued = int(6 * CAPACITY)  # the last report read: a long queue
            sender.set_channels({1: ChannelState(queued, CAPACITY)})
        receiver.set_channels({2: ChannelState(0, CAPACITY)})
        for payload in acks:
            sender.take(1, payload, step)
        if step < messages:  # one Update a step
            update = f"update {step} ".encode() + bytes(30)
            sender.queue_graph(update)
            sent.append(update)
        queue += sender.step(step, lambda peer, n: [])
        credit, delivered = credit + CAPACITY, []
        while queue and credit >= len(queue[0].payload):
            credit -= len(queue[0].payload)
            delivered.append(queue.pop(0))
        if not queue:
            credit = 0.0  # no burst: an idle channel saves nothing
        for envelope in delivered:
            if step not in outage:
                message = receiver.take(2, envelope.payload, step)
                if message is not None:
                    got.append(message)
        acks = [e.payload for e in receiver.step(step, lambda peer, n: [])]
        if step in outage:
            acks = []
        if step >= messages and sender.unacked(1) == 0:
            break
    assert sender.unacked(1) == 0, (step, len(sender.send[1].outstanding), sender.budget(1))
    assert sorted(got) == sorted(sent)
    assert step < messages + R.MAX_ALLOWANCE_STEPS, step


TEAM_KEY = bytes(range(32))


def test_an_authenticated_link_delivers_everything_once_despite_replays() -> None:
    plain = _run(5, loss=0.1, duplicate=0.3, max_delay=3, messages=60, image_every=7)
    signed = _run(
        5, loss=0.1, duplicate=0.3, max_delay=3, messages=60, image_every=7, team_key=TEAM_KEY
    )
    for r in (1, 2):
        assert sorted(signed["got"][3 - r]) == sorted(signed["sent"][r])  # replays: taken once
        assert len(signed["sent"][r]) == len(plain["sent"][r])
    envelopes = sum(b.counters.envelopes_sent for b in signed["boxes"].values())
    assert envelopes > 0 and all(b.team_key == TEAM_KEY for b in signed["boxes"].values())


def test_a_payload_without_the_team_mac_is_refused() -> None:
    sender = Outbox(1, [2], default_capacity_bytes_per_step=CAPACITY, team_key=TEAM_KEY)
    receiver = Outbox(2, [1], default_capacity_bytes_per_step=CAPACITY, team_key=TEAM_KEY)
    stranger = Outbox(1, [2], default_capacity_bytes_per_step=CAPACITY, team_key=b"x" * 32)
    unsigned = Outbox(1, [2], default_capacity_bytes_per_step=CAPACITY)
    for box in (sender, stranger, unsigned):
        box.queue_graph(b"an update of twenty bytes")
    good = sender.step(0, lambda peer, count: [])[0].payload
    assert receiver.take(1, good, 0) == b"an update of twenty bytes"
    forged = [
        stranger.step(0, lambda peer, count: [])[0].payload,  # another key
        unsigned.step(0, lambda peer, count: [])[0].payload,  # no MAC at all
        good[:-1] + bytes([good[-1] ^ 1]),  # a bit flipped
        good[:MAC_BYTES],
        b"",
    ]
    for payload in forged:
        with pytest.raises(WireError) as error:
            receiver.take(1, payload, 1)
        assert error.value.reason == "bad_mac"
    # from robot 1 to robot 2 is not from robot 3: the MAC covers the addresses
    other = Outbox(2, [1, 3], default_capacity_bytes_per_step=CAPACITY, team_key=TEAM_KEY)
    with pytest.raises(WireError):
        other.take(3, good, 1)
    assert receiver.take(1, good, 2) is None  # a replay changes nothing
