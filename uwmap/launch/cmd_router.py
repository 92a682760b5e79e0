"""``uwmap router [--listen ENDPOINT]``: a Zenoh router, the meeting point of processes on
hosts that cannot find each other by multicast (other subnets, containers, namespaces) or
of many robots, where a full mesh of peer links costs more than one star.

Every other process then joins with ``--connect tcp/<router host>:7447``. It runs until
SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging

from uwmap.common.errors import exit_codes_epilog

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"  # Zenoh's own default router port, on every interface

EPILOG = exit_codes_epilog({0: "stopped by SIGINT or SIGTERM", 2: None})

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default: {DEFAULT_LISTEN})",
    )
    parser.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another router to join, e.g. tcp/10.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="do not answer or send UDP multicast scouting",
    )
    parser.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="any other Zenoh setting: a configuration path and a JSON5 value (repeatable)",
    )


def run(args: argparse.Namespace) -> int:
    from uwmap.common.connection import ConnectionOptions, parse_cfg
    from uwmap.common.session import open_session, stop_on_signals

    options = ConnectionOptions(
        mode="router",
        connect=tuple(args.connect),
        listen=tuple(args.listen) or (DEFAULT_LISTEN,),
        multicast_scouting=not args.no_multicast_scouting,
        config=tuple(parse_cfg(item) for item in args.cfg),
    )
    stop = stop_on_signals()
    with open_session(options) as session:
        endpoints = ", ".join(options.listen)
        print(f"uwmap router {session.info.zid()}: listening on {endpoints}", flush=True)
        while not stop.wait(1.0):
            pass
    log.info("stopped")
    return 0
