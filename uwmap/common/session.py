"""The Zenoh session a process opens from its ``ConnectionOptions``, and the publishers and
signal handling every process uses (``process.process_link`` puts them together)."""

from __future__ import annotations

import json
import re
import signal
import threading

import zenoh

from uwmap.common.connection import ConnectionOptions
from uwmap.common.errors import UsageError, UwmapError


def zenoh_config(options: ConnectionOptions) -> zenoh.Config:
    """A Zenoh configuration for ``options`` (from its file, if it names one); a file or a
    ``--cfg`` Zenoh refuses is a UsageError."""
    config = zenoh.Config()
    if options.config_file is not None:
        try:
            config = zenoh.Config.from_file(options.config_file)
        except (zenoh.ZError, OSError) as exc:
            raise UsageError(
                f"--zenoh-config {options.config_file}: Zenoh refused it: {_reason(exc)}"
            ) from None
    config.insert_json5("mode", json.dumps(options.mode))
    if options.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    if options.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(options.multicast_scouting))
    for key, value in options.config:
        try:
            config.insert_json5(key, value)
        except zenoh.ZError as exc:  # an unknown path or a value of the wrong type
            raise UsageError(f"--cfg {key}:{value}: Zenoh refused it: {_reason(exc)}") from None
    return config


def open_session(options: ConnectionOptions) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager. A session Zenoh cannot open
    (e.g. an endpoint already in use) is a UwmapError naming why."""
    zenoh.try_init_log_from_env()
    config = zenoh_config(options)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise UwmapError(f"cannot open a Zenoh session ({options.mode}): {_reason(exc)}") from None


def _reason(exc: Exception) -> str:
    """Zenoh's message without the Rust source locations it names."""
    reason = str(exc).split(" at /", 1)[0]
    reason = re.sub(r'^Str\("(.*)"\)$', r"\1", reason)  # Rust's debug form
    return reason.rstrip(" .[") or type(exc).__name__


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
