"""``uwmap source --mission FILE [--out DIR]``: the world process (scene, paths, camera,
mission clock)."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwmap.common.cli_args import (
    add_connection_args,
    add_mission_args,
    connection_from_args,
    mission_from_args,
)
from uwmap.common.errors import EXIT_TIMEOUT, exit_codes_epilog
from uwmap.viewer.flags import add_viewer_args, viewer_from_args

EPILOG = exit_codes_epilog(
    {
        0: "the mission ended (final tick sent), or SIGINT/SIGTERM (final tick sent)",
        1: None,
        2: None,
        EXIT_TIMEOUT: "a process it waits for did not come up, or (lockstep) an agent did "
        "not report a step done in time; the final tick is sent once the clock started",
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The mission, its overrides and the shared Zenoh flags."""
    add_mission_args(parser)
    parser.add_argument(
        "--wait-for",
        metavar="NAMES",
        default=None,
        help="comma-separated processes to wait for before step 0 "
        "(default: every agent/<robot> and shaper; '' waits for none)",
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        type=Path,
        help="run folder: write the mission, the truth and the clock's summary there, "
        "so that `uwmap report DIR` can evaluate the run",
    )
    add_connection_args(parser)
    add_viewer_args(parser)


def run(args: argparse.Namespace) -> int:
    """Run the source until the mission's end."""
    from uwmap.mosaic_source.process import main  # zenoh and numpy only when it runs

    participants = None
    if args.wait_for is not None:
        participants = [name.strip() for name in args.wait_for.split(",") if name.strip()]
    mission = mission_from_args(args)
    viewer = viewer_from_args(args, mission=mission.name, process="source", recording_dir=None)
    try:
        return main(
            mission,
            connection_from_args(args),
            participants=participants,
            viewer=viewer,
            out_dir=args.out,
        )
    finally:
        viewer.close()
