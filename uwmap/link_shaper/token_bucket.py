"""The byte budget of one transmitter, counted in mission seconds.

A token bucket in whole bytes: credit accrues at ``rate_bps / 8`` bytes per mission
second. The credit is kept as a cumulative integer (``floor(rate * elapsed / 8)``), so
floating-point steps never add a byte and a saturated line sends exactly its rate over
any run. An idle line cannot save airtime: when it has nothing to send, credit above
``burst_bytes`` is forfeited. A burst above one modem frame would beat the physical rate,
so it is refused; the shaper uses burst 0 (a pure serial line), which keeps the bytes on
a channel within its capacity in every single step.
"""

from __future__ import annotations

import math

_EPS_BYTES = 1e-6  # absorbs float noise in rate * time, far below one byte


class TokenBucket:
    """Whole-byte credit of one serial transmitter."""

    def __init__(
        self,
        *,
        rate_bps: float,
        burst_bytes: int = 0,
        max_burst_bytes: int | None = None,
        start_s: float = 0.0,
    ) -> None:
        if not rate_bps > 0 or not math.isfinite(rate_bps):
            raise ValueError(f"rate_bps must be positive and finite, got {rate_bps}")
        if burst_bytes < 0:
            raise ValueError(f"burst_bytes must be >= 0, got {burst_bytes}")
        if max_burst_bytes is not None and burst_bytes > max_burst_bytes:
            raise ValueError(
                f"burst of {burst_bytes} B exceeds one modem frame ({max_burst_bytes} B)"
            )
        self.rate_bps = rate_bps
        self.burst_bytes = burst_bytes
        self._start_s = start_s
        self._now_s = start_s
        self._credited = 0  # bytes credited since start_s
        self._spent = 0  # bytes spent or forfeited since start_s

    @property
    def now_s(self) -> float:
        """Mission time the bucket has been advanced to."""
        return self._now_s

    @property
    def available(self) -> int:
        """Whole bytes that may go on the air now."""
        return self._credited - self._spent

    def bytes_per_s(self) -> float:
        return self.rate_bps / 8.0

    def seconds_for(self, n_bytes: float) -> float:
        """Airtime of ``n_bytes`` at the line rate, in mission seconds."""
        return n_bytes * 8.0 / self.rate_bps

    def advance(self, t_s: float) -> None:
        """Accrue credit up to mission time ``t_s`` (time never runs backwards)."""
        if t_s <= self._now_s:
            return
        self._now_s = t_s
        elapsed = t_s - self._start_s
        self._credited = math.floor(elapsed * self.rate_bps / 8.0 + _EPS_BYTES)

    def take(self, n_bytes: int) -> None:
        """Spend ``n_bytes`` of credit; more than is available is a bug in the caller."""
        if n_bytes < 0 or n_bytes > self.available:
            raise ValueError(f"cannot take {n_bytes} B, {self.available} B available")
        self._spent += n_bytes

    def forfeit_idle(self) -> None:
        """The line is idle: keep at most ``burst_bytes`` of the unused credit."""
        self._spent = max(self._spent, self._credited - self.burst_bytes)
