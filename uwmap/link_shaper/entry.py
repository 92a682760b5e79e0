"""``uwmap shaper --mission FILE [--out DIR]``: the acoustic channel as its own process."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from uwmap.common.cli_args import (
    add_connection_args,
    add_mission_args,
    connection_from_args,
    mission_from_args,
)
from uwmap.common.viewer import add_viewer_args, viewer_from_args

EPILOG = """exit codes:
  0  the mission ended (final tick), or SIGINT/SIGTERM; accounting written
  2  a bad argument or mission
  3  the source went away without its final tick; accounting written so far"""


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

    logging.basicConfig(format="uwmap shaper: %(levelname)s: %(message)s", level=logging.INFO)
    mission = mission_from_args(args)
    viewer = viewer_from_args(args, mission=mission.name, process="shaper", recording_dir=None)
    try:
        return main(mission, connection_from_args(args), args.out, viewer=viewer)
    finally:
        viewer.close()
