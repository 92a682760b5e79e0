"""Reliable delivery of an agent's messages to each peer over a lossy acoustic link.

Pure: bytes in, bytes out. Every message for a peer (a Start, an Update, an Image) is cut
into segments that each fit one modem frame, so that a lost frame costs one segment, not the
whole message. Each sender numbers its segments to each peer (a 16-bit sequence number on the
wire, unwrapped against a window); the peer acknowledges what it holds with a cumulative
number and a bitmap of what it holds beyond it, piggybacked on its own segments or sent alone
when it has nothing else for that peer. A segment is sent again (only that segment) as soon
as the peer acknowledges a later one of its class (the link keeps a class in order, so it
was lost: TCP's RACK reasons so), else when it is not acknowledged in time, with its
allowance doubled each time up to four first allowances (the queue ahead is known: a long
silence is loss, not congestion); the first allowance is the larger of the caller's
estimate (the queue ahead) and the round trips measured so far (smoothed mean plus four
deviations, from segments acknowledged at their first try, as TCP does). On an idle link
the caller may send an overdue segment early (``probe``). Duplicates and reordering
are harmless: a segment is taken once, and a message is handed to the application as soon as
all its segments are in, in whatever order they came.

Segment on the wire (inside an envelope's payload), little-endian:

    type u8 (SEGMENT or SEGMENT_ACK), seq u16, fragment index u8, fragment count u8,
    [ack block if SEGMENT_ACK], body
    ACK alone: type u8 (ACK), ack block
    ack block: cumulative u16 (every seq below it is held), range count u8 (0..8), then per
    range of seqs held beyond it: offset from cumulative u16, length u16 (as TCP's SACK)

Segment header: 5 bytes, plus 3 to 35 when an ack rides along (3 with no hole). The type
bytes lie apart from the codec's message types (1..5), so a stray codec message is told
apart.

On a channel the whole team hears (the ``shared`` topology) a sender also has one broadcast
stream (``BroadcastSendStream``): one sequence space to every peer, each segment on the air
once and taken by every peer. Each peer acknowledges it on its own, with an ack block as
above sent to the broadcaster; a segment is outstanding, and sent again, only while some
peer still lacks it. A peer that still lacks a segment after ``BROADCAST_TRIES`` handings
is given the whole message over its own stream instead (a repair, tagged with the
message's first broadcast seq so that a copy that also completes on the broadcast is
taken once); when that leaves a peer with a hole nobody will fill, the broadcaster's
segments carry its floor (every seq below it is settled), and the peer's cumulative
number moves up to it.

    BROADCAST_SEGMENT: type u8, seq u16, fragment index u8, fragment count u8, body
    BROADCAST_SEGMENT_FLOOR: as BROADCAST_SEGMENT, then floor u16, then the body
    BROADCAST_ACK (to the broadcaster): type u8, ack block of its broadcast stream
    ACKS (to a peer): type u8, ack block of its own stream, ack block of its broadcast
    repair (a message of the peer's own stream): REPAIR u8, first broadcast seq u16, message
    TEAM_ACK (a broadcast, for several peers at once): type u8, bitmap width w u8 (1..32),
        w bytes: whose own stream to the sender it acknowledges, w bytes: whose broadcast,
        then per robot in that order, its ack block of each kind set (own stream first);
        bit i of a bitmap (byte i // 8, bit i % 8) is the team's i-th robot by id
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

from uwmap.common.errors import WireError

SEGMENT, SEGMENT_ACK, ACK = 0x10, 0x11, 0x12
BROADCAST_SEGMENT, BROADCAST_ACK, ACKS, BROADCAST_SEGMENT_FLOOR = 0x13, 0x14, 0x15, 0x16
REPAIR = 0x17  # first byte of a repaired broadcast message on a peer's own stream
TEAM_ACK = 0x18  # the acks owed to several peers, in one broadcast envelope
MAX_TEAM_BITMAP = 32  # bytes of a team ack's bitmap: teams of up to 256 robots
_FLOOR = struct.Struct("<H")
FLOOR_BYTES = _FLOOR.size
_REPAIR = struct.Struct("<BH")
_SEGMENT = struct.Struct("<BHBB")
_ACK = struct.Struct("<HB")
_RANGE = struct.Struct("<HH")
SEGMENT_HEADER_BYTES = _SEGMENT.size
MAX_RANGES = 8
MAX_ACK_BYTES = _ACK.size + MAX_RANGES * _RANGE.size
MAX_FRAGMENTS = 255
SEQ_MODULO = 1 << 16
HALF_WINDOW = 1 << 15
RECEIVE_WINDOW = 4096  # segments ahead of the cumulative ack a receiver keeps
MAX_PARTIAL_MESSAGES = 1024  # messages in reassembly per sender (memory bound)
MAX_ALLOWANCE_STEPS = 64  # no allowance is longer
BACKOFF_LIMIT = 4  # a retry waits at most this many times the current first allowance
# handings of a broadcast segment before a peer still without it gets the message over its
# own stream: a resend on the broadcast costs everyone's airtime, a repair only its own
BROADCAST_TRIES = 3
COMPLETED_MEMORY = 4096  # broadcast messages a receiver remembers having taken (repairs)

SegmentClass = Literal["graph", "bulk"]


def unwrap(seq16: int, near: int) -> int:
    """The full sequence number whose low 16 bits are ``seq16``, nearest to ``near``."""
    return near + ((seq16 - near + HALF_WINDOW) % SEQ_MODULO) - HALF_WINDOW


@dataclass(frozen=True)
class Ack:
    """What a receiver holds of one sender's segments: all below ``cumulative`` and those in
    ``ranges`` ((first, end) pairs, end exclusive, ascending). Full numbers."""

    cumulative: int
    ranges: tuple[tuple[int, int], ...] = ()

    def holds(self, seq: int) -> bool:
        return seq < self.cumulative or any(first <= seq < end for first, end in self.ranges)

    def encode(self) -> bytes:
        head = _ACK.pack(self.cumulative % SEQ_MODULO, len(self.ranges))
        body = b"".join(
            _RANGE.pack(first - self.cumulative, end - first) for first, end in self.ranges
        )
        return head + body


@dataclass(eq=False)
class MessageTracker:
    """How many of a message's segments the peer has not confirmed, and the facts (own
    edges, by key) the message carries, counted once the peer has it all."""

    unconfirmed: int
    facts: tuple[Hashable, ...] = ()


@dataclass(frozen=True)
class Segment:
    """One piece of a message: fragment ``index`` of ``count``, sequence number ``seq``."""

    seq: int
    index: int
    count: int
    body: bytes
    cls: SegmentClass = "graph"
    tracker: MessageTracker | BroadcastMessage | None = field(
        default=None, compare=False, repr=False
    )

    def encode(self, ack: Ack | None = None) -> bytes:
        kind = SEGMENT if ack is None else SEGMENT_ACK
        head = _SEGMENT.pack(kind, self.seq % SEQ_MODULO, self.index, self.count)
        return head + (ack.encode() if ack is not None else b"") + self.body

    def encode_broadcast(self, floor: int | None = None) -> bytes:
        """The payload of this segment of a broadcast stream, with the stream's floor
        (every seq below it settled) when a peer needs to be told it."""
        kind = BROADCAST_SEGMENT if floor is None else BROADCAST_SEGMENT_FLOOR
        head = _SEGMENT.pack(kind, self.seq % SEQ_MODULO, self.index, self.count)
        tail = b"" if floor is None else _FLOOR.pack(floor % SEQ_MODULO)
        return head + tail + self.body


@dataclass(frozen=True)
class Received:
    """A decoded payload: a segment (its 16-bit seq as sent), an ack, or both. The ack's
    ranges are offsets from its 16-bit cumulative number: (offset, length) pairs.
    ``broadcast``: the segment is of the sender's broadcast stream (``floor16`` its floor,
    if it carries one); ``broadcast_ack``: an ack of our broadcast stream, as
    (cumulative16, ranges)."""

    segment: Segment | None
    ack_cumulative16: int | None
    ack_ranges: tuple[tuple[int, int], ...] = ()
    broadcast: bool = False
    floor16: int | None = None
    broadcast_ack: tuple[int, tuple[tuple[int, int], ...]] | None = None
    team_acks: tuple[TeamAckEntry, ...] = ()


# one robot's part of a team ack: its index in the team (by id), the ack of its own stream
# to the sender and of its broadcast, each as (cumulative16, ranges) or None
AckBlock = tuple[int, tuple[tuple[int, int], ...]]
TeamAckEntry = tuple[int, AckBlock | None, AckBlock | None]


def decode(payload: bytes) -> Received:
    """Parse a payload; raises ``WireError`` naming what is wrong."""
    if not payload:
        raise WireError("truncated", "empty payload")
    kind = payload[0]
    if kind == TEAM_ACK:
        return Received(None, None, broadcast=True, team_acks=_decode_team_ack(payload))
    if kind in (ACK, BROADCAST_ACK, ACKS):
        cumulative, ranges, end = _decode_ack(payload, 1)
        received = Received(None, cumulative, ranges)
        if kind == BROADCAST_ACK:
            received = Received(None, None, broadcast_ack=(cumulative, ranges))
        elif kind == ACKS:
            b_cumulative, b_ranges, end = _decode_ack(payload, end)
            received = Received(None, cumulative, ranges, broadcast_ack=(b_cumulative, b_ranges))
        if len(payload) != end:
            raise WireError("bad_length", f"ack of {len(payload)} B")
        return received
    if kind not in (SEGMENT, SEGMENT_ACK, BROADCAST_SEGMENT, BROADCAST_SEGMENT_FLOOR):
        raise WireError("bad_type", f"link message type {kind}")
    if len(payload) < _SEGMENT.size:
        raise WireError("truncated", f"segment of {len(payload)} B")
    _, seq, index, count = _SEGMENT.unpack_from(payload)
    if count == 0 or index >= count:
        raise WireError("bad_fragment", f"fragment {index} of {count}")
    offset = _SEGMENT.size
    cumulative, ranges, floor = None, (), None
    if kind == SEGMENT_ACK:
        cumulative, ranges, offset = _decode_ack(payload, offset)
    elif kind == BROADCAST_SEGMENT_FLOOR:
        if len(payload) < offset + _FLOOR.size:
            raise WireError("truncated", "broadcast floor")
        (floor,) = _FLOOR.unpack_from(payload, offset)
        offset += _FLOOR.size
    body = bytes(payload[offset:])
    if not body:
        raise WireError("truncated", "segment without a body")
    broadcast = kind in (BROADCAST_SEGMENT, BROADCAST_SEGMENT_FLOOR)
    return Received(Segment(seq, index, count, body), cumulative, ranges, broadcast, floor)


def _decode_team_ack(payload: bytes) -> tuple[TeamAckEntry, ...]:
    if len(payload) < 2:
        raise WireError("truncated", "team ack")
    width = payload[1]
    if not 1 <= width <= MAX_TEAM_BITMAP:
        raise WireError("bad_ack", f"team ack bitmap of {width} B")
    offset = 2 + 2 * width
    if len(payload) < offset:
        raise WireError("truncated", "team ack bitmaps")
    own_bits = int.from_bytes(payload[2 : 2 + width], "little")
    heard_bits = int.from_bytes(payload[2 + width : offset], "little")
    if not own_bits | heard_bits:
        raise WireError("bad_ack", "team ack for nobody")
    entries = []
    for index in range(8 * width):
        blocks: list[AckBlock | None] = []
        for bits in (own_bits, heard_bits):
            block = None
            if bits >> index & 1:
                cumulative, ranges, offset = _decode_ack(payload, offset)
                block = (cumulative, ranges)
            blocks.append(block)
        if blocks != [None, None]:
            entries.append((index, blocks[0], blocks[1]))
    if len(payload) != offset:
        raise WireError("bad_length", f"team ack of {len(payload)} B")
    return tuple(entries)


def _decode_ack(payload: bytes, offset: int) -> tuple[int, tuple[tuple[int, int], ...], int]:
    """The ack block at ``offset``: cumulative (16 bits), ranges, where the block ends."""
    if len(payload) < offset + _ACK.size:
        raise WireError("truncated", "ack block")
    cumulative, count = _ACK.unpack_from(payload, offset)
    if count > MAX_RANGES:
        raise WireError("bad_ack", f"ack of {count} ranges")
    start = offset + _ACK.size
    end = start + count * _RANGE.size
    if len(payload) < end:
        raise WireError("truncated", "ack ranges")
    ranges = tuple(_RANGE.unpack_from(payload, start + i * _RANGE.size) for i in range(count))
    last = 0
    for first, length in ranges:
        if first <= last or length == 0:
            raise WireError("bad_ack", "ack ranges overlap, touch or are empty")
        last = first + length
    if last >= HALF_WINDOW:
        raise WireError("bad_ack", "ack range beyond the window")
    return cumulative, ranges, end


def ack_only(ack: Ack) -> bytes:
    """The payload of an ack sent alone."""
    return bytes([ACK]) + ack.encode()


def acks_alone(ack: Ack | None, broadcast_ack: Ack | None) -> bytes:
    """The payload of the acks owed to one peer, sent alone: of its stream to us, of its
    broadcast stream, or both in one payload."""
    if broadcast_ack is None:
        assert ack is not None
        return ack_only(ack)
    if ack is None:
        return bytes([BROADCAST_ACK]) + broadcast_ack.encode()
    return bytes([ACKS]) + ack.encode() + broadcast_ack.encode()


def team_ack(team: Sequence[int], acks: dict[int, tuple[Ack | None, Ack | None]]) -> bytes:
    """The payload of one broadcast carrying the acks owed to several peers: per peer (of
    ``team``, every robot by id), the ack of its own stream to us and of its broadcast,
    either None."""
    index = {robot: i for i, robot in enumerate(sorted(team))}
    width = max(1, (len(index) + 7) // 8)
    if width > MAX_TEAM_BITMAP:
        raise ValueError(f"a team of {len(index)} robots does not fit a team ack")
    own_bits = heard_bits = 0
    blocks = []
    for robot in sorted(acks, key=index.__getitem__):
        own, heard = acks[robot]
        if own is not None:
            own_bits |= 1 << index[robot]
            blocks.append(own.encode())
        if heard is not None:
            heard_bits |= 1 << index[robot]
            blocks.append(heard.encode())
    head = bytes([TEAM_ACK, width])
    bitmaps = own_bits.to_bytes(width, "little") + heard_bits.to_bytes(width, "little")
    return head + bitmaps + b"".join(blocks)


def repair(first_seq: int, message: bytes) -> bytes:
    """A broadcast message (first seq ``first_seq``) as a message of a peer's own stream."""
    return _REPAIR.pack(REPAIR, first_seq % SEQ_MODULO) + message


