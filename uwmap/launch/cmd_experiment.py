"""``uwmap experiment``: the seed paper's Table I (none, full, multi) and gain, on one mission."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.errors import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_TIMEOUT, exit_codes_epilog
from uwmap.common.run_layout import EXPERIMENT_FILE, TABLE_FILE
from uwmap.mission.model import STRATEGY_NAMES

EPILOG = exit_codes_epilog(
    {
        0: "every strategy ran; DIR holds the table and one run folder per strategy",
        EXIT_FAILURE: "a process of a run failed (its last log lines are shown)",
        2: None,
        EXIT_TIMEOUT: "the processes of a run did not come up or finish in time",
        EXIT_INTERRUPTED: None,
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_args(parser)
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="default: the mission's output.dir, else runs/<time>-experiment",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace) -> int:
    from uwmap.launch.children import interrupt_on_sigterm
    from uwmap.launch.report import ERROR_HEADER, error_row, summary_line
    from uwmap.launch.results import evaluate_run
    from uwmap.launch.run import mission_for_strategy, out_dir_for, run_processes

    interrupt_on_sigterm()

    base = mission_from_args(args)
    out_dir = out_dir_for(base, args.out, label="experiment")
    results = {}
    for strategy in STRATEGY_NAMES:
        mission = mission_for_strategy(base, strategy)
        run_processes(mission, out_dir / strategy, show_progress=not args.quiet)
        results[strategy] = evaluate_run(mission, out_dir / strategy)
        print(summary_line(results[strategy]))
    (out_dir / EXPERIMENT_FILE).write_text(json.dumps(results, indent=2) + "\n")
    table = [ERROR_HEADER, *(error_row(name, results[name]) for name in STRATEGY_NAMES)]
    full_link = results["full"]["link"]
    table += [
        "",
        f"Full Comms ran on an unlimited link and needed "
        f"{full_link.get('times_capacity_mean', float('nan')):.2f}x the channel capacity on "
        f"average ({full_link['over_capacity_steps']} steps over capacity); Multi-Robot stayed "
        f"within it on {results['multi']['link']['over_capacity_steps']} steps over.",
    ]
    (out_dir / TABLE_FILE).write_text("\n".join(table) + "\n")
    print(f"table: {out_dir / TABLE_FILE}")
    return 0
