"""``uwmap run`` (one mission, every process, evaluated) and ``uwmap experiment`` (the
seed's Table I: none, full and multi on the same mission)."""

from __future__ import annotations

import argparse
import json
import secrets
import shutil
from pathlib import Path

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.mission import Mission
from uwmap.common.viewer import add_viewer_args, viewer_from_args
from uwmap.launch.report import ERROR_HEADER, error_row
from uwmap.launch.results import evaluate_run
from uwmap.launch.run import default_out_dir, mission_for_strategy, run_processes

STRATEGIES = ("none", "full", "multi")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_args(parser)
    parser.add_argument("--strategy", choices=STRATEGIES, help="default: the mission's")
    parser.add_argument("--out", type=Path, metavar="DIR", help="default: runs/<time>-<strategy>")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    add_viewer_args(parser)
    parser.add_argument(
        "--no-recording",
        action="store_true",
        help="write no DIR/recording.rrd (with --viewer or --viewer-url: live only; "
        "else nothing is logged)",
    )


def run(args: argparse.Namespace) -> int:
    mission = mission_for_strategy(mission_from_args(args), args.strategy)
    out_dir = args.out or default_out_dir(mission.strategy.name)
    record = not (args.viewer_off or args.no_recording)
    live = not args.viewer_off and bool(args.viewer or args.viewer_url)
    viewer_args: list[str] = []
    if record or live:
        viewer_args = _start_recording(args, mission, out_dir, record=record)
    outcome = run_processes(
        mission,
        out_dir,
        viewer_args=viewer_args,
        recording_dir=out_dir if record else None,
        show_progress=not args.quiet,
    )
    recording = None
    if record:
        from uwmap.launch.recording import merge_recordings

        recording = merge_recordings(out_dir, remove_parts=True)
        if args.viewer_save:
            shutil.copyfile(recording, args.viewer_save)
    metrics = evaluate_run(mission, outcome)
    print(_summary_line(metrics))
    print(f"report: {out_dir / 'report.md'}")
    if recording is not None:
        print(f"recording: {recording} (uwmap view {out_dir})")
    return 0


def _start_recording(
    args: argparse.Namespace, mission: Mission, out_dir: Path, *, record: bool
) -> list[str]:
    """Send the blueprint (spawning the viewer if asked) and return the viewer flags
    every child gets: the run id and where a live viewer listens."""
    run_id = args.run_id or f"{out_dir.name}-{secrets.token_hex(3)}"
    url = args.viewer_url
    if args.viewer and url is None:
        from uwmap.common.viewer_rerun import DEFAULT_URL

        url = DEFAULT_URL  # the launcher spawns it; the children connect to it
    # the launcher's own part: the blueprint, in the run folder and to the live viewer
    own = argparse.Namespace(viewer=args.viewer, viewer_url=args.viewer_url, run_id=run_id)
    launcher = viewer_from_args(
        own, mission=mission.name, process="launch", recording_dir=out_dir if record else None
    )
    generated = mission.scene.kind == "generated"
    size = (mission.scene.width_px, mission.scene.height_px) if generated else None
    launcher.send_blueprint(mission.robot_ids, scene_size_px=size)
    launcher.close()
    return ["--run-id", run_id] + (["--viewer-url", url] if url else [])


def _summary_line(metrics: dict) -> str:
    position = metrics["position_error_px"]
    mean = "n/a" if position["mean"] is None else f"{position['mean']:.2f}"
    heading = metrics["heading_error_rad"]["mean"]
    heading_text = "n/a" if heading is None else f"{heading:.3f}"
    return (
        f"{metrics['strategy']}: mean position error {mean} px, heading {heading_text} rad, "
        f"{metrics['inter_robot_edges']} inter-robot edges, "
        f"{metrics['realtime_factor']:.1f}x real time"
    )


def add_experiment_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_args(parser)
    parser.add_argument("--out", type=Path, metavar="DIR", help="default: runs/<time>-experiment")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run_experiment(args: argparse.Namespace) -> int:
    base = mission_from_args(args)
    out_dir = args.out or default_out_dir("experiment")
    results = {}
    for strategy in STRATEGIES:
        mission = mission_for_strategy(base, strategy)
        outcome = run_processes(mission, out_dir / strategy, show_progress=not args.quiet)
        results[strategy] = evaluate_run(mission, outcome)
        print(_summary_line(results[strategy]))
    (out_dir / "experiment.json").write_text(json.dumps(results, indent=2) + "\n")
    table = [ERROR_HEADER, *(error_row(name, results[name]) for name in STRATEGIES)]
    full_link = results["full"]["link"]
    table += [
        "",
        f"Full Comms ran on an unlimited link and needed "
        f"{full_link.get('times_capacity_mean', float('nan')):.2f}x the channel capacity on "
        f"average ({full_link['over_capacity_steps']} steps over capacity); Multi-Robot stayed "
        f"within it on {results['multi']['link']['over_capacity_steps']} steps over.",
    ]
    (out_dir / "table.md").write_text("\n".join(table) + "\n")
    print(f"table: {out_dir / 'table.md'}")
    return 0
