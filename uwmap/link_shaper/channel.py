"""One acoustic channel: byte-serialised transmission under a mission-time budget.

A half-duplex channel has one transmitter (one TokenBucket) shared by all its robots; a
full-duplex channel has one per sending robot. A message holds the line for
``(fragment bytes + overhead) * 8 / rate`` mission seconds per fragment and crosses step
boundaries byte by byte. Between fragments the line takes the next graph update of any
sender before any image (round robin among senders within a class), so graph updates
wait at most for the one fragment already on the air. A fragment hit by loss or an
outage still uses its airtime; the message is lost when its last fragment is through.

A broadcast (dst ``BROADCAST``) is one transmission that every other robot of the channel
receives: its airtime is spent once, and each receiver's modem draws its own loss for each
fragment (in robot-id order, from the channel's stream) and hears it after its own
propagation delay. It counts as delivered once its last copy is out of the water, if some
receiver heard it, and as lost if none did.

With a TDMA ``schedule`` (half duplex only) each robot has a line of its own that is on
the air only in the robot's slots (``tdma``); the slots never overlap, so the channel
still carries at most its rate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from uwmap.common.wire import BROADCAST
from uwmap.link_shaper.accounting import Counters
from uwmap.link_shaper.impairments import LossModel, NoLoss, Outage, in_outage
from uwmap.link_shaper.queues import PRIORITIES, DropPolicy, Message, SenderQueue
from uwmap.link_shaper.tdma import TdmaSchedule
from uwmap.link_shaper.token_bucket import TokenBucket

DelayFn = Callable[[int, int], float]  # (sender, receiver) -> propagation delay in s
_DUE_EPS_S = 1e-9


@dataclass(eq=False)
class _Transmitter:
    bucket: TokenBucket
    senders: tuple[int, ...]
    current: Message | None = None  # whose fragment is on the air
    remaining: int = 0  # airtime bytes of that fragment still to send
    airtime: int = 0  # airtime bytes of that whole fragment
    turn: int = 0  # round robin among senders
    start_s: float = 0.0  # when that fragment went on the air
    position: int = 0  # TDMA: the line's next free byte position (TdmaSchedule)


@dataclass
class ChannelResult:
    """What this channel's hop gave at this advance: the copies that reached a receiver
    (message, receiver), the messages done with (every copy out of the water, in that
    order) and those lost."""

    delivered: list[tuple[Message, int]] = field(default_factory=list)
    completed: list[Message] = field(default_factory=list)
    lost: list[Message] = field(default_factory=list)


class Channel:
    """A channel among ``robots``; sizes in payload bytes, times in mission seconds."""

    def __init__(
        self,
        *,
        robots: tuple[int, ...],
        rate_bps: float,
        frame_bytes: int,
        frame_overhead_bytes: int = 0,
        queue_limit_bytes: int | None,
        duplex: str = "half",
        drop_policy: DropPolicy = "tail",
        unlimited: bool = False,
        loss: LossModel | None = None,
        outages: tuple[Outage, ...] = (),
        delay: DelayFn | None = None,
        schedule: TdmaSchedule | None = None,
        start_s: float = 0.0,
    ) -> None:
        if duplex not in ("half", "full"):
            raise ValueError(f"duplex must be 'half' or 'full', got {duplex!r}")
        if schedule is not None and (duplex != "half" or set(schedule.robots) != set(robots)):
            raise ValueError("a TDMA schedule needs a half-duplex channel and its robots")
        self.robots = robots
        self.rate_bps = rate_bps
        self.frame_bytes = frame_bytes
        self.overhead = frame_overhead_bytes
        self.unlimited = unlimited
        self.duplex = duplex
        self.loss = loss or NoLoss()
        self.outages = outages
        self.delay = delay
        self.schedule = None if unlimited else schedule  # unlimited: at once, no slots
        limit = None if unlimited else queue_limit_bytes
        self.queues = {r: SenderQueue(limit_bytes=limit, policy=drop_policy) for r in robots}
        own_lines = duplex == "full" or self.schedule is not None
        groups = [(r,) for r in robots] if own_lines else [robots]
        self._transmitters = [self._transmitter(g, start_s) for g in groups]
        self._in_water: list[tuple[float, Message, int]] = []  # (due time, message, receiver)
        self.counters = Counters()

    def _transmitter(self, senders: tuple[int, ...], start_s: float) -> _Transmitter:
        # The burst is 0: an idle line saves no airtime (never more than one frame allowed).
        bucket = TokenBucket(
            rate_bps=self.rate_bps,
            burst_bytes=0,
            max_burst_bytes=self.frame_bytes + self.overhead,
            start_s=start_s,
        )
        tx = _Transmitter(bucket=bucket, senders=senders)
        if self.schedule is not None:
            tx.position = self.schedule.position(start_s)
        return tx

    def capacity_bytes(self, seconds: float) -> float:
        """Airtime bytes the channel can carry in ``seconds`` (all transmitters; the TDMA
        slots share one line)."""
        lines = 1 if self.schedule is not None else len(self._transmitters)
        return lines * self.rate_bps * seconds / 8.0

    def share_bytes_per_s(self) -> float:
        """The airtime one robot of the channel can count on when all of them send: its
        slots under TDMA, its own line at full duplex, a turn of the one line on the
        shared channel. Each end of a half-duplex pair is told the whole line (as the
        mesh always was: the two seldom send at full load at once)."""
        if self.schedule is not None:
            return self.schedule.share_bytes_per_s()
        if self.duplex == "full" or len(self.robots) <= 2:
            return self.rate_bps / 8.0
        return self.rate_bps / 8.0 / len(self.robots)

    def queued(self) -> tuple[int, int]:
        """(bytes, messages) held by the senders' queues and still in the water."""
        water = {id(m): m for _, m, _ in self._in_water}  # a broadcast's copies count once
        size = sum(q.bytes for q in self.queues.values()) + sum(m.size for m in water.values())
        return size, sum(len(q) for q in self.queues.values()) + len(water)

    def offer(self, message: Message, sender: int) -> tuple[str, list[Message]]:
        """Hand ``message`` to ``sender``'s modem. Returns (outcome, evicted) where outcome
        is queued, dropped (queue full) or refused (larger than the whole queue); evicted
        messages (drop-oldest) are counted as dropped here."""
        self.counters.add("offered", message.size)
        queue = self.queues[sender]
        if queue.limit_bytes is not None and message.size > queue.limit_bytes:
            self.counters.add("refused", message.size)
            return "refused", []
        accepted, evicted = queue.admit(message)
        for victim in evicted:
            self.counters.add("dropped", victim.size)
        if not accepted:
            self.counters.add("dropped", message.size)
            return "dropped", evicted
        return "queued", evicted

    def advance(self, t_s: float) -> ChannelResult:
        """Transmit up to mission time ``t_s``; return what arrived or was lost by then."""
        result = ChannelResult()
        for tx in self._transmitters:
            if self.schedule is not None:
                self._serve_slots(tx, t_s, result)
            else:
                self._serve(tx, t_s, result)
        arrived = [item for item in self._in_water if item[0] <= t_s + _DUE_EPS_S]
        if arrived:
            self._in_water = [item for item in self._in_water if item[0] > t_s + _DUE_EPS_S]
            still = {id(m) for _, m, _ in self._in_water}
            for _, message, receiver in sorted(arrived, key=lambda item: item[0]):
                result.delivered.append((message, receiver))
                if id(message) not in still:  # its last copy
                    still.add(id(message))
                    self.counters.add("delivered", message.size)
                    result.completed.append(message)
        return result

    def _serve(self, tx: _Transmitter, t_s: float, result: ChannelResult) -> None:
        t0 = tx.bucket.now_s
        tx.bucket.advance(t_s)
        budget = tx.bucket.available
        used = 0
        while True:
            # Choose the next fragment only once the line is free, so a graph update
            # handed over before the next tick still goes ahead of any waiting image.
            line_full = not self.unlimited and used >= budget
            if tx.current is None:
                if line_full or not self._next_fragment(tx):
                    break
                tx.start_s = t0 if self.unlimited else t0 + tx.bucket.seconds_for(used)
            assert tx.current is not None
            # Unlimited: at once, but every byte still accounted.
            step = tx.remaining if self.unlimited else min(tx.remaining, budget - used)
            used += step
            tx.remaining -= step
            if tx.remaining > 0:
                break  # the fragment carries on in the next step
            # Time at which the fragment's last byte is through, from bytes this advance.
            end_s = t0 if self.unlimited else min(t_s, t0 + tx.bucket.seconds_for(used))
            self._fragment_done(tx, tx.start_s, end_s, result)
        if not self.unlimited:
            tx.bucket.take(used)
            if tx.current is None and used < budget:
                tx.bucket.forfeit_idle()  # nothing left to send: the line was idle
        self.counters.sent_bytes += used

    def _serve_slots(self, tx: _Transmitter, t_s: float, result: ChannelResult) -> None:
        """One robot's line under TDMA: frames only within its windows, each whole in one."""
        schedule = self.schedule
        assert schedule is not None
        (robot,) = tx.senders
        now = schedule.position(t_s)
        used = 0
        while True:
            if tx.current is None:
                # Pick the fragment only when it can start, so a graph update handed over
                # before its slot still goes ahead of any waiting image.
                message = self._head(robot)
                if message is None:
                    break
                airtime = message.fragments[message.next_fragment] + self.overhead
                start = schedule.fit(robot, tx.position, airtime)
                if start >= now:
                    break  # its slot is still to come
                self._next_fragment(tx)
                tx.position = start
                tx.start_s = schedule.time_of(start)
            step = min(tx.remaining, now - tx.position)
            used += step
            tx.position += step
            tx.remaining -= step
            if tx.remaining > 0:
                break  # the fragment carries on in the next step, in the same window
            self._fragment_done(tx, tx.start_s, schedule.time_of(tx.position), result)
        if tx.current is None:
            tx.position = max(tx.position, now)  # idle until now: no airtime saved
        self.counters.sent_bytes += used

    def _head(self, sender: int) -> Message | None:
        for priority in PRIORITIES:
            message = self.queues[sender].head(priority)
            if message is not None:
                return message
        return None

    def _next_fragment(self, tx: _Transmitter) -> bool:
        n = len(tx.senders)
        for priority in PRIORITIES:
            for i in range(n):
                sender = tx.senders[(tx.turn + i) % n]
                message = self.queues[sender].head(priority)
                if message is not None:
                    tx.turn = (tx.turn + i + 1) % n
                    tx.current = message
                    message.on_air = True
                    tx.airtime = message.fragments[message.next_fragment] + self.overhead
                    tx.remaining = tx.airtime
                    return True
        return False

    def _fragment_done(
        self, tx: _Transmitter, start_s: float, end_s: float, result: ChannelResult
    ) -> None:
        message = tx.current
        assert message is not None
        tx.current = None
        message.on_air = False
        hop = message.hop
        broadcast = hop.receiver == BROADCAST
        receivers = [r for r in self.robots if r != hop.sender] if broadcast else [hop.receiver]
        # Draw the loss for every fragment, even in an outage, to keep the stream aligned;
        # a broadcast's receivers each draw their own.
        outage = in_outage(self.outages, start_s, end_s)
        for receiver in receivers:
            if self.loss.lost() or outage:
                message.lost_to.add(receiver)
        message.next_fragment += 1
        if message.next_fragment < len(message.fragments):
            return
        self.queues[hop.sender].pop_head(message)
        heard = [r for r in receivers if r not in message.lost_to]
        if not heard:
            self.counters.add("lost", message.size)
            result.lost.append(message)
            return
        for receiver in heard:
            due = end_s + (self.delay(hop.sender, receiver) if self.delay else 0.0)
            self._in_water.append((due, message, receiver))

    def start(self, t_s: float) -> None:
        """Start the budget at mission time ``t_s`` (before the first tick, nothing accrues)."""
        self._transmitters = [self._transmitter(tx.senders, t_s) for tx in self._transmitters]
