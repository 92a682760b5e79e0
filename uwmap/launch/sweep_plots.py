"""The sweep's pictures: mean position error against the link rate and against the loss
probability, one line per strategy (and loss model, or rate), with the references."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FixedLocator, NullLocator  # noqa: E402

from uwmap.launch.sweep import number_text  # noqa: E402

Row = Mapping[str, Any]


def _grid_rows(aggregates: Sequence[Row]) -> list[Row]:
    """The rate x loss rows that have an error to show."""
    return [r for r in aggregates if r["kind"] == "grid" and r["error_mean_px"] is not None]


def _references(axes: Any, references: Mapping[str, float | None]) -> None:
    """E_none and E_full (mean over seeds) as horizontal lines."""
    styles = {"none": ("0.35", ":"), "full": ("0.1", "--")}
    names = {"none": "none (reference)", "full": "full, unlimited lossless (reference)"}
    for strategy, error in references.items():
        if error is not None:
            colour, style = styles[strategy]
            axes.axhline(error, color=colour, ls=style, lw=1.0, label=names[strategy])


def _errorbar(axes: Any, rows: list[Row], x: list[float], label: str, **style: Any) -> None:
    std = [r["error_std_px"] or 0.0 for r in rows]
    axes.errorbar(
        x, [r["error_mean_px"] for r in rows], yerr=std, capsize=3, lw=1.2, label=label, **style
    )


def _finish(axes: Any, figure: Any, path: Path, title: str, empty: bool) -> None:
    if empty:
        axes.text(0.5, 0.5, "no finished cells", ha="center", va="center", transform=axes.transAxes)
    axes.set_ylabel("mean position error (px)")
    axes.set_title(title)
    axes.grid(alpha=0.3, which="both")
    if axes.get_legend_handles_labels()[0]:
        axes.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def plot_error_vs_rate(
    path: Path,
    aggregates: Sequence[Row],
    settings: Mapping[str, Row],
    references: Mapping[str, float | None],
    title: str,
) -> None:
    """Error against rate (log axis): a line per strategy and loss model."""
    figure, axes = plt.subplots(figsize=(9, 4.8), dpi=110)
    rows = _grid_rows(aggregates)
    lines: dict[tuple[str, str], list[Row]] = {}
    for row in rows:
        lines.setdefault((row["strategy"], settings[row["setting"]]["loss"]), []).append(row)
    several_losses = len({loss for _, loss in lines}) > 1
    for (strategy, loss), members in lines.items():
        members.sort(key=lambda r: settings[r["setting"]]["rate_bps"])
        x = [settings[r["setting"]]["rate_bps"] for r in members]
        label = f"{strategy}, loss {loss}" if several_losses else strategy
        _errorbar(axes, members, x, label, marker="o", ms=4)
    _references(axes, references)
    axes.set_xscale("log")
    rates = sorted({settings[r["setting"]]["rate_bps"] for r in rows})
    if rates:
        axes.xaxis.set_major_locator(FixedLocator(rates))
        axes.xaxis.set_minor_locator(NullLocator())
        axes.set_xticklabels([number_text(rate) for rate in rates])
    axes.set_xlabel("link rate per channel (bit/s, log scale)")
    _finish(axes, figure, path, title, empty=not rows)


def plot_error_vs_loss(
    path: Path,
    aggregates: Sequence[Row],
    settings: Mapping[str, Row],
    references: Mapping[str, float | None],
    title: str,
) -> None:
    """Error against the share of fragments lost: a line per strategy and rate through
    the lossless and Bernoulli settings; Gilbert-Elliott settings as squares at their
    long-run loss rate (bursty loss is not on the same line)."""
    figure, axes = plt.subplots(figsize=(9, 4.8), dpi=110)
    rows = _grid_rows(aggregates)
    lines: dict[tuple[str, float], list[Row]] = {}
    for row in rows:
        lines.setdefault((row["strategy"], settings[row["setting"]]["rate_bps"]), []).append(row)
    several_rates = len({rate for _, rate in lines}) > 1
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, ((strategy, rate), members) in enumerate(lines.items()):
        colour = colours[index % len(colours)]
        label = f"{strategy}, {number_text(rate)} bit/s" if several_rates else strategy
        iid = [
            r
            for r in members
            if settings[r["setting"]]["loss_section"]["model"] != "gilbert_elliott"
        ]
        bursty = [r for r in members if r not in iid]
        iid.sort(key=lambda r: settings[r["setting"]]["loss_probability"])
        if iid:
            x = [settings[r["setting"]]["loss_probability"] for r in iid]
            _errorbar(axes, iid, x, label, marker="o", ms=4, color=colour)
        if bursty:
            x = [settings[r["setting"]]["loss_probability"] for r in bursty]
            _errorbar(
                axes,
                bursty,
                x,
                f"{label}, gilbert_elliott" if iid else label,
                marker="s",
                ms=6,
                ls="none",
                color=colour,
            )
    _references(axes, references)
    axes.set_xlabel("loss probability per fragment (Gilbert-Elliott: long-run rate)")
    _finish(axes, figure, path, title, empty=not rows)
