"""``uwmap router [--listen ENDPOINT]``: a Zenoh router, the meeting point of processes on
hosts that cannot find each other by multicast (other subnets, containers, namespaces) or
of many robots, where a full mesh of peer links costs more than one star.

Every other process then joins with ``--connect tcp/<router host>:7447``. It runs until
SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging

from uwmap.common.connection import add_connection_args, connection_from_args
from uwmap.common.errors import exit_codes_epilog

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"  # Zenoh's own default router port, on every interface

EPILOG = exit_codes_epilog({0: "stopped by SIGINT or SIGTERM", 2: None})

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The shared Zenoh flags but ``--mode``: ``--listen`` (default ``DEFAULT_LISTEN``),
    ``--connect`` another router, ``--no-multicast-scouting``, ``--cfg``."""
    add_connection_args(parser, mode=False)
    parser.description = f"{parser.description}; it listens on {DEFAULT_LISTEN} unless told"


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from uwmap.common.session import open_session, stop_on_signals

    options = connection_from_args(args, mode="router")
    if not options.listen:
        options = dataclasses.replace(options, listen=(DEFAULT_LISTEN,))
    stop = stop_on_signals()
    with open_session(options) as session:
        endpoints = ", ".join(options.listen)
        print(f"uwmap router {session.info.zid()}: listening on {endpoints}", flush=True)
        while not stop.wait(1.0):
            pass
    log.info("stopped")
    return 0
