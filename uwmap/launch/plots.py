"""The run's pictures: errors over time and bytes per channel per step (Figure 4)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from uwmap.launch.link_summary import LinkTable  # noqa: E402


def plot_errors(
    path: Path, errors_by_robot: Mapping[int, tuple[np.ndarray, np.ndarray]], title: str
) -> None:
    """Position error of every vertex a robot's map holds, against the vertex's time.
    ``errors_by_robot[robot] = (times_s, errors_px)``."""
    figure, axes = plt.subplots(figsize=(9, 4.5), dpi=110)
    for robot, (times_s, errors_px) in sorted(errors_by_robot.items()):
        order = np.argsort(times_s)
        axes.plot(times_s[order], errors_px[order], ".", ms=2.5, label=f"robot {robot}'s map")
    axes.set_xlabel("mission time of the vertex (s)")
    axes.set_ylabel("position error (px)")
    axes.set_title(title)
    axes.grid(alpha=0.3)
    axes.legend(markerscale=4, fontsize=8)
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def plot_bandwidth(path: Path, table: LinkTable, title: str) -> None:
    """Mean and max bytes per channel per step against the channel capacity."""
    figure, axes = plt.subplots(figsize=(9, 4.5), dpi=110)
    if table.sent_bytes.size:
        axes.plot(table.steps, table.sent_bytes.mean(axis=1), lw=1.0, label="mean over channels")
        axes.plot(
            table.steps, table.sent_bytes.max(axis=1), lw=0.6, alpha=0.6, label="busiest channel"
        )
        axes.plot(
            table.steps, np.median(table.capacity_bytes, axis=1), "k--", lw=1.0, label="capacity"
        )
    axes.set_xlabel("step (1 step = 1 mission second by default)")
    axes.set_ylabel("bytes per channel per step")
    axes.set_title(title + (" (unlimited link)" if table.unlimited else ""))
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)
