"""The shaper's stats message on ``modem/stats``, one per step (read by the launcher and
tests only; agents use their BacklogReport).

Little-endian layout::

    head     <IdBHH   step u32, mission_time_s f64, flags u8 (bit 0: unlimited),
                      n_channels u16, n_reasons u16
    channel  <BHHd13Q kind u8 (0 pair, 1 shared, 2 unrouted), a u16, b u16 (the pair's
                      robots, 0 0 otherwise), capacity_bytes f64 (this step's interval),
                      then u64 each: offered_bytes, offered_msgs, sent_bytes,
                      delivered_bytes, delivered_msgs, queued_bytes, queued_msgs,
                      dropped_bytes, dropped_msgs, lost_bytes, lost_msgs,
                      refused_bytes, refused_msgs
    reason   <BQQ     reason code u8 (accounting.REFUSE_REASONS), msgs u64, bytes u64
                      (refusals of this step, all channels)
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from uwmap.common.errors import WireError
from uwmap.link_shaper.accounting import REFUSE_REASONS, ChannelStats


@dataclass(frozen=True)
class RefusalCount:
    reason: str
    msgs: int
    bytes: int


@dataclass(frozen=True)
class StatsReport:
    """Every channel's row of one step, and the step's refusals by reason."""

    step: int
    mission_time_s: float
    unlimited: bool
    channels: tuple[ChannelStats, ...]
    refusals: tuple[RefusalCount, ...] = ()

    _HEAD = struct.Struct("<IdBHH")
    _CHANNEL = struct.Struct("<BHHd13Q")
    _REASON = struct.Struct("<BQQ")

    def encode(self) -> bytes:
        parts = [
            self._HEAD.pack(
                self.step,
                self.mission_time_s,
                int(self.unlimited),
                len(self.channels),
                len(self.refusals),
            )
        ]
        for row in self.channels:
            counts = (getattr(row, name) for name in ChannelStats.COUNT_FIELDS)
            parts.append(self._CHANNEL.pack(row.kind, row.a, row.b, row.capacity_bytes, *counts))
        for refusal in self.refusals:
            code = REFUSE_REASONS.index(refusal.reason)
            parts.append(self._REASON.pack(code, refusal.msgs, refusal.bytes))
        return b"".join(parts)

    @classmethod
    def decode(cls, data: bytes) -> StatsReport:
        if len(data) < cls._HEAD.size:
            raise WireError("truncated", f"stats report of {len(data)} bytes")
        step, time_s, flags, n_channels, n_reasons = cls._HEAD.unpack_from(data)
        expected = cls._HEAD.size + n_channels * cls._CHANNEL.size + n_reasons * cls._REASON.size
        if len(data) != expected:
            raise WireError("bad_length", f"stats report of {len(data)} B, expected {expected}")
        if flags > 1 or not math.isfinite(time_s):
            raise WireError("bad_header", f"stats flags {flags}, time {time_s}")
        offset = cls._HEAD.size
        rows = []
        for _ in range(n_channels):
            kind, a, b, capacity, *counts = cls._CHANNEL.unpack_from(data, offset)
            offset += cls._CHANNEL.size
            if kind > 2 or not math.isfinite(capacity):
                raise WireError("bad_channel", f"stats channel kind {kind}, capacity {capacity}")
            values = dict(zip(ChannelStats.COUNT_FIELDS, counts, strict=True))
            rows.append(ChannelStats(step, time_s, kind, a, b, capacity, **values))
        refusals = []
        for _ in range(n_reasons):
            code, msgs, size = cls._REASON.unpack_from(data, offset)
            offset += cls._REASON.size
            if code >= len(REFUSE_REASONS):
                raise WireError("bad_reason", f"refusal reason code {code}")
            refusals.append(RefusalCount(REFUSE_REASONS[code], msgs, size))
        return cls(step, time_s, bool(flags), tuple(rows), tuple(refusals))
