"""Pacing of the mission clock, without Zenoh: who has reported which step (lockstep) and
when the next step is due on the wall clock (realtime); who has shown up is
``common.presence``.

Mission time of step k is ``k * step_s``; the final tick carries step K = number of steps.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable


class DoneTracker:
    """The last step each agent has reported done; thread-safe, fed from Zenoh callbacks."""

    def __init__(self, robots: Iterable[int]) -> None:
        self._last = {robot: -1 for robot in robots}
        self._changed = threading.Condition()

    def report(self, robot: int, step: int) -> bool:
        """Record a done report; False for a robot that is not in the mission."""
        with self._changed:
            if robot not in self._last:
                return False
            self._last[robot] = max(self._last[robot], step)
            self._changed.notify_all()
            return True

    def missing(self, step: int) -> list[int]:
        """Robots whose agents have not reported ``step`` done yet."""
        with self._changed:
            return [robot for robot, last in self._last.items() if last < step]

    def last_step(self, robot: int) -> int:
        """The last step ``robot``'s agent reported done (-1: none yet)."""
        with self._changed:
            return self._last.get(robot, -1)

    def wait(
        self,
        step: int,
        timeout_s: float,
        stop: threading.Event | None = None,
        robots: Iterable[int] | None = None,
    ) -> list[int]:
        """Wait until every agent (of ``robots``, default all) has reported ``step`` (or the
        timeout, or ``stop``); return the robots still missing."""
        deadline = time.monotonic() + timeout_s
        waited = set(self._last) if robots is None else set(robots)
        with self._changed:
            while True:
                missing = [r for r, last in self._last.items() if last < step and r in waited]
                left = deadline - time.monotonic()
                if not missing or left <= 0 or (stop is not None and stop.is_set()):
                    return missing
                self._changed.wait(min(left, 0.1))  # wake now and then to see ``stop``


class RealtimePacer:
    """Step k is due ``k * step_s / speedup`` wall seconds after the start."""

    def __init__(self, *, step_s: float, speedup: float, start_wall_s: float) -> None:
        self.wall_per_step_s = step_s / speedup
        self.start_wall_s = start_wall_s

    def due(self, step: int) -> float:
        """The monotonic wall time at which ``step`` is due."""
        return self.start_wall_s + step * self.wall_per_step_s

    def wait_for(self, step: int, stop: threading.Event) -> bool:
        """Sleep until ``step`` is due; False if ``stop`` was set meanwhile."""
        return not stop.wait(max(self.due(step) - time.monotonic(), 0.0))
