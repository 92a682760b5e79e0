"""``uwmap run``: one mission, every process, evaluated, with a report."""

from __future__ import annotations

import argparse
import secrets
import shutil
from pathlib import Path

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.errors import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_TIMEOUT, exit_codes_epilog
from uwmap.common.run_layout import report_file
from uwmap.mission.model import STRATEGY_NAMES, Mission
from uwmap.viewer.flags import add_viewer_args, viewer_from_args
from uwmap.viewer.recording import DEFAULT_URL

EPILOG = exit_codes_epilog(
    {
        0: "the mission ran to its end; DIR holds the report",
        EXIT_FAILURE: "a process of the mission failed (its last log lines are shown)",
        2: None,
        EXIT_TIMEOUT: "the processes did not come up or finish in time",
        EXIT_INTERRUPTED: None,
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_args(parser)
    parser.add_argument("--strategy", choices=STRATEGY_NAMES, help="default: the mission's")
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="run folder (default: the mission's output.dir, else runs/<time>-<strategy>)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument(
        "--no-access-control",
        action="store_true",
        help="let every child say anything (peers, no credentials): by default each "
        "authenticates and may publish only its own keys (docs/deployment.md)",
    )
    parser.add_argument(
        "--agent-restart-delay",
        type=float,
        default=1.0,
        metavar="S",
        help="wall seconds before a dead agent is started again with the same command "
        "(it resumes from its input log; default: 1)",
    )
    parser.add_argument(
        "--agent-restarts",
        type=int,
        default=3,
        metavar="N",
        help="how often a dead agent is started again (default: 3; 0: never); after that "
        "the mission goes on without it and the report names its robot",
    )
    add_viewer_args(parser)
    parser.add_argument(
        "--no-recording",
        action="store_true",
        help="write no DIR/recording.rrd (with --viewer or --viewer-url: live only; "
        "else nothing is logged)",
    )


def run(args: argparse.Namespace) -> int:
    from uwmap.launch.children import interrupt_on_sigterm
    from uwmap.launch.report import summary_line
    from uwmap.launch.results import evaluate_run
    from uwmap.launch.run import mission_for_strategy, out_dir_for, run_processes

    interrupt_on_sigterm()
    mission = mission_for_strategy(mission_from_args(args), args.strategy)
    out_dir = out_dir_for(mission, args.out, label=mission.strategy.name)
    record = not (args.viewer_off or args.no_recording)
    live = not args.viewer_off and bool(args.viewer or args.viewer_url)
    viewer_args: list[str] = []
    if record or live:
        viewer_args = _start_recording(args, mission, out_dir, record=record)
    run_processes(
        mission,
        out_dir,
        viewer_args=viewer_args,
        recording_dir=out_dir if record else None,
        show_progress=not args.quiet,
        access_control=not args.no_access_control,
        restart_delay_s=args.agent_restart_delay,
        agent_restarts=max(args.agent_restarts, 0),
    )
    recording = None
    if record:
        from uwmap.launch.recording import merge_recordings

        recording = merge_recordings(out_dir, remove_parts=True)
        if args.viewer_save:
            shutil.copyfile(recording, args.viewer_save)
    metrics = evaluate_run(mission, out_dir)
    print(summary_line(metrics))
    if metrics["robots_without_outputs"]:
        robots = ", ".join(str(r) for r in metrics["robots_without_outputs"])
        print(f"without robot {robots}: its agent exited early and left no outputs")
    print(f"report: {report_file(out_dir)}")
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
