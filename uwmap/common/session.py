"""The Zenoh connection flags every process takes, and the session they open.

Modelled on zenoh-python's examples ``common.py``: the same ``--mode``, ``--connect``
and ``--listen`` flags everywhere, so any process can be started by hand on any host.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import threading
from dataclasses import dataclass, field
from typing import Literal

import zenoh

ZenohMode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class ConnectionOptions:
    """How a process joins the Zenoh network."""

    mode: ZenohMode = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = True
    extra_json5: dict[str, str] = field(default_factory=dict)

    def to_args(self) -> list[str]:
        """The command-line flags that reproduce these options (for spawning children)."""
        args = ["--mode", self.mode]
        for endpoint in self.connect:
            args += ["--connect", endpoint]
        for endpoint in self.listen:
            args += ["--listen", endpoint]
        if not self.multicast_scouting:
            args.append("--no-multicast-scouting")
        return args


def add_connection_args(parser: argparse.ArgumentParser) -> None:
    """Add the shared Zenoh flags to ``parser``."""
    group = parser.add_argument_group("zenoh")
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


def connection_from_args(args: argparse.Namespace) -> ConnectionOptions:
    """The connection options given on the command line."""
    return ConnectionOptions(
        mode=args.mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        multicast_scouting=not args.no_multicast_scouting,
    )


def zenoh_config(options: ConnectionOptions) -> zenoh.Config:
    """A Zenoh configuration for ``options``."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(options.mode))
    if options.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    if options.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(options.multicast_scouting))
    for key, value in options.extra_json5.items():
        config.insert_json5(key, value)
    return config


def open_session(options: ConnectionOptions) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager."""
    zenoh.try_init_log_from_env()
    return zenoh.open(zenoh_config(options))


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a process's main loop can return cleanly."""
    stop = threading.Event()

    def _handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return stop


def declare_lossless_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher that blocks rather than drops when Zenoh's queues are full: every
    message between our processes is counted somewhere, so none may vanish on the way."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def free_tcp_port() -> int:
    """A TCP port on loopback that nothing listens on right now (for a private router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])
