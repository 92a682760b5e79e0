"""One status line for a running mission: step k of K, speed, bytes on the links."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressLine:
    """Rewrites one line on a terminal; elsewhere prints a line every tenth of the run."""

    def __init__(self, total_steps: int, label: str, stream: TextIO = sys.stderr) -> None:
        self.total_steps = max(1, total_steps)
        self.label = label
        self.stream = stream
        self.interactive = stream.isatty()
        self.started = time.monotonic()
        self._last_decile = -1

    def update(self, step: int, mission_s: float, link_bytes: int) -> None:
        wall_s = max(time.monotonic() - self.started, 1e-9)
        done = min(step + 1, self.total_steps)  # the final tick comes after the last step
        fraction = done / self.total_steps
        width = 24
        filled = int(round(width * fraction))
        bar = "#" * filled + "." * (width - filled)
        text = (
            f"{self.label} [{bar}] step {done}/{self.total_steps}  "
            f"{mission_s / wall_s:5.1f} mission-s/wall-s  link {link_bytes / 1000:8.1f} kB"
        )
        if self.interactive:
            self.stream.write("\r" + text)
            self.stream.flush()
        elif int(fraction * 10) > self._last_decile:
            self._last_decile = int(fraction * 10)
            self.stream.write(text + "\n")

    def finish(self) -> None:
        if self.interactive:
            self.stream.write("\n")
            self.stream.flush()
