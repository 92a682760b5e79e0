"""``uwmap shaper --mission FILE [--out DIR]``: the acoustic channel as its own process."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwmap.common.cli_args import (
    add_connection_args,
    add_mission_args,
    connection_from_args,
    mission_from_args,
)
from uwmap.common.errors import EXIT_SOURCE_GONE, exit_codes_epilog
from uwmap.viewer.flags import add_viewer_args, viewer_from_args

EPILOG = exit_codes_epilog(
    {
        0: "the mission ended (final tick), or SIGINT/SIGTERM; accounting written",
        1: None,
        2: None,
        EXIT_SOURCE_GONE: "the source went away without its final tick; accounting written",
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_args(parser)
    parser.add_argument(
        "--out",
        metavar="DIR",
        type=Path,
        help="run folder: write link_stats.jsonl and link_totals.json there at the end",
    )
    add_connection_args(parser)
    add_viewer_args(parser)


def run(args: argparse.Namespace) -> int:
    from uwmap.link_shaper.process import main  # Zenoh is imported only when it runs

    mission = mission_from_args(args)
    viewer = viewer_from_args(args, mission=mission.name, process="shaper", recording_dir=None)
    try:
        return main(mission, connection_from_args(args), args.out, viewer=viewer)
    finally:
        viewer.close()