def parse_repair(message: bytes) -> tuple[int, bytes] | None:
    """(first broadcast seq, 16 bits, the message) of a repair; None if it is none."""
    if not message or message[0] != REPAIR:
        return None
    if len(message) <= _REPAIR.size:
        raise WireError("truncated", f"repair of {len(message)} B")
    _, first16 = _REPAIR.unpack_from(message)
    return first16, message[_REPAIR.size :]


# --- the sending side ---------------------------------------------------------------------


@dataclass
class Outstanding:
    """A segment handed to the modem and not acknowledged yet."""

    segment: Segment
    handed_step: int
    due_step: int
    allowance_steps: int
    handed_order: int  # when it was last handed, among all of the stream's handings
    tries: int = 1
    last_handed_step: int = -1
    waiting: set[int] = field(default_factory=set)  # broadcast: peers yet to acknowledge it
    first_order: int = -1  # handed_order of its first handing

    def acked_order(self) -> int:
        """The handing an ack of this segment surely answers: the first, once it went
        more than once (the ack cannot tell which copy arrived, as Karn's rule has it;
        taking the last made every segment handed between the two look overtaken, and a
        needless resend on a slow link set off more of them)."""
        return self.handed_order if self.tries == 1 else self.first_order


@dataclass
class RoundTrip:
    """The round trips of one class of a stream, in steps: smoothed mean and deviation
    (as TCP keeps them) and the shortest."""

    smoothed: float | None = None
    deviation: float = 0.0
    shortest: int | None = None

    def sample(self, steps: int) -> None:
        self.shortest = steps if self.shortest is None else min(self.shortest, steps)
        if self.smoothed is None:
            self.smoothed, self.deviation = float(steps), steps / 2.0
            return
        self.deviation += 0.25 * (abs(steps - self.smoothed) - self.deviation)
        self.smoothed += 0.125 * (steps - self.smoothed)

    def allowance(self) -> int:
        """Steps to wait for an ack, from the round trips measured (0 before the first)."""
        if self.smoothed is None:
            return 0
        return min(MAX_ALLOWANCE_STEPS, math.ceil(self.smoothed + 4.0 * self.deviation))


