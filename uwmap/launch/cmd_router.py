"""``uwmap router [--listen ENDPOINT] [--access DIR --mission M]``: a Zenoh router, the
meeting point of processes on hosts that cannot find each other by multicast (other
subnets, containers, namespaces) or of many robots, where a full mesh of peer links costs
more than one star.

Every other process then joins with ``--connect tcp/<router host>:7447``. It runs until
SIGINT or SIGTERM. With ``--access DIR`` it enforces the mission's access control
(``common/access.py``): it writes a credentials file per process into DIR (keeping those
already there), refuses anyone without one and lets each process say only its own part;
the processes then join as clients with ``--zenoh-config DIR/<user>.json5``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.connection import add_connection_args, connection_from_args
from uwmap.common.errors import exit_codes_epilog

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"  # Zenoh's own default router port, on every interface

EPILOG = exit_codes_epilog({0: "stopped by SIGINT or SIGTERM", 2: None})

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The shared Zenoh flags but ``--mode``: ``--listen`` (default ``DEFAULT_LISTEN``),
    ``--connect`` another router, ``--no-multicast-scouting``, ``--cfg``; ``--access DIR``
    with the mission's flags."""
    add_connection_args(parser, mode=False)
    group = parser.add_argument_group("access control")
    group.add_argument(
        "--access",
        type=Path,
        metavar="DIR",
        help="enforce the mission's access control: credentials per process in DIR "
        "(made if missing, mode 0600), the others refused (docs/deployment.md)",
    )
    add_mission_args(group)
    parser.description = f"{parser.description}; it listens on {DEFAULT_LISTEN} unless told"


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from uwmap.common.session import open_session, stop_on_signals

    options = connection_from_args(args, mode="router")
    if not options.listen:
        options = dataclasses.replace(options, listen=(DEFAULT_LISTEN,))
    if args.access is not None:
        from uwmap.common.access import prepare_access
        from uwmap.common.keys import MissionKeys

        mission = mission_from_args(args)
        access = prepare_access(
            args.access, MissionKeys(mission.name), mission.robot_ids, keep_existing=True
        )
        options = dataclasses.replace(options, config=(*access.router_settings(), *options.config))
        files = ", ".join(access.credentials(user).name for user in access.users)
        print(f"uwmap router: access control of mission {mission.name}: {files} in {args.access}")
    stop = stop_on_signals()
    with open_session(options) as session:
        endpoints = ", ".join(options.listen)
        print(f"uwmap router {session.info.zid()}: listening on {endpoints}", flush=True)
        while not stop.wait(1.0):
            pass
    log.info("stopped")
    return 0
