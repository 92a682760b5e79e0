"""Honest accounting: per channel per step, every byte offered, sent, delivered, queued,
dropped (queue full), lost (impairment) and refused (malformed, unknown robot, oversized).

All sizes are payload bytes except ``sent``, which is airtime: fragment bytes plus the
per-frame overhead, on every hop. For each channel over a run,
``offered = delivered + lost + dropped + refused + queued at the end``; ``queued`` is a
level (what the sender queues and the water still hold at the end of the step).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

# Refusal reasons, by wire code. WireError reasons of the envelope decoder come first;
# anything else a decoder may raise is counted as "other".
REFUSE_REASONS: tuple[str, ...] = (
    "other",
    "truncated",
    "bad_version",
    "bad_priority",
    "bad_address",
    "unknown_src",
    "src_mismatch",
    "unknown_dst",
    "oversized",
    "no_broadcast",  # a broadcast on a topology whose channels do not reach every robot
)
REASON_CODE = {reason: code for code, reason in enumerate(REFUSE_REASONS)}

KIND_PAIR, KIND_SHARED, KIND_UNROUTED = 0, 1, 2  # unrouted: refused before any channel


@dataclass(slots=True)
class Counters:
    """What happened on one channel during one step (flows, not levels)."""

    offered_bytes: int = 0
    offered_msgs: int = 0
    sent_bytes: int = 0
    delivered_bytes: int = 0
    delivered_msgs: int = 0
    dropped_bytes: int = 0
    dropped_msgs: int = 0
    lost_bytes: int = 0
    lost_msgs: int = 0
    refused_bytes: int = 0
    refused_msgs: int = 0

    def add(self, outcome: str, size: int) -> None:
        """Count one message of ``size`` bytes as offered/delivered/dropped/lost/refused."""
        setattr(self, f"{outcome}_bytes", getattr(self, f"{outcome}_bytes") + size)
        setattr(self, f"{outcome}_msgs", getattr(self, f"{outcome}_msgs") + 1)


@dataclass(frozen=True, slots=True)
class ChannelStats:
    """One channel's row of one step: flows since the previous tick and levels at this one."""

    step: int
    mission_time_s: float
    kind: int
    a: int
    b: int
    capacity_bytes: float
    offered_bytes: int = 0
    offered_msgs: int = 0
    sent_bytes: int = 0
    delivered_bytes: int = 0
    delivered_msgs: int = 0
    queued_bytes: int = 0
    queued_msgs: int = 0
    dropped_bytes: int = 0
    dropped_msgs: int = 0
    lost_bytes: int = 0
    lost_msgs: int = 0
    refused_bytes: int = 0
    refused_msgs: int = 0

    COUNT_FIELDS = (
        "offered_bytes",
        "offered_msgs",
        "sent_bytes",
        "delivered_bytes",
        "delivered_msgs",
        "queued_bytes",
        "queued_msgs",
        "dropped_bytes",
        "dropped_msgs",
        "lost_bytes",
        "lost_msgs",
        "refused_bytes",
        "refused_msgs",
    )

    @property
    def channel(self) -> str:
        """``1-2`` for a pair, ``shared`` for the shared channel, ``unrouted`` for refusals
        that could not be put on any channel."""
        if self.kind == KIND_PAIR:
            return f"{self.a}-{self.b}"
        return "shared" if self.kind == KIND_SHARED else "unrouted"

    @classmethod
    def from_counters(
        cls,
        counters: Counters,
        *,
        step: int,
        mission_time_s: float,
        kind: int,
        a: int,
        b: int,
        capacity_bytes: float,
        queued_bytes: int,
        queued_msgs: int,
    ) -> ChannelStats:
        flows = {f.name: getattr(counters, f.name) for f in fields(Counters)}
        return cls(
            step=step,
            mission_time_s=mission_time_s,
            kind=kind,
            a=a,
            b=b,
            capacity_bytes=capacity_bytes,
            queued_bytes=queued_bytes,
            queued_msgs=queued_msgs,
            **flows,
        )

    def to_dict(self) -> dict[str, object]:
        """A flat record for JSON lines, with the channel's name."""
        return {"channel": self.channel, **asdict(self)}