@dataclass
class SendCounters:
    resent: int = 0  # retransmissions
    resent_bytes: int = 0
    confirmed_facts: set[Hashable] = field(default_factory=set)  # of messages confirmed whole


class SendStream:
    """One sender's segments to one peer: queued, handed over and waiting for an ack, due
    again. The caller decides when a segment goes (one from ``next_due`` or from the class
    queues) and says when it did (``handed``)."""

    def __init__(self, body_bytes: int) -> None:
        if body_bytes < 1:
            raise ValueError(f"segment body must hold at least 1 byte, got {body_bytes}")
        self.body_bytes = body_bytes
        self.next_seq = 0
        self.queues: dict[SegmentClass, deque[Segment]] = {"graph": deque(), "bulk": deque()}
        self.outstanding: dict[int, Outstanding] = {}
        self.due: deque[int] = deque()  # outstanding seqs to send again, oldest first
        # per class (``_time_round_trip``): images wait at the modem behind every graph
        # message, handed before them or after
        self.round_trips: dict[SegmentClass, RoundTrip] = {
            "graph": RoundTrip(),
            "bulk": RoundTrip(),
        }
        self.counters = SendCounters()
        self._handings = 0
        # per class, the latest handing the peer has acknowledged: the link keeps a class
        # in order, so an earlier handing of that class still unacknowledged was lost
        self._acked_order: dict[SegmentClass, int] = {"graph": -1, "bulk": -1}

    def push(self, message: bytes, cls: SegmentClass, facts: tuple[Hashable, ...] = ()) -> int:
        """Queue ``message`` as segments of class ``cls``; how many. ``facts``: what it
        carries, added to ``confirmed_facts`` once the peer confirms it whole."""
        chunks = [message[i : i + self.body_bytes] for i in range(0, len(message), self.body_bytes)]
        if not chunks or len(chunks) > MAX_FRAGMENTS:
            raise ValueError(f"a message of {len(message)} B does not fit {MAX_FRAGMENTS} segments")
        tracker = self._tracker(message, cls, len(chunks), tuple(facts))
        for index, chunk in enumerate(chunks):
            segment = Segment(self.next_seq, index, len(chunks), chunk, cls, tracker)
            self.queues[cls].append(segment)
            self.next_seq += 1
        return len(chunks)

    def _tracker(
        self, message: bytes, cls: SegmentClass, count: int, facts: tuple[Hashable, ...]
    ) -> MessageTracker | BroadcastMessage:
        return MessageTracker(count, facts)

    def next_new(self, cls: SegmentClass) -> Segment | None:
        """The next queued segment of ``cls`` (the caller saw the queue is not empty)."""
        return self.queues[cls].popleft()

    def queued_bytes(self, cls: SegmentClass) -> int:
        return sum(len(s.body) + SEGMENT_HEADER_BYTES for s in self.queues[cls])

    def mark_due(self, step: int) -> None:
        """Move the outstanding segments whose ack is overdue at ``step`` to the due list."""
        waiting = set(self.due)
        for seq in sorted(self.outstanding):
            entry = self.outstanding[seq]
            if entry.due_step <= step and seq not in waiting:
                self.due.append(seq)

    def next_due(self) -> Segment | None:
        """The oldest segment due again (dropping those acknowledged meanwhile)."""
        while self.due:
            seq = self.due[0]
            if seq in self.outstanding:
                return self.outstanding[seq].segment
            self.due.popleft()
        return None

    def probe(self, step: int, min_age_steps: int) -> Segment | None:
        """The oldest outstanding segment last handed at least ``min_age_steps`` ago, to
        send again early while the link is idle: at the end of an exchange no later
        segment can show its loss, and its own allowance may be long (TCP's tail loss
        probe reasons so)."""
        for entry in self.outstanding.values():
            if step - entry.last_handed_step >= min_age_steps:
                return entry.segment
        return None

    def handed(self, segment: Segment, step: int, allowance_steps: int) -> bool:
        """``segment`` went to the modem at ``step``; expect its ack within the allowance.
        True if it was a retransmission."""
        entry = self.outstanding.get(segment.seq)
        size = len(segment.body) + SEGMENT_HEADER_BYTES
        allowance_steps = max(1, allowance_steps, self.measured_allowance(segment.cls))
        self._handings += 1
        if entry is None:
            self.outstanding[segment.seq] = self._new_entry(segment, step, allowance_steps)
            return False
        if self.due and self.due[0] == segment.seq:
            self.due.popleft()
        entry.tries += 1
        entry.handed_order = self._handings
        entry.last_handed_step = step
        # doubling, but not beyond a few first allowances: the link's queue is known, so a
        # long silence means loss, not congestion, and a stuck segment fills the window
        doubled = min(2 * entry.allowance_steps, BACKOFF_LIMIT * allowance_steps)
        entry.allowance_steps = min(MAX_ALLOWANCE_STEPS, max(allowance_steps, doubled))
        entry.due_step = step + entry.allowance_steps
        self.counters.resent += 1
        self.counters.resent_bytes += size
        return True

    def _new_entry(self, segment: Segment, step: int, allowance_steps: int) -> Outstanding:
        return Outstanding(
            segment,
            step,
            step + allowance_steps,
            allowance_steps,
            self._handings,
            1,
            step,
            first_order=self._handings,
        )

    def on_ack(
        self,
        cumulative16: int,
        ranges: tuple[tuple[int, int], ...] = (),
        step: int | None = None,
    ) -> int:
        """Forget every outstanding segment the peer holds (``ranges`` as on the wire:
        offsets from the cumulative number); how many were new to us. With ``step`` (when
        the ack came), segments acknowledged at their first try time the round trip."""
        if not self.outstanding:
            return 0
        cumulative = unwrap(cumulative16, min(self.outstanding))
        held_ranges = tuple((cumulative + o, cumulative + o + n) for o, n in ranges)
        ack = Ack(cumulative, held_ranges)
        held = [seq for seq in self.outstanding if ack.holds(seq)]
        for seq in held:
            entry = self.outstanding.pop(seq)
            cls = entry.segment.cls
            self._acked_order[cls] = max(self._acked_order[cls], entry.acked_order())
            if step is not None:
                self._time_round_trip(entry, step)
            tracker = entry.segment.tracker
            if tracker is not None:
                tracker.unconfirmed -= 1
                if tracker.unconfirmed == 0:
                    self.counters.confirmed_facts.update(tracker.facts)
        if held and step is not None:
            # a full set of ranges may leave out what is held beyond its last one
            described = held_ranges[-1][1] if len(ranges) == MAX_RANGES else math.inf
            self._overtaken(step, described)
        return len(held)

    def _overtaken(self, step: int, described: float) -> None:
        """Make due at once the segments a later one of their class overtook: the
        peer acknowledged that one, so these were lost (the link keeps each class in order,
        and the ack describes everything held below ``described``)."""
        for seq, entry in self.outstanding.items():
            if seq < described and entry.handed_order < self._acked_order[entry.segment.cls]:
                entry.due_step = min(entry.due_step, step)

    def _time_round_trip(self, entry: Outstanding, step: int) -> None:
        """Time the round trip that the ack at ``step`` of ``entry`` closes: from its
        first handing if it went once, or if the ack came back sooner after its last
        handing than any round trip of its class has taken (the link keeps a class in
        order, so the ack answers the first copy). Other acks of a segment sent more than
        once are not timed (Karn's rule); leaving out every such ack kept the round trip
        short that had made them go twice, and more went twice."""
        trips = self.round_trips[entry.segment.cls]
        shortest = trips.shortest
        if entry.tries == 1 or (shortest is not None and step - entry.last_handed_step < shortest):
            trips.sample(step - entry.handed_step)

    def measured_allowance(self, cls: SegmentClass) -> int:
        """Steps to wait for the ack of a segment of ``cls``, from the round trips
        measured of that class (0 before the first)."""
        return self.round_trips[cls].allowance()

    @property
    def unacked(self) -> int:
        """Segments handed over or queued that the peer has not confirmed yet."""
        return len(self.outstanding) + sum(len(q) for q in self.queues.values())


