"""Turn a finished run folder into metrics.json, report.md and the pictures."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from uwmap.common.errors import UwmapError
from uwmap.common.g2o import read_g2o_edges
from uwmap.common.run_layout import (
    BANDWIDTH_PLOT,
    COUNTERS_FILE,
    ERRORS_PLOT,
    ESTIMATE_HISTORY_FILE,
    GRAPH_FILE,
    METRICS_FILE,
    MOSAIC_FILE,
    report_file,
    robot_dir,
    trajectory_file,
)
from uwmap.common.tum import read_vertex_poses
from uwmap.launch.evaluation import (
    MapErrors,
    Poses,
    false_inter_robot_edges,
    map_errors,
    own_drift_percent,
    team_errors,
    team_errors_over_time,
    vertex_errors,
)
from uwmap.launch.link_summary import load_link_table
from uwmap.launch.mosaic_sheet import compose_mosaics
from uwmap.launch.plots import plot_bandwidth, plot_errors
from uwmap.launch.report import write_report
from uwmap.mission.model import Mission
from uwmap.mosaic_source.truth_log import read_clock, read_truth


def load_map(out_dir: Path, holder: int, mission: Mission) -> tuple[Poses, dict]:
    """Robot ``holder``'s final map: every vertex it holds, keyed (owner, vertex), and
    the mission time of each."""
    folder = robot_dir(out_dir, holder)
    files = {o: trajectory_file(folder, o) for o in mission.robot_ids}
    files = {owner: path for owner, path in files.items() if path.exists()}
    if not files:
        raise UwmapError(f"{folder}: agent {holder} wrote no trajectories")
    starts = {robot.id: robot.path.start_step for robot in mission.robots}
    return read_vertex_poses(files, starts, mission.clock.step_s)


def load_counters(out_dir: Path, robot: int) -> dict:
    path = robot_dir(out_dir, robot) / COUNTERS_FILE
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UwmapError(f"{path}: cannot read the agent's counters: {exc}") from None


def load_history(out_dir: Path, robot: int) -> dict[str, np.ndarray] | None:
    """Agent ``robot``'s snapshots of its estimates, None if it wrote none."""
    path = robot_dir(out_dir, robot) / ESTIMATE_HISTORY_FILE
    if not path.exists():
        return None
    try:
        with np.load(path) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, KeyError) as exc:
        raise UwmapError(f"{path}: cannot read the agent's estimates: {exc}") from None


def footprints_px(mission: Mission) -> dict[int, float]:
    """Each robot's footprint on the floor, in scene pixels (frame size x altitude)."""
    return {r.id: mission.camera.frame_px * r.path.altitude for r in mission.robots}


def bytes_figures(counters: dict[int, dict], inter_robot_edges: int) -> dict:
    """What the agents handed the link: every envelope, its header, acknowledgements and
    segments sent again included (the outbox's ``bytes_sent``; ``recovery_bytes`` is a part
    of it, not more), and the inter-robot edges found per 1000 of those bytes."""
    sent = sum(c.get("bytes_sent", 0) for c in counters.values())
    return {
        "bytes_sent": sent,
        "bytes_sent_by_robot": {str(r): c.get("bytes_sent", 0) for r, c in counters.items()},
        "inter_robot_edges_per_kb": inter_robot_edges / (sent / 1000) if sent else None,
    }


def graph_completeness(counters: dict[int, dict]) -> dict[str, float | None]:
    """The smallest share, over robots, of the edges the team made that a robot holds, when
    the last frame was taken and at the end. A robot holds its own edges and those each
    peer knows it has: the distinct edges of the messages it acknowledged whole, a composed
    odometry Update holding the edges it composes. None where no robot made an edge."""
    out: dict[str, float | None] = {}
    moments = (("at_last_frame", "graph_at_last_frame"), ("after_drain", "graph_at_end"))
    for moment, key in moments:
        held = {str(robot): c.get(key) for robot, c in counters.items()}
        if any(h is None or "edges_confirmed_by" not in h for h in held.values()):
            out[moment] = None
            continue
        made = sum(h["edges_created"] for h in held.values())
        if not made:
            out[moment] = None
            continue
        out[moment] = min(
            min(1.0, (own["edges_created"] + _told(held, robot)) / made)
            for robot, own in held.items()
        )
    return out


def _told(held: dict[str, dict], robot: str) -> int:
    """Edges the peers know ``robot`` holds of theirs."""
    return sum(h["edges_confirmed_by"].get(robot, 0) for r, h in held.items() if r != robot)


def _bridged_share(counters: dict) -> float | None:
    """Of a robot's own steps, the share bridged (no registration trusted: the motion is
    guessed); None before two frames."""
    steps = counters.get("frames", 0) - 1
    return None if steps < 1 else min(1.0, counters.get("bridge_edges", 0) / steps)


