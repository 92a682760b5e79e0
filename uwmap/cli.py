"""The ``uwmap`` command: one entry point, a subcommand per job.

Argument parsing lives here only; each subcommand's module (``cmd_<name>.py`` in the
package it belongs to) exposes ``add_arguments(parser)`` and ``run(args) -> int`` and may
set ``EPILOG``, the end of its ``--help`` (its exit codes). Only the module of the command
being run is imported, and it imports heavy libraries only in ``run``: ``uwmap --version``
and ``uwmap <command> --help`` stay quick, and so does the start of every child process.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import typing
from collections.abc import Sequence

from uwmap import __version__
from uwmap.common.errors import EXIT_INTERRUPTED, UwmapError
from uwmap.common.logs import configure_logging

# name -> (module with add_arguments/run, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "mission": ("uwmap.mission.cmd_mission", "show a resolved mission"),
    "source": ("uwmap.mosaic_source.cmd_source", "the world: scene, paths, camera frames, clock"),
    "scene": ("uwmap.mosaic_source.cmd_scene", "draw the scene with every robot's path"),
    "run": ("uwmap.launch.cmd_run", "run a mission: every process, evaluated, with a report"),
    "experiment": ("uwmap.launch.cmd_experiment", "run none, full and multi: the seed's Table I"),
    "sweep": ("uwmap.launch.cmd_sweep", "run a grid of link settings x strategies x seeds"),
    "shaper": (
        "uwmap.link_shaper.cmd_shaper",
        "the acoustic channel: shape robot-to-robot traffic",
    ),
    "agent": (
        "uwmap.robot_agent.cmd_agent",
        "one robot: registration, pose graph, exchange strategy",
    ),
    "report": ("uwmap.launch.cmd_report", "evaluate a run folder, however it was started"),
    "router": ("uwmap.launch.cmd_router", "a Zenoh router for hosts that cannot see each other"),
    "view": ("uwmap.launch.cmd_view", "open a run's Rerun recording"),
}


class OneLineParser(argparse.ArgumentParser):
    """An argument error is one line naming what is wrong, then exit code 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _command_in(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is not an option."""
    return next((word for word in argv if not word.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported to add its flags (the others
    are listed with their help line, which is all ``uwmap --help`` shows)."""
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
        if name != command:
            subparsers.add_parser(name, help=help_text)
            continue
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
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_command_in(argv)).parse_args(argv)
    configure_logging(args)
    try:
        return int(args._run(args) or 0)
    except UwmapError as exc:
        print(f"uwmap {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except ImportError as exc:
        # an interrupt while an extension (gtsam) initialises comes out as its ImportError
        if isinstance(exc.__cause__, KeyboardInterrupt):
            return EXIT_INTERRUPTED
        raise


if __name__ == "__main__":
    sys.exit(main())
