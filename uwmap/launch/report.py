"""``report.md``: the run's figures beside the seed paper's, for a person to read."""

from __future__ import annotations

from pathlib import Path

from uwmap.mission.model import Mission

# Table I of the seed paper (4 robots, 4800 bit/s): mean, std (px), mean heading (rad)
SEED_TABLE = {
    "full": (15.91, 8.85, 0.565),
    "multi": (13.52, 7.70, 0.509),
    "none": (28.94, 20.99, 1.322),
}
STRATEGY_NAMES = {
    "full": "Full Comms",
    "multi": "Multi-Robot (Algorithm 1)",
    "none": "No Comms",
    "gain": "Information gain",
}


def _number(value: float | None, digits: int = 2) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _triple(values: tuple) -> str:
    return " | ".join(_number(v, 3 if i == 2 else 2) for i, v in enumerate(values))


def error_row(name: str, metrics: dict) -> str:
    seed = SEED_TABLE.get(name)
    ours = (
        metrics["position_error_px"]["mean"],
        metrics["position_error_px"]["std"],
        metrics["heading_error_rad"]["mean"],
    )
    seed_text = (
        " | ".join(_number(v, 3 if i == 2 else 2) for i, v in enumerate(seed))
        if seed
        else ("n/a | n/a | n/a")
    )
    ours_text = " | ".join(_number(v, 3 if i == 2 else 2) for i, v in enumerate(ours))
    return f"| {STRATEGY_NAMES.get(name, name)} | {ours_text} | {seed_text} |"


ERROR_HEADER = (
    "| strategy | mean pos. error (px) | std (px) | mean heading error (rad) "
    "| seed mean (px) | seed std (px) | seed heading (rad) |\n"
    "|---|---|---|---|---|---|---|"
)


def write_report(path: Path, mission: Mission, metrics: dict) -> None:
    link = metrics["link"]
    lines = [
        f"# Run report: mission `{mission.name}`, strategy `{metrics['strategy']}`",
        "",
        f"{metrics['robots']} robots, {metrics['frames']} frames, {metrics['steps']} steps; "
        f"link {mission.link.rate_bps:g} bit/s per channel ({mission.link.topology}, "
        f"{mission.link.duplex}-duplex{', unlimited' if link.get('unlimited') else ''}).",
        "",
        "## Map accuracy (mean over robots of each robot's final map)",
        "",
        ERROR_HEADER,
        error_row(metrics["strategy"], metrics),
        "",
        "| robot | vertices held | mean (px) | std (px) | heading (rad) |",
        "|---|---|---|---|---|",
    ]
    for robot, errors in metrics["per_robot"].items():
        lines.append(
            f"| {robot} | {errors['vertices']} | {_number(errors['position_mean_px'])} | "
            f"{_number(errors['position_std_px'])} | {_number(errors['heading_mean_rad'], 3)} |"
        )
    for robot in metrics.get("robots_without_outputs", []):
        lines.append(f"| {robot} | its agent left no outputs (it exited early) | - | - | - |")
    lines += _robot_warnings(metrics)
    lines += [
        "",
        "## Exchange",
        "",
        f"- inter-robot edges: {metrics['inter_robot_edges']}{_false_edges(metrics)}",
        f"- bytes the agents sent: {metrics['bytes_sent']} (headers, acks and resends in; "
        f"{_number(metrics['inter_robot_edges_per_kb'], 3)} inter-robot edges per kB)",
        f"- images sent: {metrics['images_sent']}, of which produced an edge: "
        f"{metrics.get('images_sent_useful', 'n/a')}; receptions that produced an edge: "
        f"{metrics['images_useful']}",
        f"- bytes per channel per step: mean {_number(link['mean_bytes_per_channel_step'], 1)}, "
        f"max {link['max_bytes_per_channel_step']}, capacity "
        f"{_number(link['capacity_bytes_per_channel_step'], 1)}; steps over capacity: "
        f"{link['over_capacity_steps']}",
        f"- wall time {metrics['wall_s']:.1f} s for {metrics['mission_s']:.0f} mission s "
        f"({_number(metrics['realtime_factor'], 1)}x real time)",
        "",
        "![position error per vertex](errors.png)",
        "",
        "![bytes per channel per step](bandwidth.png)",
        "",
        "![photomosaics](mosaic.png)",
        "",
    ]
    path.write_text("\n".join(lines), encoding="utf-8")


BRIDGED_WARNING_SHARE = 0.5  # of a robot's own steps bridged: its chain is mostly guessed


def _warned_robots(metrics: dict) -> tuple[list[str], list[str]]:
    """The robots whose own steps were mostly bridged (registration trusted too few of
    them: too little overlap or texture, so the chain is guessed), and those that missed
    frames."""
    bridged = [r for r, share in metrics.get("bridged_share", {}).items()
               if share is not None and share > BRIDGED_WARNING_SHARE]  # fmt: skip
    missed = [r for r, n in metrics.get("frames_missed", {}).items() if n]
    return bridged, missed


def _robot_warnings(metrics: dict) -> list[str]:
    """The report's line for each robot ``_warned_robots`` names."""
    bridged, missed = _warned_robots(metrics)
    lines = [
        f"- **robot {r}: {metrics['bridged_share'][r]:.0%} of its own steps bridged** (no "
        "registration trusted, the motion guessed): too little overlap or texture between "
        "its frames (the camera's frame_px, the path's speed, the scene)"
        for r in bridged
    ] + [
        f"- **robot {r} missed {metrics['frames_missed'][r]} of its frames** (its agent fell "
        "behind the clock: in realtime, a lower clock.realtime_speedup)"
        for r in missed
    ]
    return ["", "Warnings:", "", *lines] if lines else []


def _false_edges(metrics: dict) -> str:
    false = metrics.get("false_inter_robot_edges")
    if not false:
        return ""
    limits = sorted(set(false["threshold_px"].values()))
    limit = "/".join(_number(px, 1) for px in limits) or "n/a"
    return f", {false['count']} of {false['total']} false (off the truth by > {limit} px)"


def _robots(ids: list[str]) -> str:
    return ("robot " if len(ids) == 1 else "robots ") + ", ".join(ids)


def summary_line(metrics: dict) -> str:
    """One line of a run's figures, as ``uwmap run`` and ``uwmap experiment`` print them."""
    position = metrics["position_error_px"]
    mean = "n/a" if position["mean"] is None else f"{position['mean']:.2f}"
    heading = metrics["heading_error_rad"]["mean"]
    heading_text = "n/a" if heading is None else f"{heading:.3f}"
    bridged, missed = _warned_robots(metrics)
    warning = "".join(
        f"; {_robots(robots)} {what} (see the report)"
        for robots, what in ((bridged, "bridged most steps"), (missed, "missed frames"))
        if robots
    )
    return (
        f"{metrics['strategy']}: mean position error {mean} px, heading {heading_text} rad, "
        f"{metrics['inter_robot_edges']} inter-robot edges, "
        f"{metrics['realtime_factor']:.1f}x real time{warning}"
    )
