"""Command-line flags that every process shares: the mission, its overrides, Zenoh's.

Only argparse and the mission model here: a command's flags parse without Zenoh.
"""

from __future__ import annotations

import argparse

from uwmap.common.connection import add_connection_args, connection_from_args
from uwmap.mission.loading import load_mission
from uwmap.mission.model import Mission

__all__ = [
    "add_connection_args",
    "add_mission_args",
    "connection_from_args",
    "mission_from_args",
]


def add_mission_args(parser: argparse.ArgumentParser, *, positional: bool = False) -> None:
    """``--mission FILE`` (or a positional FILE) and repeatable ``--set key.path=value``."""
    if positional:
        parser.add_argument("mission", nargs="?", metavar="FILE", help="mission file (TOML)")
    else:
        parser.add_argument(
            "--mission",
            metavar="FILE|NAME",
            help="mission file, or the name of a built-in mission (default: paper)",
        )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one mission value, e.g. link.rate_bps=2400 (repeatable)",
    )


def mission_from_args(args: argparse.Namespace) -> Mission:
    """The mission named on the command line, with its overrides applied."""
    return load_mission(args.mission, args.overrides)