@dataclass(eq=False)
class BroadcastMessage:
    """A message of a broadcast stream: its bytes and class (for a repair), its seqs, the
    peers it is still for (``recipients``: a peer given it as a repair leaves), and per
    peer the segments it has not confirmed and the facts it carries."""

    message: bytes
    cls: SegmentClass
    first: int
    count: int
    recipients: set[int]
    missing: dict[int, int]
    facts: tuple[Hashable, ...] = ()


@dataclass
class BroadcastCounters:
    confirmed_facts: dict[int, set[Hashable]] = field(default_factory=dict)


class BroadcastSendStream(SendStream):
    """One sender's segments to every peer at once (a channel the whole team hears). As
    ``SendStream``, with an acknowledgement per peer: a segment is outstanding while some
    peer it is for has not acknowledged it, its round trip timed when the last one has."""

    def __init__(self, body_bytes: int, peers: Iterable[int]) -> None:
        super().__init__(body_bytes)
        self.peers = tuple(sorted(peers))
        self.bcounters = BroadcastCounters(confirmed_facts={p: set() for p in self.peers})
        self.heard = {p: 0 for p in self.peers}  # each peer's latest cumulative number
        self._peer_order = {p: {"graph": -1, "bulk": -1} for p in self.peers}

    def _tracker(
        self, message: bytes, cls: SegmentClass, count: int, facts: tuple[Hashable, ...]
    ) -> BroadcastMessage:
        missing = {p: count for p in self.peers}
        return BroadcastMessage(message, cls, self.next_seq, count, set(self.peers), missing, facts)

    def _new_entry(self, segment: Segment, step: int, allowance_steps: int) -> Outstanding:
        entry = super()._new_entry(segment, step, allowance_steps)
        assert isinstance(segment.tracker, BroadcastMessage)
        entry.waiting = set(segment.tracker.recipients)
        return entry

    def next_new(self, cls: SegmentClass) -> Segment | None:
        """The next queued segment of ``cls`` some peer still needs (a message every peer
        was given as a repair is dropped)."""
        queue = self.queues[cls]
        while queue:
            segment = queue.popleft()
            tracker = segment.tracker
            assert isinstance(tracker, BroadcastMessage)
            if tracker.recipients:
                return segment
        return None

    def on_peer_ack(
        self,
        peer: int,
        cumulative16: int,
        ranges: tuple[tuple[int, int], ...] = (),
        step: int | None = None,
    ) -> int:
        """``peer``'s acknowledgement of this stream; how many segments it newly holds."""
        if peer not in self.heard:
            return 0
        cumulative = unwrap(cumulative16, self.heard[peer])
        self.heard[peer] = max(self.heard[peer], cumulative)
        held_ranges = tuple((cumulative + o, cumulative + o + n) for o, n in ranges)
        ack = Ack(cumulative, held_ranges)
        order = self._peer_order[peer]
        held = [s for s, e in self.outstanding.items() if peer in e.waiting and ack.holds(s)]
        for seq in held:
            entry = self.outstanding[seq]
            order[entry.segment.cls] = max(order[entry.segment.cls], entry.acked_order())
            self._confirm(entry, peer)
            if not entry.waiting:
                del self.outstanding[seq]
                if step is not None:
                    self._time_round_trip(entry, step)
        if held and step is not None:
            described = held_ranges[-1][1] if len(ranges) == MAX_RANGES else math.inf
            for seq, entry in self.outstanding.items():
                cls = entry.segment.cls
                if peer in entry.waiting and seq < described and entry.handed_order < order[cls]:
                    entry.due_step = min(entry.due_step, step)
        return len(held)

    def _confirm(self, entry: Outstanding, peer: int) -> None:
        entry.waiting.discard(peer)
        tracker = entry.segment.tracker
        assert isinstance(tracker, BroadcastMessage)
        if peer in tracker.missing:
            tracker.missing[peer] -= 1
            if tracker.missing[peer] == 0:
                del tracker.missing[peer]
                self.bcounters.confirmed_facts[peer].update(tracker.facts)

    def out_of_tries(self, segment: Segment) -> bool:
        """Whether ``segment``, due again, has had its handings on the broadcast."""
        entry = self.outstanding.get(segment.seq)
        return entry is not None and entry.tries >= BROADCAST_TRIES

    def give_up(self, segment: Segment) -> tuple[BroadcastMessage, tuple[int, ...]]:
        """The peers still without ``segment`` leave its message: they are to get it over
        their own streams. Returns the message and those peers."""
        tracker = segment.tracker
        assert isinstance(tracker, BroadcastMessage)
        entry = self.outstanding.get(segment.seq)
        peers = tuple(sorted(entry.waiting)) if entry is not None else ()
        for peer in peers:
            tracker.recipients.discard(peer)
            tracker.missing.pop(peer, None)
        for seq in range(tracker.first, tracker.first + tracker.count):
            other = self.outstanding.get(seq)
            if other is None:
                continue
            other.waiting.difference_update(peers)
            if not other.waiting:
                del self.outstanding[seq]
        if self.due and self.due[0] == segment.seq:
            self.due.popleft()
        return tracker, peers

    def floor(self, handing: int) -> int:
        """Every seq below it is settled: acknowledged by every peer it was for, or given
        up on the broadcast (``handing``: the seq of the segment being handed now, which
        is in neither the queues nor the outstanding ones)."""
        heads = [q[0].seq for q in self.queues.values() if q]
        return min([*self.outstanding, *heads, self.next_seq, handing])

    def floor_owed(self, handing: int) -> int | None:
        """The floor, if a peer is to be told it: some peer's cumulative number is below
        it (a hole of its that nobody will fill: it was given that message as a repair)."""
        floor = self.floor(handing)
        return floor if any(c < floor for c in self.heard.values()) else None

    def unacked_by(self, peer: int) -> int:
        """Segments of this stream ``peer`` has not confirmed (in flight or queued)."""
        flying = sum(1 for e in self.outstanding.values() if peer in e.waiting)
        queued = sum(
            1
            for q in self.queues.values()
            for s in q
            if isinstance(s.tracker, BroadcastMessage) and peer in s.tracker.recipients
        )
        return flying + queued


