"""The link shaper's core: refuse what is malformed, route the rest over the channels,
advance every channel to each tick's mission time and say what was delivered.

Pure: no Zenoh, no files. The process hands it raw envelopes and ticks and publishes
what ``advance`` returns. A message relayed by the hub is handed to its second channel
at the tick its first hop ends, so it starts its second hop in the next step (the hub's
modem stores and forwards).

Backlog reports are per peer, as the agents pace each peer's stream: a robot's queue on a
channel is split by destination, and the airtime it can count on there (its share) by the
peers it reaches over that channel, so that a channel several peers go through (the
shared one, a spoke's channel to the hub) is counted once, not once per peer. A spoke's
messages that the hub's modem holds for their second hop still count as the spoke's, so
that its pacing and its resend allowances see the whole route.

On the shared channel an envelope addressed to ``BROADCAST`` is one transmission that each
other robot receives (``channel``); it is offered, and delivered or lost, once. Each
robot's report there adds a ``BROADCAST`` entry: all it has queued on the channel and its
whole share of the airtime, which paces an agent that sends for all peers at once. A
broadcast on a topology whose channels do not reach every robot is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uwmap.common.errors import WireError
from uwmap.common.wire import BROADCAST, BacklogReport, ChannelBacklog, Envelope
from uwmap.link_shaper.accounting import (
    KIND_PAIR,
    KIND_SHARED,
    KIND_UNROUTED,
    REASON_CODE,
    ChannelStats,
    Counters,
)
from uwmap.link_shaper.channel import Channel
from uwmap.link_shaper.queues import Message
from uwmap.link_shaper.stats_wire import RefusalCount, StatsReport
from uwmap.link_shaper.topology import ChannelKey, Hop, Topology


@dataclass
class StepOutput:
    """What to publish at one tick: deliveries as (dst, envelope bytes), then a backlog
    report per robot, then the stats."""

    deliveries: list[tuple[int, bytes]] = field(default_factory=list)
    backlogs: list[BacklogReport] = field(default_factory=list)
    stats: StatsReport | None = None


class LinkShaper:
    """All channels of a mission and the end-to-end ledger."""

    def __init__(
        self,
        *,
        topology: Topology,
        channels: dict[ChannelKey, Channel],
        frame_bytes: int,
        rate_bps: float,
        step_s: float,
        unlimited: bool = False,
        positions: dict[int, tuple[float, float]] | None = None,
    ) -> None:
        if set(channels) != set(topology.channels):
            raise ValueError("channels must be exactly the topology's channels")
        self.topology = topology
        self.channels = channels
        self.frame_bytes = frame_bytes
        self.step_s = step_s
        self.step_capacity_bytes = rate_bps * step_s / 8.0
        self.unlimited = unlimited
        # Latest known positions in scene px (from truth topics), read by the channels'
        # propagation delay; the same dict object the factory gave the channels.
        self.positions = positions if positions is not None else {}
        self.totals = Counters()  # end to end, whole run: what robots offered, what became of it
        self._unrouted = Counters()  # refusals of this step that reached no channel
        self._reasons: dict[str, list[int]] = {}  # reason -> [msgs, bytes] this step
        self._now_s: float | None = None

    @property
    def now_s(self) -> float | None:
        """Mission time of the last tick, None before the first."""
        return self._now_s

    def set_position(self, robot: int, x_px: float, y_px: float) -> None:
        """Where ``robot`` is now (scene px), for the propagation delay."""
        if robot in self.topology.robots:
            self.positions[robot] = (x_px, y_px)

    # --- intake ------------------------------------------------------------------

    def offer(self, robot: int | None, raw: bytes) -> str:
        """Take one envelope that ``robot`` (from the key it came on; None if the key
        names no robot) handed its modem. Returns queued, dropped, or the refusal reason."""
        try:
            envelope = Envelope.decode(raw)
        except WireError as exc:
            return self._refuse(exc.reason if exc.reason in REASON_CODE else "other", len(raw))
        size = len(envelope.payload)
        robots = self.topology.robots
        if robot not in robots:
            return self._refuse("unknown_src", size)
        if envelope.src != robot:
            return self._refuse("src_mismatch", size)
        if envelope.dst == BROADCAST:
            if not self.topology.broadcasts:
                return self._refuse("no_broadcast", size)
            hops: tuple[Hop, ...] = (self.topology.broadcast_hop(envelope.src),)
        elif envelope.dst not in robots:
            return self._refuse("unknown_dst", size)
        else:
            hops = self.topology.route(envelope.src, envelope.dst)
        message = Message(raw, envelope.src, envelope.dst, envelope.priority, size, hops)
        self.totals.add("offered", size)
        return self._enqueue(message, 0)

    def _refuse(self, reason: str, size: int) -> str:
        self.totals.add("offered", size)
        self.totals.add("refused", size)
        self._unrouted.add("offered", size)
        self._unrouted.add("refused", size)
        self._count_reason(reason, size)
        return reason

    def _count_reason(self, reason: str, size: int) -> None:
        counts = self._reasons.setdefault(reason, [0, 0])
        counts[0] += 1
        counts[1] += size

    def _enqueue(self, message: Message, hop_index: int) -> str:
        message.start_hop(hop_index, self.frame_bytes)
        hop = message.hop
        outcome, evicted = self.channels[hop.channel].offer(message, hop.sender)
        for victim in evicted:
            self.totals.add("dropped", victim.size)
        if outcome == "refused":
            self.totals.add("refused", message.size)
            self._count_reason("oversized", message.size)
            return "oversized"
        if outcome == "dropped":
            self.totals.add("dropped", message.size)
        return outcome

    # --- time ----------------------------------------------------------------------

    def advance(self, step: int, t_s: float) -> StepOutput:
        """Move every channel to mission time ``t_s`` (tick ``step``) and report."""
        output = StepOutput()
        previous = self._now_s
        if previous is None:
            for channel in self.channels.values():
                channel.start(t_s)  # no budget accrues before the first tick
        elif t_s > previous:
            relayed: list[Message] = []
            for key in self.topology.channels:
                result = self.channels[key].advance(t_s)
                for message in result.lost:
                    self.totals.add("lost", message.size)
                for message, receiver in result.delivered:
                    if message.hop_index + 1 == len(message.hops):
                        output.deliveries.append((receiver, message.envelope))
                for message in result.completed:
                    if message.hop_index + 1 < len(message.hops):
                        relayed.append(message)
                    else:
                        self.totals.add("delivered", message.size)
            for message in relayed:
                self._enqueue(message, message.hop_index + 1)
        self._now_s = t_s if previous is None else max(previous, t_s)
        interval_s = 0.0 if previous is None else max(0.0, t_s - previous)
        output.backlogs = self._backlogs(step, output.deliveries)
        output.stats = self._stats(step, t_s, interval_s)
        return output

    def _backlogs(self, step: int, deliveries: list[tuple[int, bytes]]) -> list[BacklogReport]:
        delivered = {robot: 0 for robot in self.topology.robots}
        for dst, _ in deliveries:
            delivered[dst] += 1
        onward = self._relayed_bytes()
        reports = []
        for robot in self.topology.robots:
            by_channel: dict[ChannelKey, list[int]] = {}  # channel -> peers reached over it
            for peer in self.topology.peers(robot):
                by_channel.setdefault(self.topology.first_hop(robot, peer).channel, []).append(peer)
            channels = []
            for key, peers in by_channel.items():
                channel = self.channels[key]
                queued = channel.queues[robot].bytes_by_dst()
                if self.unlimited:  # queues drain at once: the nominal line, as always
                    capacity = self.step_capacity_bytes
                else:
                    capacity = channel.share_bytes_per_s() * self.step_s / len(peers)
                for peer in peers:
                    ahead = queued.get(peer, 0) + onward.get((robot, peer), 0)
                    channels.append(ChannelBacklog(peer, ahead, capacity))
                if self.topology.broadcasts:  # the whole line, for all it sends there
                    whole = capacity if self.unlimited else capacity * len(peers)
                    everything = channel.queues[robot].bytes
                    channels.append(ChannelBacklog(BROADCAST, everything, whole))
            channels.sort(key=lambda c: c.peer)
            reports.append(BacklogReport(robot, step, delivered[robot], tuple(channels)))
        return reports

    def _relayed_bytes(self) -> dict[tuple[int, int], int]:
        """(src, dst) -> bytes queued for a hop after their first (only the hub has any)."""
        found: dict[tuple[int, int], int] = {}
        if self.topology.kind != "hub":
            return found
        for channel in self.channels.values():
            for queue in channel.queues.values():
                for message in queue.messages():
                    if message.hop_index > 0:
                        key = (message.src, message.dst)
                        found[key] = found.get(key, 0) + message.size
        return found

    def _stats(self, step: int, t_s: float, interval_s: float) -> StatsReport:
        rows = []
        for key in self.topology.channels:
            channel = self.channels[key]
            kind = KIND_SHARED if self.topology.kind == "shared" else KIND_PAIR
            a, b = (0, 0) if kind == KIND_SHARED else key
            queued_bytes, queued_msgs = channel.queued()
            rows.append(
                ChannelStats.from_counters(
                    channel.counters,
                    step=step,
                    mission_time_s=t_s,
                    kind=kind,
                    a=a,
                    b=b,
                    capacity_bytes=channel.capacity_bytes(interval_s),
                    queued_bytes=queued_bytes,
                    queued_msgs=queued_msgs,
                )
            )
            channel.counters = Counters()
        rows.append(
            ChannelStats.from_counters(
                self._unrouted,
                step=step,
                mission_time_s=t_s,
                kind=KIND_UNROUTED,
                a=0,
                b=0,
                capacity_bytes=0.0,
                queued_bytes=0,
                queued_msgs=0,
            )
        )
        self._unrouted = Counters()
        refusals = tuple(RefusalCount(r, m, b) for r, (m, b) in sorted(self._reasons.items()))
        self._reasons = {}
        return StatsReport(step, t_s, self.unlimited, tuple(rows), refusals)

    def queued_bytes(self) -> int:
        """Bytes held anywhere in the channels (queues and water), end to end."""
        return sum(channel.queued()[0] for channel in self.channels.values())
