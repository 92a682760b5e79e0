"""The Zenoh connection flags every process takes (no Zenoh import: parsing stays quick).

Modelled on zenoh-python's examples ``common.py``: the same ``--mode``, ``--connect``,
``--listen`` and ``--cfg`` flags everywhere, so any process can be started by hand on any
host. ``--zenoh-config FILE`` starts from a Zenoh configuration file (the credentials of
``common/access.py``: a password stays off the command line). ``session.open_session``
turns the options into a Zenoh session.
"""

from __future__ import annotations

import argparse
import socket
from dataclasses import dataclass
from typing import Literal

from uwmap.common.errors import UsageError

ZenohMode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class ConnectionOptions:
    """How a process joins the Zenoh network. ``config`` holds extra Zenoh configuration
    as (key path, JSON5 value) pairs, applied last (``--cfg KEY:VALUE``); ``config_file``
    is a Zenoh configuration file the rest is applied to (``--zenoh-config FILE``)."""

    mode: ZenohMode = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = True
    config: tuple[tuple[str, str], ...] = ()
    config_file: str | None = None

    def to_args(self) -> list[str]:
        """The command-line flags that reproduce these options (for spawning children)."""
        args = ["--mode", self.mode]
        for endpoint in self.connect:
            args += ["--connect", endpoint]
        for endpoint in self.listen:
            args += ["--listen", endpoint]
        if not self.multicast_scouting:
            args.append("--no-multicast-scouting")
        for key, value in self.config:
            args += ["--cfg", f"{key}:{value}"]
        if self.config_file is not None:
            args += ["--zenoh-config", self.config_file]
        return args


def add_connection_args(parser: argparse.ArgumentParser, *, mode: bool = True) -> None:
    """Add the shared Zenoh flags to ``parser`` (``mode=False``: no ``--mode``, for a
    command that has only one, as ``uwmap router``)."""
    group = parser.add_argument_group("zenoh")
    if mode:
        group.add_argument("--mode", choices=["peer", "client", "router"], default="peer")
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="do not discover peers by UDP multicast (use with fixed endpoints)",
    )
    group.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="any other Zenoh setting: a configuration path and a JSON5 value, e.g. "
        "transport/unicast/max_links:2 (repeatable)",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a Zenoh configuration file (JSON5) the other flags are applied to, e.g. the "
        "credentials file `uwmap router --access DIR` writes for this process",
    )


def parse_cfg(item: str) -> tuple[str, str]:
    """``KEY:VALUE`` as zenoh's own tools take it: split at the first colon."""
    key, sep, value = item.partition(":")
    if not sep or not key.strip() or not value.strip():
        raise UsageError(f"--cfg {item!r}: expected KEY:VALUE, e.g. transport/unicast/max_links:2")
    return key.strip(), value.strip()


def connection_from_args(
    args: argparse.Namespace, *, mode: ZenohMode | None = None
) -> ConnectionOptions:
    """The connection options given on the command line (``mode``: instead of ``--mode``)."""
    return ConnectionOptions(
        mode=mode or args.mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        multicast_scouting=not args.no_multicast_scouting,
        config=tuple(parse_cfg(item) for item in args.cfg),
        config_file=args.zenoh_config,
    )


def free_tcp_port() -> int:
    """A TCP port on loopback that nothing listens on right now (for a private router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])