# --- the receiving side -------------------------------------------------------------------


@dataclass
class ReceiveCounters:
    segments: int = 0
    duplicates: int = 0
    out_of_window: int = 0
    messages: int = 0
    inconsistent: int = 0


@dataclass
class _Partial:
    count: int
    bodies: dict[int, bytes] = field(default_factory=dict)


class ReceiveStream:
    """One peer's segments to us: which are in, which messages are complete."""

    def __init__(self) -> None:
        self.cumulative = 0  # every seq below is in
        self.above: set[int] = set()  # seqs in beyond it
        self.partial: dict[int, _Partial] = {}  # by the message's first seq
        self.ack_owed = False
        self.ack_urgent = False  # a duplicate came: its sender missed our ack, or gave up on it
        self.counters = ReceiveCounters()

    def on_segment(self, segment: Segment) -> bytes | None:
        """Take one segment (its ``seq`` as on the wire, 16 bits); the whole message once
        its last missing segment is in, else None."""
        taken = self._take(segment)
        return None if taken is None else taken[1]

    def _take(self, segment: Segment) -> tuple[int, bytes] | None:
        """As ``on_segment``, with the message's first seq."""
        seq = unwrap(segment.seq, self.cumulative)
        self.ack_owed = True  # even a duplicate: its sender missed our ack
        if seq < self.cumulative or seq in self.above:
            self.counters.duplicates += 1
            self.ack_urgent = True
            return None
        if seq >= self.cumulative + RECEIVE_WINDOW:
            self.counters.out_of_window += 1
            return None
        first = seq - segment.index
        partial = self.partial.get(first)
        if partial is None:
            if len(self.partial) >= MAX_PARTIAL_MESSAGES:
                self.counters.out_of_window += 1
                return None
            partial = self.partial[first] = _Partial(segment.count)
        elif partial.count != segment.count:
            self.counters.inconsistent += 1
            return None
        self._mark(seq)
        self.counters.segments += 1
        partial.bodies[segment.index] = segment.body
        if len(partial.bodies) < partial.count:
            return None
        del self.partial[first]
        self.counters.messages += 1
        return first, b"".join(partial.bodies[i] for i in range(partial.count))

    def _mark(self, seq: int) -> None:
        self.above.add(seq)
        while self.cumulative in self.above:
            self.above.discard(self.cumulative)
            self.cumulative += 1

    def ack(self) -> Ack:
        """What we hold: the cumulative number and the first ``MAX_RANGES`` runs beyond
        it; clears ``ack_owed``."""
        self.ack_owed = self.ack_urgent = False
        ranges: list[tuple[int, int]] = []
        for seq in sorted(self.above):
            if ranges and ranges[-1][1] == seq:
                ranges[-1] = (ranges[-1][0], seq + 1)
            elif len(ranges) == MAX_RANGES:
                break
            else:
                ranges.append((seq, seq + 1))
        return Ack(self.cumulative, tuple(ranges))


