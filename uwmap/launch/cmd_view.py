"""``uwmap view DIR``: open a run's Rerun recording."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from uwmap.common.errors import exit_codes_epilog

EPILOG = exit_codes_epilog(
    {0: "the viewer closed", 1: "no recording in DIR, or no `rerun` command", 2: None}
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", type=Path, help="a run folder")
    parser.add_argument(
        "--web", action="store_true", help="serve the web viewer instead of the native one"
    )


def run(args: argparse.Namespace) -> int:
    from uwmap.launch.recording import recording_path, rerun_command

    path = recording_path(args.run_dir)
    command = [rerun_command(), str(path)] + (["--web-viewer"] if args.web else [])
    return subprocess.run(command, check=False).returncode
