"""What the agent hands its modem each step, per peer, and what it makes of what arrives.

Every message goes to a peer through that peer's reliable stream (``reliable``): cut into
segments of one modem frame, numbered, acknowledged, sent again until the peer has it. The
link shaper reports, per channel, the bytes still queued and the capacity per step; the
outbox hands a peer's channel segments while less than ``horizon_steps`` steps' worth is
queued, so a message of any size crosses a slow link over as many steps as it needs.

At most ``SEND_WINDOW`` segments are in flight to a peer, so that its acks (a cumulative
number and a few ranges) can always say what arrived. Airtime policy, per peer and step:
first the segments due again (the oldest first), then graph messages (Start, Updates) and
image segments, shared by bytes in the ratio ``graph_share`` : 1 - ``graph_share``
whenever both wait (the strategy's: ``GRAPH_SHARE``, 2 : 1, unless it says otherwise), so
that neither class starves the other; a class with nothing to send leaves its share to
the other and earns no credit for it. The strategy is asked for an image at most once
per peer and step, when no image segment to that peer is waiting. Acknowledgements ride
on the first segment to a peer, or go alone (tiny, graph priority) when nothing else does,
at most one every ``ack_interval_steps`` (within ``ACK_ALONE_SHARE`` of the capacity).

On a channel the whole team hears (``broadcast``: the shared topology) a message for every
peer goes once, on the agent's broadcast stream (``reliable.BroadcastSendStream``), in
envelopes addressed to ``BROADCAST``, and every peer takes it; a message for some peers
only (and a broadcast one repaired for a peer) goes on that peer's stream. Identical
messages queued for each peer in one step (an edge, the chain a peer needs to place it)
are gathered into one for all when the step's sending starts. All of it is paced as one
line: the robot's airtime on the channel (the shaper's ``BROADCAST`` backlog entry),
with the same policy, the broadcast stream's classes sharing it 2 : 1 and the strategy
asked for one image a step for the team, for each peer in turn until one gives one.
Acks owed to a peer (of its stream to us, of its broadcast) go in one payload: to it alone
when only that peer is owed any, else in one team ack (``reliable.team_ack``) broadcast to
all, every peer taking its own part.

With a team key, every payload ends in a ``MAC_BYTES`` HMAC-SHA256 of the sender, the
receiver and the payload, truncated: a payload that does not carry it is refused
(``bad_mac``) before anything else reads it, so a forger without the key cannot inject a
segment or an ack, even on a modem that is not behind our Zenoh. A replayed one carries a
good MAC but is a segment the stream has taken already (or an old ack), and changes nothing.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, field

from uwmap.common.errors import WireError
from uwmap.common.wire import BROADCAST, PRIORITY_BULK, PRIORITY_GRAPH, Envelope
from uwmap.robot_agent import reliable as R

HORIZON_STEPS = 4.0  # how much the shaper may hold for one peer, in steps of capacity
GRAPH_SHARE = 2.0 / 3.0  # of the bytes to a peer, when graph messages and images both wait
ACK_MARGIN_STEPS = 3  # lockstep round trip: to the peer in one step, its ack back in the next
SEND_WINDOW = 96  # segments in flight to a peer (unacknowledged): what its acks can describe
# Acks alone take about this share of a slow line's capacity: one each step was a fifth
# of the bytes at 300 bit/s (14 B of 37.5 B a step). Between them, acks ride on segments;
# a duplicate (the sender gave up waiting) is answered at once.
ACK_ALONE_SHARE = 0.05
ACK_ALONE_BYTES = Envelope.HEADER_BYTES + len(R.ack_only(R.Ack(0)))
MAX_ACK_INTERVAL_STEPS = 16  # however slow the link: the sender waits as much longer
DEFAULT_FRAME_BYTES = 256
MAC_BYTES = 4  # a forgery passes with odds 2^-32 a try; the link carries a few a second
_MAC_ADDRESS = struct.Struct("<HH")


@dataclass(frozen=True)
class ChannelState:
    """A channel as the shaper last reported it."""

    queued_bytes: int
    capacity_bytes_per_step: float


@dataclass
class OutboxCounters:
    bytes_sent: int = 0  # envelopes, headers included
    envelopes_sent: int = 0
    graph_messages_sent: int = 0  # messages given to the reliable streams
    images_sent: int = 0
    segments_sent: int = 0  # first transmissions
    resent_msgs: int = 0  # segments sent again
    acks_sent: int = 0  # acks alone
    recovery_bytes: int = 0  # what recovery costs: resent segments, ack blocks, acks alone
    bytes_by_peer: dict[int, int] = field(default_factory=dict)  # BROADCAST: to all at once
    broadcast_messages: int = 0  # messages that went once for every peer
    repaired_msgs: int = 0  # broadcast messages a peer got over its own stream instead


# (peer, how many images fit) -> image payloads to send to that peer now
ImagePicker = Callable[[int, int], list[bytes]]


def _ack_interval_steps(capacity_bytes_per_step: float) -> int:
    """Steps between two acks alone on a line of this capacity: the whole steps that
    ``ACK_ALONE_SHARE`` of it takes to carry one (1 on a link where that is under two
    steps: 1200 bit/s and faster, and an unlimited one)."""
    if not math.isfinite(capacity_bytes_per_step) or capacity_bytes_per_step <= 0:
        return 1
    steps = int(ACK_ALONE_BYTES / (ACK_ALONE_SHARE * capacity_bytes_per_step))
    return max(1, min(MAX_ACK_INTERVAL_STEPS, steps))


class Outbox:
    """Per-peer reliable streams and the airtime they get (pure: no I/O)."""

    def __init__(
        self,
        robot: int,
        peers: Iterable[int],
        *,
        default_capacity_bytes_per_step: float,
        horizon_steps: float = HORIZON_STEPS,
        frame_bytes: int = DEFAULT_FRAME_BYTES,
        team_key: bytes | None = None,
        broadcast: bool = False,
        graph_share: float = GRAPH_SHARE,
    ) -> None:
        if not 0.0 < graph_share < 1.0:
            raise ValueError(f"the graph's share of the bytes is within (0, 1), got {graph_share}")
        self.robot = robot
        self.broadcast = broadcast  # the whole team hears each transmission
        self.team_key = team_key  # None: payloads go unauthenticated
        self.peers = sorted(peers)
        self.team = sorted({robot, *self.peers})  # a team ack's bitmaps index it
        self.default_capacity = default_capacity_bytes_per_step
        self.horizon_steps = horizon_steps
        mac = MAC_BYTES if team_key else 0
        body = frame_bytes - R.SEGMENT_HEADER_BYTES - R.MAX_ACK_BYTES - mac
        self.send = {p: R.SendStream(body_bytes=max(body, 16)) for p in self.peers}
        self.receive = {p: R.ReceiveStream() for p in self.peers}
        # the peers' broadcast streams (heard on a shared channel), and our own
        self.receive_broadcast = {p: R.BroadcastReceiveStream() for p in self.peers}
        # a broadcast segment carries no ack, at most the floor; it is half a modem frame,
        # so that what a TDMA slot of one frame has left after the graph messages and
        # acks of the step still carries an image's segment (whole-frame segments waited
        # for an empty slot, which a team's graph traffic seldom leaves)
        broadcast_body = frame_bytes // 2 - R.SEGMENT_HEADER_BYTES - R.FLOOR_BYTES - mac
        self.send_broadcast = (
            R.BroadcastSendStream(max(broadcast_body, 16), self.peers) if broadcast else None
        )
        stream = self.send_broadcast or next(iter(self.send.values()), None)
        # the longest message a stream can carry (its segments' index is one byte)
        self.max_message_bytes = R.MAX_FRAGMENTS * stream.body_bytes if stream else 0
        self._gathered: dict[bytes, tuple[set[int], tuple[Hashable, ...]]] = {}
        self._image_turn = 0  # the peer the strategy is asked for first (broadcast)
        self.channels: dict[int, ChannelState] = {}
        lines = [BROADCAST] if broadcast else self.peers
        # bytes handed over since the last report, less what the steps since drained
        self._unreported: dict[int, float] = {line: 0 for line in lines}
        self._reported: set[int] = set()  # lines with a report since the last step
        self._class_bytes = {p: {"graph": 0.0, "bulk": 0.0} for p in [*self.peers, BROADCAST]}
        # graph messages' share while they and images both wait (the strategy's)
        self.base_graph_share = graph_share
        self.graph_share = graph_share  # 1.0: graph messages strictly first (the drain)
        self.next_seq = 0  # per-sender number of the next envelope
        self._ack_alone_step: dict[int, int] = {}  # per line: when an ack last went alone
        self.counters = OutboxCounters()

    # --- what goes out ------------------------------------------------------------

    def queue_graph(
        self,
        payload: bytes,
        peers: Iterable[int] | None = None,
        *,
        facts: tuple[Hashable, ...] = (),
    ) -> None:
        """Queue a graph message for ``peers`` (default: every peer); ``facts``: the own
        edges it carries, by key (for what each peer has confirmed)."""
        if self.send_broadcast is not None:
            self._gather(payload, self.peers if peers is None else peers, facts)
            return
        for peer in self.peers if peers is None else peers:
            self.send[peer].push(payload, "graph", facts)
            self.counters.graph_messages_sent += 1

    def _gather(self, payload: bytes, peers: Iterable[int], facts: tuple[Hashable, ...]) -> None:
        """Broadcast: hold a graph message until the step's sending, with every peer it is
        queued for meanwhile (the same message to each peer in turn becomes one)."""
        held, known = self._gathered.setdefault(payload, (set(), tuple(facts)))
        held.update(p for p in peers if p in self.send)
        if facts != known:  # another message by these bytes: the facts of both
            self._gathered[payload] = (held, tuple(dict.fromkeys((*known, *facts))))

    def _flush_gathered(self) -> None:
        """The gathered graph messages onto the broadcast stream (for every peer) or the
        peers' own streams, in the order they were first queued."""
        assert self.send_broadcast is not None
        for payload, (peers, facts) in self._gathered.items():
            if len(peers) == len(self.peers):
                self.send_broadcast.push(payload, "graph", facts)
                self.counters.broadcast_messages += 1
                self.counters.graph_messages_sent += 1
                continue
            for peer in sorted(peers):
                self.send[peer].push(payload, "graph", facts)
                self.counters.graph_messages_sent += 1
        self._gathered.clear()

    def set_channels(self, channels: dict[int, ChannelState]) -> None:
        """The shaper's latest backlog report (peers it does not list keep their last).
        A report counts everything handed over before it, so the tally since resets."""
        self.channels.update(channels)
        for peer in channels:
            self._unreported[peer] = 0
            self._reported.add(peer)

    def budget(self, peer: int) -> float:
        """Bytes that may be handed to ``peer``'s channel now: the horizon's capacity, less
        what the shaper last reported queued and what was handed over since."""
        return self.horizon_steps * self._state(peer).capacity_bytes_per_step - self._queued(peer)

    def pending_graph_bytes(self, peer: int) -> int:
        """Graph bytes waiting for airtime that ``peer`` is to get (broadcast: those to
        every peer as well, and those gathered for it this step; not those gathered for
        others, so that each peer in turn sees the same and is told the same)."""
        own = self.send[peer].queued_bytes("graph")
        if self.send_broadcast is None:
            return own
        gathered = sum(
            len(m) + R.SEGMENT_HEADER_BYTES
            for m, (peers, _) in self._gathered.items()
            if peer in peers
        )
        return own + self.send_broadcast.queued_bytes("graph") + gathered

    def capacity_bytes_per_step(self, peer: int) -> float:
        """``peer``'s channel capacity as last reported (infinite on an unlimited link)."""
        return self._state(peer).capacity_bytes_per_step

    def step(self, step: int, pick_images: ImagePicker) -> list[Envelope]:
        """The envelopes to hand the modem at ``step``, in order."""
        if self.send_broadcast is not None:
            return self._broadcast_step(step, pick_images)
        out: list[Envelope] = []
        for peer in self.peers:
            if peer not in self._reported:
                self._assume_a_step_drained(peer)
            out += self._peer_step(peer, step, pick_images)
        self._reported.clear()
        return out

    def _broadcast_step(self, step: int, pick_images: ImagePicker) -> list[Envelope]:
        """Broadcast: one line for everything, by the same policy (module docstring)."""
        stream = self.send_broadcast
        assert stream is not None
        if BROADCAST not in self._reported:
            self._assume_a_step_drained(BROADCAST)
        self._reported.clear()
        self._flush_gathered()
        stream.mark_due(step)
        for peer in self.peers:
            self.send[peer].mark_due(step)
        out: list[Envelope] = []
        asked = False
        while self.budget(BROADCAST) > 0:
            segment, peer = self._next_due_broadcast()
            if segment is None:
                segment, peer = self._next_new_unicast()
            if segment is None and not self._window_full(BROADCAST):
                if not asked and not stream.queues["bulk"]:
                    asked = True
                    self._ask_for_image(pick_images)
                    self._flush_gathered()  # what the peers need to place the image
                segment, peer = self._next_new(BROADCAST), BROADCAST
            if segment is None:
                break
            self._hand(peer, segment, step, out)
        if not out and self._queued(BROADCAST) <= 0 and self.budget(BROADCAST) > 0:
            # an idle line: as ``_peer_step``, the oldest overdue segment goes again now
            min_age = self._allowance_steps(BROADCAST, 0) + 1
            while (probe := stream.probe(step, min_age)) is not None:
                if not stream.out_of_tries(probe):
                    self._hand(BROADCAST, probe, step, out)
                    break
                self._repair(probe)
            if not out:  # or a per-peer stream's oldest overdue segment, one at the most
                for peer, probing in self.send.items():
                    probe = probing.probe(step, min_age)
                    if probe is not None:
                        self._hand(peer, probe, step, out)
                        break
        owed: dict[int, tuple[R.Ack | None, R.Ack | None]] = {}
        owing = [
            p for p in self.peers if self.receive[p].ack_owed or self.receive_broadcast[p].ack_owed
        ]
        # an urgent ack is an owed one (a duplicate sets both)
        urgent = any(
            self.receive[p].ack_urgent or self.receive_broadcast[p].ack_urgent for p in owing
        )
        # else they wait for a segment to ride on, or the next ack alone
        if owing and self._ack_alone_due(BROADCAST, step, urgent):
            for peer in owing:
                receive, heard = self.receive[peer], self.receive_broadcast[peer]
                owed[peer] = (
                    receive.ack() if receive.ack_owed else None,
                    heard.ack() if heard.ack_owed else None,
                )
        if owed:
            # every robot hears the channel: the acks owed to several peers go in one
            # envelope (one header, not one each); owed to one, it goes to that one alone
            # (no bitmaps)
            if len(owed) == 1:
                ((dst, (ack, heard_ack)),) = owed.items()
                payload = R.acks_alone(ack, heard_ack)
            else:
                dst, payload = BROADCAST, R.team_ack(self.team, owed)
            self.counters.acks_sent += 1
            self.counters.recovery_bytes += len(payload) + Envelope.HEADER_BYTES
            out.append(self._envelope(dst, PRIORITY_GRAPH, payload))
        return out

    def _next_due_broadcast(self) -> tuple[R.Segment | None, int]:
        """The next segment due again: of the broadcast (a peer still without it after
        ``BROADCAST_TRIES`` is given its message over its own stream instead), then of
        the peers' streams."""
        stream = self.send_broadcast
        assert stream is not None
        while (segment := stream.next_due()) is not None:
            if not stream.out_of_tries(segment):
                return segment, BROADCAST
            self._repair(segment)
        for peer in self.peers:
            segment = self.send[peer].next_due()
            if segment is not None:
                return segment, peer
        return None, BROADCAST

    def _repair(self, segment: R.Segment) -> None:
        """The peers still without ``segment`` after its broadcast tries get its message
        over their own streams."""
        assert self.send_broadcast is not None
        tracker, peers = self.send_broadcast.give_up(segment)
        for peer in peers:
            repaired = R.repair(tracker.first, tracker.message)
            self.send[peer].push(repaired, tracker.cls, tracker.facts)
            self.counters.repaired_msgs += 1

    def _next_new_unicast(self) -> tuple[R.Segment | None, int]:
        """The next first transmission on a peer's own stream (a message for some peers
        only, a repair): they go ahead of the broadcast's new ones, being few."""
        for peer in self.peers:
            stream = self.send[peer]
            waiting = stream.queues["graph"] or stream.queues["bulk"]
            if waiting and len(stream.outstanding) < SEND_WINDOW:
                return self._next_new(peer), peer
        return None, BROADCAST

    def _ask_for_image(self, pick_images: ImagePicker) -> None:
        """One image for the whole team: the strategy is asked for each peer in turn,
        from the one after the last that got one, until it gives one."""
        stream = self.send_broadcast
        assert stream is not None
        n = len(self.peers)
        for i in range(n):
            peer = self.peers[(self._image_turn + i) % n]
            payloads = pick_images(peer, 1)
            if payloads:
                self._image_turn = (self._image_turn + i + 1) % n
                for payload in payloads:
                    stream.push(payload, "bulk")
                    self.counters.images_sent += 1
                    self.counters.broadcast_messages += 1
                return

    def _assume_a_step_drained(self, peer: int) -> None:
        """No word from the shaper since the last step (its report is late, as in realtime,
        where it comes after the step it belongs to, or lost): the channel carried up to a
        step's capacity of all we reckon queued, the last report's bytes as well as those
        handed over since. (Draining only the latter kept a report of a queue beyond the
        horizon standing for good: the budget stayed below zero, and nothing, not even a
        resend, went to that peer again.) The tally since the report becomes what the
        reckoning adds to the report, negative once the report's bytes drain."""
        capacity = self._state(peer).capacity_bytes_per_step
        reported = self._state(peer).queued_bytes
        self._unreported[peer] = max(0.0, self._queued(peer) - capacity) - reported

    def _peer_step(self, peer: int, step: int, pick_images: ImagePicker) -> list[Envelope]:
        stream, receive = self.send[peer], self.receive[peer]
        stream.mark_due(step)
        out: list[Envelope] = []
        asked = False
        while self.budget(peer) > 0:
            segment = stream.next_due()
            if segment is None and self._window_full(peer):
                break
            if segment is None:
                if not asked and not stream.queues["bulk"]:
                    asked = True
                    for payload in pick_images(peer, 1):
                        stream.push(payload, "bulk")
                        self.counters.images_sent += 1
                segment = self._next_new(peer)
            if segment is None:
                break
            self._hand(peer, segment, step, out)
        if not out and self._queued(peer) <= 0 and self.budget(peer) > 0:
            # an idle link: a segment whose ack is overdue by the queue's reckoning (the
            # queue is empty) goes again now rather than at its possibly long allowance
            probe = stream.probe(step, self._allowance_steps(peer, 0) + 1)
            if probe is not None:
                self._hand(peer, probe, step, out)
        if receive.ack_owed and self._ack_alone_due(peer, step, receive.ack_urgent):
            # nothing carried it: the ack goes alone
            payload = R.ack_only(receive.ack())
            self.counters.acks_sent += 1
            self.counters.recovery_bytes += len(payload) + Envelope.HEADER_BYTES
            out.append(self._envelope(peer, PRIORITY_GRAPH, payload))
        return out

    def _hand(self, peer: int, segment: R.Segment, step: int, out: list[Envelope]) -> None:
        """Hand ``segment`` to ``peer``'s channel, with the ack we owe riding on it (to
        ``BROADCAST``: the segment of the broadcast stream, with its floor if owed)."""
        if peer == BROADCAST:
            stream: R.SendStream | None = self.send_broadcast
            assert self.send_broadcast is not None
            ack = None
            payload = segment.encode_broadcast(self.send_broadcast.floor_owed(segment.seq))
        else:
            stream, receive = self.send[peer], self.receive[peer]
            ack = receive.ack() if receive.ack_owed else None
            payload = segment.encode(ack)
        assert stream is not None
        allowance = self._allowance_steps(peer, len(payload), segment.cls)
        if stream.handed(segment, step, allowance):
            self.counters.resent_msgs += 1
            self.counters.recovery_bytes += len(payload) + Envelope.HEADER_BYTES
        else:
            self.counters.segments_sent += 1
        if ack is not None:
            self.counters.recovery_bytes += len(ack.encode())
        self._class_bytes[peer][segment.cls] += len(payload)
        priority = PRIORITY_GRAPH if segment.cls == "graph" else PRIORITY_BULK
        out.append(self._envelope(peer, priority, payload))

    def ack_interval_steps(self, line: int) -> int:
        """Steps between two acks alone on ``line`` (a peer, or ``BROADCAST``)."""
        return _ack_interval_steps(self._state(line).capacity_bytes_per_step)

    def _ack_alone_due(self, line: int, step: int, urgent: bool) -> bool:
        """Whether an ack owed on ``line`` goes alone at ``step`` (and if so, note it)."""
        last = self._ack_alone_step.get(line)
        if urgent or last is None or step - last >= self.ack_interval_steps(line):
            self._ack_alone_step[line] = step
            return True
        return False

    def _window_full(self, peer: int) -> bool:
        """Whether ``peer`` has as many segments in flight as its acks can describe (an
        unlimited link has no window: it loses nothing and acknowledges at once)."""
        unlimited = not math.isfinite(self._state(peer).capacity_bytes_per_step)
        return not unlimited and len(self._stream(peer).outstanding) >= SEND_WINDOW

    def _stream(self, peer: int) -> R.SendStream:
        """``peer``'s stream, or the broadcast one (``BROADCAST``)."""
        if peer == BROADCAST and self.send_broadcast is not None:
            return self.send_broadcast
        return self.send[peer]

    def _next_new(self, peer: int) -> R.Segment | None:
        """The next first transmission to ``peer``, by the airtime policy."""
        stream = self._stream(peer)
        queues, sent = stream.queues, self._class_bytes[peer]
        share = self.graph_share
        if queues["graph"] and queues["bulk"]:
            behind = sent["graph"] * (1 - share) <= sent["bulk"] * share
            cls = "graph" if behind else "bulk"
        elif queues["graph"] or queues["bulk"]:
            cls = "graph" if queues["graph"] else "bulk"
            other = "bulk" if cls == "graph" else "graph"
            # the idle class earns no credit: it restarts level with the busy one
            other_share = share if other == "graph" else 1 - share
            if other_share < 1.0:
                level = sent[cls] * other_share / (1 - other_share)
                sent[other] = max(sent[other], level)
        else:
            return None
        return stream.next_new(cls)  # a broadcast passes over what every peer got as repairs

    def _allowance_steps(self, peer: int, size: int, cls: R.SegmentClass = "graph") -> int:
        """Steps to wait for the ack of a segment of ``cls`` handed now: through our queue
        to the peer, about as long back, and the lockstep round trip. An image's segment
        drains at the images' share only: the modem sends every graph message first,
        those handed after it too."""
        capacity = self._state(peer).capacity_bytes_per_step
        if not math.isfinite(capacity) or capacity <= 0:
            return ACK_MARGIN_STEPS
        # the peer's ack may wait for its next ack alone (the same capacity paces it)
        held = _ack_interval_steps(capacity) - 1
        if cls == "bulk":
            capacity *= 1 - self.base_graph_share
        return 2 * math.ceil((self._queued(peer) + size) / capacity) + ACK_MARGIN_STEPS + held

    def _line(self, peer: int) -> int:
        """Whose report paces ``peer``: its own, or on a broadcast channel the robot's
        whole airtime (every stream goes over that one line)."""
        return BROADCAST if self.send_broadcast is not None else peer

    def _state(self, peer: int) -> ChannelState:
        line = self._line(peer)
        return self.channels.get(line, ChannelState(0, self.default_capacity))

    def _queued(self, peer: int) -> float:
        """Bytes at the shaper for ``peer``: as last reported, and handed over since."""
        return self._state(peer).queued_bytes + self._unreported.get(self._line(peer), 0)

    def _mac(self, src: int, dst: int, payload: bytes) -> bytes:
        assert self.team_key is not None
        message = _MAC_ADDRESS.pack(src, dst) + payload
        return hmac.new(self.team_key, message, hashlib.sha256).digest()[:MAC_BYTES]

    def _envelope(self, peer: int, priority: int, payload: bytes) -> Envelope:
        if self.team_key:
            payload += self._mac(self.robot, peer, payload)
        envelope = Envelope(self.robot, peer, self.next_seq, priority, payload)
        self.next_seq += 1
        size = Envelope.HEADER_BYTES + len(payload)
        self.counters.bytes_sent += size
        self.counters.envelopes_sent += 1
        self.counters.bytes_by_peer[peer] = self.counters.bytes_by_peer.get(peer, 0) + size
        line = self._line(peer)
        self._unreported[line] = self._unreported.get(line, 0) + size
        return envelope

    # --- what comes in ------------------------------------------------------------

    def take(
        self, peer: int, payload: bytes, step: int | None = None, *, broadcast: bool = False
    ) -> bytes | None:
        """One envelope's payload from ``peer``, received at ``step`` (``broadcast``: the
        envelope was addressed to every robot): its ack is applied, and the message its
        segment completes (if any) returned. Raises ``WireError`` on a malformed payload,
        or one without the team's MAC."""
        if self.team_key:
            body, mac = payload[:-MAC_BYTES], payload[-MAC_BYTES:]
            dst = BROADCAST if broadcast else self.robot
            if len(payload) <= MAC_BYTES or not hmac.compare_digest(
                mac, self._mac(peer, dst, body)
            ):
                raise WireError("bad_mac", f"payload from {peer} without the team's MAC")
            payload = body
        received = R.decode(payload)
        if received.broadcast != broadcast:
            raise WireError("wrong_destination", "a stream's segment in the other's envelope")
        if received.ack_cumulative16 is not None:
            self.send[peer].on_ack(received.ack_cumulative16, received.ack_ranges, step)
        if received.broadcast_ack is not None:
            if self.send_broadcast is None:
                raise WireError("no_broadcast", f"an ack of a broadcast from {peer}")
            self.send_broadcast.on_peer_ack(peer, *received.broadcast_ack, step)
        if received.team_acks:
            self._take_team_ack(peer, received.team_acks, step)
        if received.segment is None:
            return None
        if broadcast:
            heard = self.receive_broadcast[peer]
            message = heard.on_segment(received.segment)
            if received.floor16 is not None:
                heard.on_floor(received.floor16)
            return message
        message = self.receive[peer].on_segment(received.segment)
        if message is None or self.send_broadcast is None:
            return message  # repairs come only on a broadcast channel
        repaired = R.parse_repair(message)
        if repaired is not None:
            return self.receive_broadcast[peer].on_repair(*repaired)
        return message

    def _take_team_ack(
        self, peer: int, entries: tuple[R.TeamAckEntry, ...], step: int | None
    ) -> None:
        """``peer``'s team ack: the entry for us, if any, applied as its acks alone would be.
        Every entry must name one of the team other than ``peer``."""
        ours = None
        for index, own, heard in entries:
            if index >= len(self.team) or self.team[index] == peer:
                raise WireError("bad_ack", f"a team ack from {peer} for robot index {index}")
            if self.team[index] == self.robot:
                ours = (own, heard)
        if ours is None:
            return
        own, heard = ours
        if heard is not None and self.send_broadcast is None:
            raise WireError("no_broadcast", f"an ack of a broadcast from {peer}")
        if own is not None:
            self.send[peer].on_ack(*own, step)
        if heard is not None:
            assert self.send_broadcast is not None
            self.send_broadcast.on_peer_ack(peer, *heard, step)

    def confirmed_facts(self, peer: int) -> int:
        """Distinct own edges ``peer`` has confirmed it holds (in messages it acknowledged
        whole, on its stream or the broadcast; a composed Update holds the edges it
        composes)."""
        facts = self.send[peer].counters.confirmed_facts
        if self.send_broadcast is not None:
            facts = facts | self.send_broadcast.bcounters.confirmed_facts[peer]
        return len(facts)

    def unacked(self, peer: int) -> int:
        """Segments to ``peer`` not confirmed yet (queued, in flight or lost)."""
        own = self.send[peer].unacked
        if self.send_broadcast is None:
            return own
        return own + self.send_broadcast.unacked_by(peer)

    @property
    def tx_total(self) -> int:
        """Envelopes handed to the modem since the start (the DoneReport's count)."""
        return self.next_seq