class BroadcastReceiveStream(ReceiveStream):
    """One peer's broadcast stream to the team, as we hear it: as ``ReceiveStream``, and
    the sender's floor moves our cumulative number up (a hole below it will not be
    filled: the message came, or comes, as a repair). A message is taken once, whether
    it completes here or comes as a repair."""

    def __init__(self) -> None:
        super().__init__()
        self._completed: set[int] = set()
        self._completed_order: deque[int] = deque()

    def on_segment(self, segment: Segment) -> bytes | None:
        taken = self._take(segment)
        if taken is None:
            return None
        first, message = taken
        return message if self._first_time(first) else None

    def on_floor(self, floor16: int) -> None:
        """The sender says every seq below ``floor16`` (16 bits) is settled."""
        floor = unwrap(floor16, self.cumulative)
        if not self.cumulative < floor <= self.cumulative + RECEIVE_WINDOW:
            return
        self.cumulative = floor
        self.above = {seq for seq in self.above if seq >= floor}
        while self.cumulative in self.above:
            self.above.discard(self.cumulative)
            self.cumulative += 1
        for first, partial in list(self.partial.items()):
            if any(first + i < floor for i in range(partial.count) if i not in partial.bodies):
                del self.partial[first]  # a missing piece below the floor: never to come

    def on_repair(self, first16: int, message: bytes) -> bytes | None:
        """A message of this stream that came over the sender's stream to us instead."""
        first = unwrap(first16, self.cumulative)
        self.partial.pop(first, None)
        return message if self._first_time(first) else None

    def _first_time(self, first: int) -> bool:
        if first in self._completed:
            self.counters.duplicates += 1
            return False
        self._completed.add(first)
        self._completed_order.append(first)
        if len(self._completed_order) > COMPLETED_MEMORY:
            self._completed.discard(self._completed_order.popleft())
        return True