def evaluate_run(mission: Mission, out_dir: Path) -> dict:
    """Evaluate every robot's final map in the run folder ``out_dir`` against the truth
    the source wrote there, and write the run's metrics, report and pictures. The same
    for a ``uwmap run`` and for processes started by hand (``uwmap report DIR``). A robot
    whose agent left no outputs (it died for good, in either team) is named in
    ``robots_without_outputs`` and left out of the figures; none at all is an error."""
    out_dir = Path(out_dir)
    clock = read_clock(out_dir)
    truth = read_truth(out_dir, mission)
    maps: dict[int, MapErrors] = {}
    errors_over_time = {}
    drift: dict[str, float | None] = {}
    missing = [r for r in mission.robot_ids if not (robot_dir(out_dir, r) / COUNTERS_FILE).exists()]
    present = [r for r in mission.robot_ids if r not in missing]
    if not present:
        raise UwmapError(f"{out_dir}: no agent wrote its outputs")
    for robot in present:
        estimate, times = load_map(out_dir, robot, mission)
        maps[robot] = map_errors(estimate, truth)
        drift[str(robot)] = own_drift_percent(estimate, truth, robot)
        keys, errors = vertex_errors(estimate, truth)
        errors_over_time[robot] = (np.array([times[k] for k in keys]), errors[:, 0])
    counters = {robot: load_counters(out_dir, robot) for robot in present}
    link = load_link_table(out_dir)
    graphs = [read_g2o_edges(robot_dir(out_dir, r) / GRAPH_FILE) for r in present]
    histories = {r: h for r in present if (h := load_history(out_dir, r)) is not None}
    inter_robot = sum(c.get("inter_robot_edges_found", 0) for c in counters.values())
    published = Counter(owner for owner, _ in truth)  # frames the source published, per robot
    metrics = {
        "strategy": mission.strategy.name,
        "robots": len(mission.robots),
        "frames": len(truth),
        "robots_without_outputs": missing,
        "steps": clock["steps"],
        **team_errors(maps),
        "own_drift_percent": {
            "mean": _mean_of_known(drift.values()),
            "per_robot": drift,
        },
        "inter_robot_edges": inter_robot,
        "false_inter_robot_edges": false_inter_robot_edges(graphs, truth, footprints_px(mission)),
        **bytes_figures(counters, inter_robot),
        # what the channels carried: fragments, per-frame overhead, every hop
        "link_airtime_bytes": int(link.sent_bytes.sum()),
        "images_sent": sum(c.get("images_sent", 0) for c in counters.values()),
        # receptions that produced an edge (on a shared channel one image is heard by all)
        "images_useful": sum(c.get("images_useful", 0) for c in counters.values()),
        # images sent, each counted once, that some inter-robot edge uses
        "images_sent_useful": sum(c.get("images_sent_useful", 0) for c in counters.values()),
        "graph_completeness": graph_completeness(counters),
        "recovery_bytes": sum(c.get("recovery_bytes", 0) for c in counters.values()),
        "resent_msgs": sum(c.get("resent_msgs", 0) for c in counters.values()),
        "vertices_held": {str(r): c.get("vertices_held") for r, c in counters.items()},
        "link": link.summary(),
        "wall_s": clock.get("wall_s"),
        "mission_s": clock.get("mission_s"),
        "realtime_factor": _ratio(clock.get("mission_s"), clock.get("wall_s")),
        "mission_ended": clock.get("ended"),
        "error_over_time": team_errors_over_time(histories, truth, mission.clock.step_s),
        "per_robot": {str(robot): maps[robot].as_dict() for robot in present},
        "bridged_share": {str(r): _bridged_share(c) for r, c in counters.items()},
        # frames the source published that the agent never took (realtime: it fell behind)
        "frames_missed": {
            str(r): max(0, published[r] - c.get("frames", 0)) for r, c in counters.items()
        },
    }
    (out_dir / METRICS_FILE).write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    title = f"{mission.name}, strategy {mission.strategy.name}"
    plot_errors(out_dir / ERRORS_PLOT, errors_over_time, title)
    plot_bandwidth(out_dir / BANDWIDTH_PLOT, link, title)
    compose_mosaics(out_dir / MOSAIC_FILE, [robot_dir(out_dir, r) for r in present])
    write_report(report_file(out_dir), mission, metrics)
    return metrics


def _mean_of_known(values) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


def _ratio(numerator: float | None, denominator: float | None) -> float | None:
    if not numerator or not denominator or denominator <= 0:
        return None
    return numerator / denominator
