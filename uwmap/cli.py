"""The ``uwmap`` command: one entry point, a subcommand per job.

Argument parsing lives here only; each subcommand's module exposes
``add_arguments(parser)`` and ``run(args) -> int`` (and may set ``EPILOG``, the end of its
``--help``) and imports heavy libraries lazily, so ``uwmap --version`` stays quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import typing
from collections.abc import Sequence

from uwmap import __version__
from uwmap.common.errors import UwmapError

# name -> (module with add_arguments/run, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "mission": ("uwmap.launch.mission_cmd", "show a resolved mission"),
    "source": ("uwmap.mosaic_source.entry", "the world: scene, paths, camera frames, clock"),
    "scene": ("uwmap.mosaic_source.scene_cmd", "draw the scene with every robot's path"),
    "run": ("uwmap.launch.run_cmd", "run a mission: every process, evaluated, with a report"),
    "experiment": ("uwmap.launch.experiment_cmd", "run none, full and multi: the seed's Table I"),
    "shaper": ("uwmap.link_shaper.entry", "the acoustic channel: shape robot-to-robot traffic"),
    "agent": ("uwmap.robot_agent.entry", "one robot: registration, pose graph, exchange strategy"),
    "view": ("uwmap.launch.recording", "open a run's Rerun recording"),
}


class OneLineParser(argparse.ArgumentParser):
    """An argument error is one line naming what is wrong, then exit code 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="uwmap",
        description="Cooperative underwater photo-mapping under acoustic bandwidth limits.",
    )
    parser.add_argument("--version", action="version", version=f"uwmap {__version__}")
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=OneLineParser
    )
    subparsers.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        sub = subparsers.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=getattr(module, "EPILOG", None),  # e.g. the command's exit codes
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, dispatch, and turn project errors into one line on stderr."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except UwmapError as exc:
        print(f"uwmap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
