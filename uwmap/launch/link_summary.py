"""What the link carried, from the shaper's ``link_stats.jsonl``: bytes per channel per
step against capacity (the seed's Figure 4)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uwmap.common.errors import UwmapError
from uwmap.common.run_layout import LINK_STATS_FILE
from uwmap.link_shaper.accounting import KIND_PAIR, KIND_SHARED


@dataclass(frozen=True)
class LinkTable:
    """Sent bytes per step (rows) and channel (columns), with each channel's capacity."""

    steps: np.ndarray  # (S,)
    channels: list[tuple[int, int]]  # (a, b) of a pair; (0, 0) the shared channel
    sent_bytes: np.ndarray  # (S, C)
    capacity_bytes: np.ndarray  # (S, C)
    unlimited: bool

    def over_capacity(self) -> np.ndarray:
        """(S, C) whether a channel carried more in a step than its line allows. A line
        sends whole bytes: at 37.5 B per step a step may carry 38 (byte 38 ends 1.013 s
        in), so a step is over when it carries more than its capacity rounded up, or when
        the bytes up to its end exceed the whole bytes the rate allows up to then."""
        per_step = self.sent_bytes > np.ceil(self.capacity_bytes - 1e-9)
        allowed = np.floor(np.cumsum(self.capacity_bytes, axis=0) + 1e-6)
        return per_step | (np.cumsum(self.sent_bytes, axis=0) > allowed)

    def summary(self) -> dict:
        """The ``link`` block of metrics.json."""
        if self.sent_bytes.size == 0:
            return {
                "capacity_bytes_per_channel_step": None,
                "mean_bytes_per_channel_step": 0.0,
                "max_bytes_per_channel_step": 0,
                "over_capacity_steps": 0,
                "channels": 0,
                "unlimited": self.unlimited,
            }
        # the first tick covers no interval, so its capacity is 0: leave it out
        positive = self.capacity_bytes[self.capacity_bytes > 0]
        capacity = float(np.median(positive)) if positive.size else 0.0
        over = np.any(self.over_capacity(), axis=1)
        return {
            "capacity_bytes_per_channel_step": capacity,
            "mean_bytes_per_channel_step": float(self.sent_bytes.mean()),
            "max_bytes_per_channel_step": int(self.sent_bytes.max()),
            "over_capacity_steps": int(over.sum()),
            "times_capacity_mean": float(self.sent_bytes.mean() / capacity) if capacity else None,
            "channels": len(self.channels),
            "unlimited": self.unlimited,
        }


def load_link_table(out_dir: Path) -> LinkTable:
    """Read the shaper's per-channel per-step rows of a run folder."""
    path = out_dir / LINK_STATS_FILE
    if not path.exists():
        raise UwmapError(f"{path}: the shaper wrote no link statistics")
    rows = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]
    # the channels: each pair's, or the one a shared topology has (refusals are none)
    rows = [row for row in rows if row["kind"] in (KIND_PAIR, KIND_SHARED)]
    steps = sorted({row["step"] for row in rows})
    channels = sorted({(row["a"], row["b"]) for row in rows})
    step_index = {step: i for i, step in enumerate(steps)}
    channel_index = {channel: j for j, channel in enumerate(channels)}
    sent = np.zeros((len(steps), len(channels)))
    capacity = np.zeros_like(sent)
    for row in rows:
        i, j = step_index[row["step"]], channel_index[(row["a"], row["b"])]
        sent[i, j] = row["sent_bytes"]
        capacity[i, j] = row["capacity_bytes"]
    unlimited = any(row.get("unlimited", False) for row in rows)
    return LinkTable(np.array(steps), channels, sent, capacity, unlimited)
