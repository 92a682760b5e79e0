"""Log lines named after the process that writes them: ``uwmap agent 2: message``."""

from __future__ import annotations

import argparse
import logging
import sys


class _LogFormat(logging.Formatter):
    """``uwmap agent 2: message``; warnings and errors say so after the name."""

    def __init__(self, label: str) -> None:
        super().__init__()
        self.label = label

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno < logging.WARNING else f"{record.levelname.lower()}: "
        return f"uwmap {self.label}: {level}{record.getMessage()}"


def set_log_label(label: str) -> None:
    """Name the process anew in its log lines (an agent once it knows its robot)."""
    for handler in logging.getLogger().handlers:
        if isinstance(handler.formatter, _LogFormat):
            handler.formatter.label = label


def configure_logging(args: argparse.Namespace) -> None:
    """One line per message on stderr, named after the process (``agent 2``, ``shaper``)."""
    robot = getattr(args, "robot", None)
    label = args.command if robot is None else f"{args.command} {robot}"
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LogFormat(label))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.INFO)
