"""A TDMA schedule on one channel: slots in turn, in robot-id order, a robot on the air
only in its own slot, less a guard time at the slot's end.

Counted in byte positions of the line since mission time 0 (position p is on the air from
``p / bytes_per_s`` seconds), as the token bucket counts its credit: a position is
``floor(t * bytes_per_s)``, so float time never adds a byte. Slot j of a cycle of
``len(robots)`` slots starts at ``j * slot_s``; its window holds the same whole number of
bytes every time (the airtime of ``slot_s - guard_s``), from the byte that holds the
slot's first instant, and never reaches into the next slot, so two robots' windows never
overlap and the channel never carries more than its rate. A frame starts only if it
ends within the window: modems do not pause a frame for a cycle.
"""

from __future__ import annotations

import math

_EPS_BYTES = 1e-6  # as the token bucket: float noise in rate * time, far below a byte


class TdmaSchedule:
    """Slots of ``slot_s`` in turn among ``robots`` (sorted); times in mission seconds."""

    def __init__(
        self, *, robots: tuple[int, ...], rate_bps: float, slot_s: float, guard_s: float = 0.0
    ) -> None:
        if not robots:
            raise ValueError("a TDMA schedule needs at least one robot")
        if not 0.0 <= guard_s < slot_s:
            raise ValueError(f"guard {guard_s} s must be >= 0 and below the slot {slot_s} s")
        self.robots = tuple(sorted(robots))
        self.bytes_per_s = rate_bps / 8.0
        self.slot_s = slot_s
        self.guard_s = guard_s
        self.window_bytes = math.floor((slot_s - guard_s) * self.bytes_per_s + _EPS_BYTES)

    def position(self, t_s: float) -> int:
        """The line's byte position at mission time ``t_s`` (bytes before it are past)."""
        return math.floor(max(t_s, 0.0) * self.bytes_per_s + _EPS_BYTES)

    def time_of(self, position: float) -> float:
        """Mission time at which byte ``position`` goes on the air."""
        return position / self.bytes_per_s

    def share_bytes_per_s(self) -> float:
        """What one robot's slots carry on average: its window once a cycle."""
        return self.window_bytes / (len(self.robots) * self.slot_s)

    def _slot_start(self, slot: int) -> int:
        return self.position(slot * self.slot_s)

    def window(self, robot: int, position: int) -> tuple[int, int]:
        """``robot``'s transmit window [start, end) in byte positions that holds
        ``position`` or is the first after it (start is then later than ``position``)."""
        n = len(self.robots)
        turn = self.robots.index(robot)
        slot = math.floor(self.time_of(position) / self.slot_s) - 1  # float: one early
        slot += (turn - slot) % n
        while True:
            start = self._slot_start(slot)
            end = min(start + self.window_bytes, self._slot_start(slot + 1))
            if end > position:
                return start, end
            slot += n

    def fit(self, robot: int, position: int, size: int) -> int:
        """The first position at or after ``position`` where ``robot`` may put a frame of
        ``size`` airtime bytes on the air (it must end within the window)."""
        if size > self.window_bytes:
            raise ValueError(f"a frame of {size} B does not fit a slot of {self.window_bytes} B")
        start, end = self.window(robot, position)
        start = max(start, position)
        for _ in range(3):  # a window cut a byte short by rounding: the next one fits
            if start + size <= end:
                return start
            start, end = self.window(robot, end)  # the robot's next window
        raise ValueError(f"a frame of {size} B found no slot of robot {robot}")
