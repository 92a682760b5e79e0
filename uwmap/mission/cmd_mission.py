"""``uwmap mission show [FILE] [--set key=value ...]``: print the resolved mission."""

from __future__ import annotations

import argparse

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.errors import exit_codes_epilog
from uwmap.mission.loading import mission_to_toml

EPILOG = exit_codes_epilog({0: "the mission is valid (printed)", 2: None})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    show = actions.add_parser(
        "show",
        help="print the mission as it would be used (TOML)",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_mission_args(show, positional=True)


def run(args: argparse.Namespace) -> int:
    print(mission_to_toml(mission_from_args(args)), end="")
    return 0
