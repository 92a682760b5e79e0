"""Messages in transit and one sender's modem queue: two priority classes, a byte limit,
tail drop or drop-oldest.

Sizes are payload bytes: the envelope's addressing stands for the modem's own frame
header, which the channel charges separately as the per-frame overhead.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

from uwmap.common.wire import PRIORITY_BULK, PRIORITY_GRAPH
from uwmap.link_shaper.topology import Hop

DropPolicy = Literal["tail", "oldest"]
PRIORITIES = (PRIORITY_GRAPH, PRIORITY_BULK)  # served in this order


def fragment_sizes(size: int, frame_bytes: int) -> list[int]:
    """Payload bytes of each modem frame; an empty message still takes one frame."""
    if frame_bytes <= 0:
        raise ValueError(f"frame_bytes must be positive, got {frame_bytes}")
    full, rest = divmod(size, frame_bytes)
    sizes = [frame_bytes] * full + ([rest] if rest else [])
    return sizes or [0]


@dataclass(eq=False, slots=True)
class Message:
    """One envelope on its way: the bytes to deliver, where to, and its progress on the
    current hop (fragments sent so far, the receivers that missed one)."""

    envelope: bytes
    src: int
    dst: int
    priority: int
    size: int
    hops: tuple[Hop, ...]
    hop_index: int = 0
    fragments: list[int] = field(default_factory=list)
    next_fragment: int = 0
    on_air: bool = False  # one of its fragments is being transmitted
    lost_to: set[int] = field(default_factory=set)  # a broadcast: receivers that missed it

    @property
    def hop(self) -> Hop:
        return self.hops[self.hop_index]

    @property
    def started(self) -> bool:
        return self.next_fragment > 0 or self.on_air

    def start_hop(self, index: int, frame_bytes: int) -> None:
        """Prepare the message for hop ``index``: all fragments still to send."""
        self.hop_index = index
        self.fragments = fragment_sizes(self.size, frame_bytes)
        self.next_fragment = 0
        self.on_air = False
        self.lost_to = set()


class SenderQueue:
    """What one robot's modem holds for one channel, by priority class."""

    def __init__(self, *, limit_bytes: int | None, policy: DropPolicy = "tail") -> None:
        if policy not in ("tail", "oldest"):
            raise ValueError(f"unknown drop policy {policy!r}")
        self.limit_bytes = limit_bytes
        self.policy = policy
        self.classes: dict[int, deque[Message]] = {p: deque() for p in PRIORITIES}
        self.bytes = 0

    def __len__(self) -> int:
        return sum(len(queue) for queue in self.classes.values())

    def admit(self, message: Message) -> tuple[bool, list[Message]]:
        """Queue ``message`` if it fits. Returns (accepted, evicted): drop-oldest may evict
        older messages not yet on the air, images before graph updates, and an image
        never evicts a graph update. A message that does not fit is not queued."""
        evicted: list[Message] = []
        if self.limit_bytes is not None and self.bytes + message.size > self.limit_bytes:
            if self.policy == "oldest":
                evicted = self._evict_for(message)
            if self.bytes + message.size > self.limit_bytes:
                return False, evicted
        self.classes[message.priority].append(message)
        self.bytes += message.size
        return True, evicted

    def _evict_for(self, message: Message) -> list[Message]:
        assert self.limit_bytes is not None
        victims_from = (
            [PRIORITY_BULK] if message.priority == PRIORITY_BULK else list(reversed(PRIORITIES))
        )
        # Only evict when it makes room; otherwise the arrival is dropped and nothing else.
        candidates = [m for p in victims_from for m in self.classes[p] if not m.started]
        if self.bytes - sum(m.size for m in candidates) + message.size > self.limit_bytes:
            return []
        evicted = []
        for victim in candidates:
            if self.bytes + message.size <= self.limit_bytes:
                break
            self.classes[victim.priority].remove(victim)
            self.bytes -= victim.size
            evicted.append(victim)
        return evicted

    def messages(self) -> Iterator[Message]:
        for queue in self.classes.values():
            yield from queue

    def bytes_by_dst(self) -> dict[int, int]:
        """Bytes queued per final destination (a hub's queue holds relayed messages)."""
        found: dict[int, int] = {}
        for message in self.messages():
            found[message.dst] = found.get(message.dst, 0) + message.size
        return found

    def head(self, priority: int) -> Message | None:
        queue = self.classes[priority]
        return queue[0] if queue else None

    def pop_head(self, message: Message) -> None:
        """Remove ``message``, which has finished its hop (it is its class's head)."""
        queue = self.classes[message.priority]
        if queue and queue[0] is message:
            queue.popleft()
        else:
            queue.remove(message)
        self.bytes -= message.size
