"""What the agent hands its modem each step, per peer: graph messages first, then images,
never more than the channel can carry soon.

The link shaper reports, per channel, the bytes still queued and the capacity per step.
The outbox keeps everything it has not handed over yet (so nothing is lost when the link
is busy) and hands a peer's channel at most ``horizon_steps`` steps' worth of bytes,
counting what is already queued. Graph messages (Start, Updates) go first, in the order
they were made; an image is only asked for when the rest of the budget can carry one.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from uwmap.common.wire import PRIORITY_BULK, PRIORITY_GRAPH, Envelope

HORIZON_STEPS = 4.0  # "soon": an image of ~1.2 kB takes two steps at 4800 bit/s
IMAGE_BYTES_GUESS = 1300.0  # before the first image is encoded


@dataclass(frozen=True)
class ChannelState:
    """A channel as the shaper last reported it."""

    queued_bytes: int
    capacity_bytes_per_step: float


@dataclass
class OutboxCounters:
    bytes_sent: int = 0
    envelopes_sent: int = 0
    graph_messages_sent: int = 0
    images_sent: int = 0
    bytes_by_peer: dict[int, int] = field(default_factory=dict)


# (peer, how many images fit) -> image payloads to send to that peer now
ImagePicker = Callable[[int, int], list[bytes]]


class Outbox:
    """Per-peer queues of messages not yet handed to the modem (pure: no I/O)."""

    def __init__(
        self,
        robot: int,
        peers: Iterable[int],
        *,
        default_capacity_bytes_per_step: float,
        horizon_steps: float = HORIZON_STEPS,
    ) -> None:
        self.robot = robot
        self.peers = sorted(peers)
        self.default_capacity = default_capacity_bytes_per_step
        self.horizon_steps = horizon_steps
        self.graph_queues: dict[int, deque[bytes]] = {p: deque() for p in self.peers}
        self.channels: dict[int, ChannelState] = {}
        self._unreported: dict[int, float] = {p: 0 for p in self.peers}  # bytes since report
        self._reported: set[int] = set()  # peers with a report since the last step
        self.next_seq = 0  # per-sender sequence number of the next envelope
        self.image_bytes_mean = IMAGE_BYTES_GUESS
        self.counters = OutboxCounters()

    def queue_graph(self, payload: bytes, peers: Iterable[int] | None = None) -> None:
        """Queue a graph message for ``peers`` (default: every peer)."""
        for peer in self.peers if peers is None else peers:
            self.graph_queues[peer].append(payload)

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
        state = self.channels.get(peer, ChannelState(0, self.default_capacity))
        queued = state.queued_bytes + self._unreported.get(peer, 0)
        return self.horizon_steps * state.capacity_bytes_per_step - queued

    def pending_graph_bytes(self, peer: int) -> int:
        return sum(len(p) + Envelope.HEADER_BYTES for p in self.graph_queues[peer])

    def step(self, pick_images: ImagePicker) -> list[Envelope]:
        """The envelopes to hand the modem this step, in order."""
        out: list[Envelope] = []
        for peer in self.peers:
            if peer not in self._reported:  # no word from the shaper: assume a step drained
                capacity = self.channels.get(peer, ChannelState(0, self.default_capacity))
                drained = self._unreported[peer] - capacity.capacity_bytes_per_step
                self._unreported[peer] = max(0.0, drained)
            budget = self.budget(peer)
            queue = self.graph_queues[peer]
            while queue and len(queue[0]) + Envelope.HEADER_BYTES <= budget:
                payload = queue.popleft()
                budget -= len(payload) + Envelope.HEADER_BYTES
                out.append(self._envelope(peer, PRIORITY_GRAPH, payload))
                self.counters.graph_messages_sent += 1
            if queue:
                continue  # images never overtake graph messages
            image_cost = self.image_bytes_mean + Envelope.HEADER_BYTES
            fits = budget / image_cost if math.isfinite(budget) else 1000.0
            if fits < 1.0:
                continue
            for payload in pick_images(peer, int(min(fits, 1000.0))):
                out.append(self._envelope(peer, PRIORITY_BULK, payload))
                self.counters.images_sent += 1
                # running mean of the image size, so the next budget check is realistic
                self.image_bytes_mean += 0.1 * (len(payload) - self.image_bytes_mean)
        self._reported.clear()
        return out

    def _envelope(self, peer: int, priority: int, payload: bytes) -> Envelope:
        envelope = Envelope(self.robot, peer, self.next_seq, priority, payload)
        self.next_seq += 1
        size = Envelope.HEADER_BYTES + len(payload)
        self.counters.bytes_sent += size
        self.counters.envelopes_sent += 1
        self.counters.bytes_by_peer[peer] = self.counters.bytes_by_peer.get(peer, 0) + size
        self._unreported[peer] = self._unreported.get(peer, 0) + size
        return envelope

    @property
    def tx_total(self) -> int:
        """Envelopes handed to the modem since the start (the DoneReport's count)."""
        return self.next_seq
