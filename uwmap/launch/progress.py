"""One status line for long work: rewritten in place on a terminal, elsewhere printed every
tenth of the way. ``ProgressLine`` shows a mission (step k of K, speed, bytes on the links);
the sweep's line (``cmd_sweep.SweepProgress``) is built on the same ``StatusLine``."""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 24


class StatusLine:
    """The mechanics: a bar, the rewrite on a terminal, a line per tenth elsewhere, notes
    printed above the line."""

    def __init__(self, label: str, stream: TextIO | None = None, *, enabled: bool = True) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.interactive = self.stream.isatty()
        self.started = time.monotonic()
        self._last_decile = -1
        self._text = ""

    @staticmethod
    def bar(fraction: float) -> str:
        filled = int(round(BAR_WIDTH * min(max(fraction, 0.0), 1.0)))
        return "[" + "#" * filled + "." * (BAR_WIDTH - filled) + "]"

    def show(self, fraction: float, text: str) -> None:
        """Show ``text``, the work being ``fraction`` done."""
        if not self.enabled:
            return
        self._text = text
        if self.interactive:
            self.stream.write("\r\x1b[K" + text)
            self.stream.flush()
        elif int(fraction * 10) > self._last_decile:
            self._last_decile = int(fraction * 10)
            self.stream.write(text + "\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        """A line of its own (shown even when the status line is off), above the line."""
        if self.enabled and self.interactive:
            self.stream.write("\r\x1b[K" + text + "\n" + self._text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.enabled and self.interactive and self._text:
            self.stream.write("\n")
            self.stream.flush()
            self._text = ""


class ProgressLine(StatusLine):
    """A running mission: step k of K, mission seconds per wall second, link bytes."""

    def __init__(self, total_steps: int, label: str, stream: TextIO | None = None) -> None:
        super().__init__(label, stream)
        self.total_steps = max(1, total_steps)

    def update(self, step: int, mission_s: float, link_bytes: int) -> None:
        wall_s = max(time.monotonic() - self.started, 1e-9)
        done = min(step + 1, self.total_steps)  # the final tick comes after the last step
        fraction = done / self.total_steps
        self.show(
            fraction,
            f"{self.label} {self.bar(fraction)} step {done}/{self.total_steps}  "
            f"{mission_s / wall_s:5.1f} mission-s/wall-s  link {link_bytes / 1000:8.1f} kB",
        )
