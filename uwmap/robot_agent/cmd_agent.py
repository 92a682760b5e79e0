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
from uwmap.common.errors import EXIT_INTERRUPTED, EXIT_SOURCE_GONE, exit_codes_epilog
from uwmap.viewer.flags import add_viewer_args, viewer_from_args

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
    parser.add_argument("--robot", type=int, required=True, metavar="N", help="robot id")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("."),
        metavar="DIR",
        help="run folder; the agent writes into DIR/robot_N/ (default: .)",
    )
    add_connection_args(parser)
    add_viewer_args(parser)


def run(args: argparse.Namespace) -> int:
    """Run the agent until the mission ends, logging its live map if asked."""
    from uwmap.robot_agent.process import main  # heavy imports (gtsam, cv2) only when run

    mission = mission_from_args(args)
    # the launcher names each part file (--viewer-save); by hand, nothing unless asked
    viewer = viewer_from_args(
        args, mission=mission.name, process=f"agent_{args.robot}", recording_dir=None
    )
    try:
        return main(mission, args.robot, args.out, connection_from_args(args), viewer=viewer)
    finally:
        viewer.close()  # the .rrd gets its footer even if the agent fails
