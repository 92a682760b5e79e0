"""``uwmap experiment``: the entry pair for the CLI table."""

from uwmap.launch.run_cmd import add_experiment_arguments as add_arguments
from uwmap.launch.run_cmd import run_experiment as run

__all__ = ["add_arguments", "run"]
