"""Which processes of a mission are alive, from their liveliness tokens (pure: the tokens'
comings and goings are fed in by ``ProcessLink.presence``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable


class Presence:
    """Which of the expected processes are alive (liveliness tokens seen and not dropped)."""

    def __init__(self, expected: Iterable[str]) -> None:
        self.expected = list(expected)
        self._alive: set[str] = set()
        self._changed = threading.Condition()

    def update(self, name: str, alive: bool) -> None:
        with self._changed:
            (self._alive.add if alive else self._alive.discard)(name)
            self._changed.notify_all()

    def wait(self, timeout_s: float, stop: threading.Event | None = None) -> list[str]:
        """Wait until every expected process is alive; return those still absent."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                absent = [name for name in self.expected if name not in self._alive]
                left = deadline - time.monotonic()
                if not absent or left <= 0 or (stop is not None and stop.is_set()):
                    return absent
                self._changed.wait(min(left, 0.1))

    def alive(self, name: str) -> bool:
        with self._changed:
            return name in self._alive

    def wait_gone(self, timeout_s: float) -> list[str]:
        """Wait until no expected process is alive; return those still alive."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                alive = [name for name in self.expected if name in self._alive]
                left = deadline - time.monotonic()
                if not alive or left <= 0:
                    return alive
                self._changed.wait(min(left, 0.1))
