"""What the agent hands its modem each step, per peer, and what it makes of what arrives.

Every message goes to a peer through that peer's reliable stream (``reliable``): cut into
segments of one modem frame, numbered, acknowledged, sent again until the peer has it. The
link shaper reports, per channel, the bytes still queued and the capacity per step; the
outbox hands a peer's channel segments while less than ``horizon_steps`` steps' worth is
queued, so a message of any size crosses a slow link over as many steps as it needs.

At most ``SEND_WINDOW`` segments are in flight to a peer, so that its acks (a cumulative
number and a few ranges) can always say what arrived. Airtime policy, per peer and step:
first the segments due again (the oldest first), then
graph messages (Start, Updates) and image segments, shared by bytes in the ratio
``GRAPH_SHARE`` : 1 - ``GRAPH_SHARE`` whenever both wait, so that neither class starves the
other; a class with nothing to send leaves its share to the other and earns no credit for
it. The strategy is asked for an image at most once per peer and step, when no image
segment to that peer is waiting. Acknowledgements ride on the first segment to a peer, or
go alone (tiny, graph priority) when nothing else does.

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
from uwmap.common.wire import PRIORITY_BULK, PRIORITY_GRAPH, Envelope
from uwmap.robot_agent import reliable as R

HORIZON_STEPS = 4.0  # how much the shaper may hold for one peer, in steps of capacity
GRAPH_SHARE = 2.0 / 3.0  # of the bytes to a peer, when graph messages and images both wait
ACK_MARGIN_STEPS = 3  # lockstep round trip: to the peer in one step, its ack back in the next
SEND_WINDOW = 96  # segments in flight to a peer (unacknowledged): what its acks can describe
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
    bytes_by_peer: dict[int, int] = field(default_factory=dict)


# (peer, how many images fit) -> image payloads to send to that peer now
ImagePicker = Callable[[int, int], list[bytes]]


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
    ) -> None:
        self.robot = robot
        self.team_key = team_key  # None: payloads go unauthenticated
        self.peers = sorted(peers)
        self.default_capacity = default_capacity_bytes_per_step
        self.horizon_steps = horizon_steps
        mac = MAC_BYTES if team_key else 0
        body = frame_bytes - R.SEGMENT_HEADER_BYTES - R.MAX_ACK_BYTES - mac
        self.send = {p: R.SendStream(body_bytes=max(body, 16)) for p in self.peers}
        self.receive = {p: R.ReceiveStream() for p in self.peers}
        self.channels: dict[int, ChannelState] = {}
        # bytes handed over since the last report, less what the steps since drained
        self._unreported: dict[int, float] = {p: 0 for p in self.peers}
        self._reported: set[int] = set()  # peers with a report since the last step
        self._class_bytes = {p: {"graph": 0.0, "bulk": 0.0} for p in self.peers}
        self.graph_share = GRAPH_SHARE  # 1.0: graph messages strictly first
        self.next_seq = 0  # per-sender number of the next envelope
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
        for peer in self.peers if peers is None else peers:
            self.send[peer].push(payload, "graph", facts)
            self.counters.graph_messages_sent += 1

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
        return self.send[peer].queued_bytes("graph")

    def capacity_bytes_per_step(self, peer: int) -> float:
        """``peer``'s channel capacity as last reported (infinite on an unlimited link)."""
        return self._state(peer).capacity_bytes_per_step

    def step(self, step: int, pick_images: ImagePicker) -> list[Envelope]:
        """The envelopes to hand the modem at ``step``, in order."""
        out: list[Envelope] = []
        for peer in self.peers:
            if peer not in self._reported:
                self._assume_a_step_drained(peer)
            out += self._peer_step(peer, step, pick_images)
        self._reported.clear()
        return out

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
        if receive.ack_owed:  # nothing carried it: the ack goes alone
            payload = R.ack_only(receive.ack())
            self.counters.acks_sent += 1
            self.counters.recovery_bytes += len(payload) + Envelope.HEADER_BYTES
            out.append(self._envelope(peer, PRIORITY_GRAPH, payload))
        return out

    def _hand(self, peer: int, segment: R.Segment, step: int, out: list[Envelope]) -> None:
        """Hand ``segment`` to ``peer``'s channel, with the ack we owe riding on it."""
        stream, receive = self.send[peer], self.receive[peer]
        ack = receive.ack() if receive.ack_owed else None
        payload = segment.encode(ack)
        allowance = self._allowance_steps(peer, len(payload))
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

    def _window_full(self, peer: int) -> bool:
        """Whether ``peer`` has as many segments in flight as its acks can describe (an
        unlimited link has no window: it loses nothing and acknowledges at once)."""
        unlimited = not math.isfinite(self._state(peer).capacity_bytes_per_step)
        return not unlimited and len(self.send[peer].outstanding) >= SEND_WINDOW

    def _next_new(self, peer: int) -> R.Segment | None:
        """The next first transmission to ``peer``, by the airtime policy."""
        queues, sent = self.send[peer].queues, self._class_bytes[peer]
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
        return queues[cls].popleft()

    def _allowance_steps(self, peer: int, size: int) -> int:
        """Steps to wait for the ack of a segment handed now: through our queue to the
        peer, about as long back, and the lockstep round trip."""
        capacity = self._state(peer).capacity_bytes_per_step
        if not math.isfinite(capacity) or capacity <= 0:
            return ACK_MARGIN_STEPS
        return 2 * math.ceil((self._queued(peer) + size) / capacity) + ACK_MARGIN_STEPS

    def _state(self, peer: int) -> ChannelState:
        return self.channels.get(peer, ChannelState(0, self.default_capacity))

    def _queued(self, peer: int) -> float:
        """Bytes at the shaper for ``peer``: as last reported, and handed over since."""
        return self._state(peer).queued_bytes + self._unreported.get(peer, 0)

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
        self._unreported[peer] = self._unreported.get(peer, 0) + size
        return envelope

    # --- what comes in ------------------------------------------------------------

    def take(self, peer: int, payload: bytes, step: int | None = None) -> bytes | None:
        """One envelope's payload from ``peer``, received at ``step``: its ack is applied,
        and the message its segment completes (if any) returned. Raises ``WireError`` on a
        malformed payload, or one without the team's MAC."""
        if self.team_key:
            body, mac = payload[:-MAC_BYTES], payload[-MAC_BYTES:]
            if len(payload) <= MAC_BYTES or not hmac.compare_digest(
                mac, self._mac(peer, self.robot, body)
            ):
                raise WireError("bad_mac", f"payload from {peer} without the team's MAC")
            payload = body
        received = R.decode(payload)
        if received.ack_cumulative16 is not None:
            self.send[peer].on_ack(received.ack_cumulative16, received.ack_ranges, step)
        if received.segment is None:
            return None
        return self.receive[peer].on_segment(received.segment)

    def confirmed_facts(self, peer: int) -> int:
        """Distinct own edges ``peer`` has confirmed it holds (in messages it acknowledged
        whole; a composed Update holds the edges it composes)."""
        return len(self.send[peer].counters.confirmed_facts)

    def unacked(self, peer: int) -> int:
        """Segments to ``peer`` not confirmed yet (queued, in flight or lost)."""
        return self.send[peer].unacked

    @property
    def tx_total(self) -> int:
        """Envelopes handed to the modem since the start (the DoneReport's count)."""
        return self.next_seq
