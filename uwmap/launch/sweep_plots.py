"""The sweep's pictures: mean position error against the link rate and against the loss
probability, one line per strategy (and loss model, or rate), with the references; error
against the bytes the agents sent (every cell a point); error against mission time."""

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


def _colours(strategies: Sequence[str]) -> dict[str, str]:
    """One colour per strategy, the same in every plot of a sweep."""
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {name: cycle[i % len(cycle)] for i, name in enumerate(dict.fromkeys(strategies))}


LINE_STYLES = ("-", "--", ":", "-.")
LINE_MARKERS = (None, "o", "s", "^", "v", "D")  # a fifth setting gets the first style again, marked


def setting_style(index: int) -> dict[str, Any]:
    """The line style (and marker, past the four styles) of a sweep's ``index``-th
    setting: distinct for the first 24 settings."""
    marker = LINE_MARKERS[(index // len(LINE_STYLES)) % len(LINE_MARKERS)]
    style: dict[str, Any] = {"ls": LINE_STYLES[index % len(LINE_STYLES)]}
    if marker is not None:
        style.update(marker=marker, ms=3.5, markevery=0.1)
    return style


def plot_error_vs_bytes(
    path: Path,
    aggregates: Sequence[Row],
    records: Sequence[Row],
    settings: Mapping[str, Row],
    title: str,
) -> None:
    """Error against the bytes the agents handed the link: every finished cell a point
    (a colour per strategy; the references as stars), and per strategy and loss model a
    line through its rate settings' means over seeds."""
    figure, axes = plt.subplots(figsize=(9, 4.8), dpi=110)
    colours = _colours([r["strategy"] for r in [*aggregates, *records]])
    points = [
        r
        for r in records
        if r.get("figures")
        and r["figures"].get("position_error_mean_px") is not None
        and r["figures"].get("bytes_sent") is not None
    ]
    for strategy in colours:
        for reference in (False, True):
            mine = [
                r
                for r in points
                if r["strategy"] == strategy and (r["kind"] == "reference") == reference
            ]
            if not mine:
                continue
            axes.scatter(
                [r["figures"]["bytes_sent"] / 1000 for r in mine],
                [r["figures"]["position_error_mean_px"] for r in mine],
                s=40 if reference else 14,
                marker="*" if reference else "o",
                alpha=0.9 if reference else 0.45,
                color=colours[strategy],
                label=f"{strategy} (reference)" if reference else None,
            )
    lines: dict[tuple[str, str], list[Row]] = {}
    for row in _grid_rows(aggregates):
        if row.get("bytes_sent_mean"):
            lines.setdefault((row["strategy"], settings[row["setting"]]["loss"]), []).append(row)
    losses = list(dict.fromkeys(loss for _, loss in lines))
    several_losses = len(losses) > 1
    for (strategy, loss), members in lines.items():
        members.sort(key=lambda r: r["bytes_sent_mean"])
        axes.plot(
            [r["bytes_sent_mean"] / 1000 for r in members],
            [r["error_mean_px"] for r in members],
            lw=1.2,
            color=colours[strategy],
            marker="o",  # every point a cell's mean: the loss model tells the lines apart
            ms=4,
            ls=LINE_STYLES[losses.index(loss) % len(LINE_STYLES)],
            label=f"{strategy}, loss {loss}" if several_losses else strategy,
        )
    sent = [r["figures"]["bytes_sent"] / 1000 for r in points if r["figures"]["bytes_sent"] > 0]
    if sent and max(sent) > 20 * min(sent):
        axes.set_xscale("symlog", linthresh=1.0)  # log, but `none`'s 0 kB stays on the axis
    axes.set_xlabel("bytes the agents sent (kB: envelopes, headers, acks, resends)")
    _finish(axes, figure, path, title, empty=not points)


def plot_error_vs_time(
    path: Path, aggregates: Sequence[Row], settings: Mapping[str, Row], title: str
) -> None:
    """The team's mean position error as the mission goes (each agent's estimate every few
    steps, averaged over seeds): a line per rate x loss setting and strategy, a colour per
    strategy, a line style per setting."""
    figure, axes = plt.subplots(figsize=(9, 4.8), dpi=110)
    rows = [
        r
        for r in aggregates
        if r["kind"] in ("grid", "reference")
        and (r.get("error_over_time_mean") or {}).get("mission_s")
    ]
    colours = _colours([r["strategy"] for r in aggregates])
    tokens = list(dict.fromkeys(r["setting"] for r in rows if r["kind"] == "grid"))
    for row in rows:
        series = row["error_over_time_mean"]
        setting = settings[row["setting"]]
        if row["kind"] == "reference":
            link = "unlimited" if row["strategy"] == "full" else "reference"
            style: dict[str, Any] = {"ls": (0, (1, 3))}
        else:
            link = f"{number_text(setting['rate_bps'])} bit/s, loss {setting['loss']}"
            style = setting_style(tokens.index(row["setting"]))
        axes.plot(
            series["mission_s"],
            series["position_error_mean_px"],
            color=colours[row["strategy"]],
            **style,
            lw=1.2,
            label=f"{row['strategy']}, {link}",
        )
    axes.set_xlabel("mission time (s)")
    _finish(axes, figure, path, title, empty=not rows)
