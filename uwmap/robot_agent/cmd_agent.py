"""``uwmap agent --mission FILE --robot N --out DIR``: one robot of a mission."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwmap.common.cli_args import (
    add_connection_args,
    add_mission_args,
    connection_from_args,
    mission_from_args,
)
from uwmap.common.errors import (
    EXIT_INTERRUPTED,
    EXIT_SOURCE_GONE,
    UsageError,
    exit_codes_epilog,
)
from uwmap.viewer.flags import add_viewer_args, viewer_from_args
from uwmap.viewer.protocol import Viewer

EPILOG = exit_codes_epilog(
    {
        0: "the mission ended (final tick); outputs written",
        1: None,
        2: None,
        EXIT_SOURCE_GONE: None,
        EXIT_INTERRUPTED: "interrupted (SIGINT/SIGTERM); outputs written so far",
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The agent's flags: the mission, which robot, where to write, and Zenoh's."""
    add_mission_args(parser)
    parser.add_argument(
        "--robot",
        type=_robot_arg,
        required=True,
        metavar="N|auto",
        help="robot id, or auto: the first robot of the mission no other agent runs "
        "(for identical containers, e.g. docker compose's scale)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("."),
        metavar="DIR",
        help="run folder; the agent writes into DIR/robot_N/ (default: .)",
    )
    parser.add_argument(
        "--fresh",
        action="store_true",
        help="start from nothing: set the robot's input log aside (DIR/robot_N/input.log) "
        "instead of resuming from it, as the same command does after a crash",
    )
    add_connection_args(parser)
    add_viewer_args(parser)


def run(args: argparse.Namespace) -> int:
    """Run the agent until the mission ends, logging its live map if asked."""
    from uwmap.robot_agent.process import main  # heavy imports (gtsam, cv2) only when run

    mission = mission_from_args(args)
    robot = None if args.robot == "auto" else args.robot
    if robot is not None and robot not in mission.robot_ids:
        listed = ", ".join(map(str, mission.robot_ids))
        raise UsageError(f"--robot {robot}: mission {mission.name!r} has robots {listed}")
    made: list[Viewer] = []

    def viewer_for(robot: int) -> Viewer:
        from uwmap.common.logs import set_log_label

        set_log_label(f"agent {robot}")
        # the launcher gives the folder of the part files (--viewer-save-dir); by hand, none
        made.append(
            viewer_from_args(
                args,
                mission=mission.name,
                process=f"agent_{robot}",
                recording_dir=args.viewer_save_dir,
            )
        )
        return made[-1]

    try:
        connection = connection_from_args(args)
        return main(mission, robot, args.out, connection, viewer=viewer_for, fresh=args.fresh)
    finally:
        for viewer in made:
            viewer.close()  # the .rrd gets its footer even if the agent fails


def _robot_arg(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a robot id or auto, got {text!r}") from None
