"""``uwmap report DIR``: evaluate a run folder, however its processes were started.

The folder needs what the processes write when each is given ``--out DIR``: the source's
mission, truth and clock summary, the shaper's link statistics and every agent's outputs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from uwmap.common.errors import EXIT_FAILURE, EXIT_TIMEOUT, exit_codes_epilog

if TYPE_CHECKING:
    from uwmap.mission.model import Mission

EPILOG = exit_codes_epilog(
    {
        0: "DIR is evaluated: metrics.json, report.md and the pictures written",
        EXIT_FAILURE: "DIR lacks what a process should have written (named)",
        2: None,
        EXIT_TIMEOUT: "with --wait: the run did not finish in time",
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", type=Path, help="a run folder")
    parser.add_argument(
        "--wait",
        metavar="SECONDS",
        type=float,
        default=0.0,
        help="wait up to SECONDS for the run to finish before evaluating: for the source's "
        "clock summary, which it writes once the other processes have gone",
    )
    parser.add_argument(
        "--no-recording", action="store_true", help="do not merge the processes' .rrd files"
    )


def run(args: argparse.Namespace) -> int:
    from uwmap.common.errors import UwmapError, WaitTimeout
    from uwmap.launch.recording import merge_recordings, process_recordings
    from uwmap.launch.report import summary_line
    from uwmap.launch.results import evaluate_run

    run_dir: Path = args.run_dir
    mission, missing = _wait_for_outputs(run_dir, args.wait)
    if missing and args.wait > 0:
        raise WaitTimeout(f"{run_dir}: the run did not finish in {args.wait:g} s: no {missing[0]}")
    if missing:
        raise UwmapError(
            f"no {missing[0]}: every process of the run writes into the folder it is given "
            f"with --out {run_dir} (the source: the mission, the truth, the clock's summary)"
        )
    metrics = evaluate_run(mission, run_dir)
    print(summary_line(metrics))
    print(f"report: {run_dir / 'report.md'}")
    if not args.no_recording and process_recordings(run_dir):
        recording = merge_recordings(run_dir, remove_parts=True)
        print(f"recording: {recording} (uwmap view {run_dir})")
    if not metrics.get("mission_ended", True):
        print(f"uwmap report: warning: the mission in {run_dir} was stopped early", file=sys.stderr)
    return 0


def _wait_for_outputs(run_dir: Path, wait_s: float) -> tuple[Mission | None, list[str]]:
    """Until the source's clock summary is in ``run_dir`` (or ``wait_s`` passed): the
    run's mission, and what of the run's outputs is still missing."""
    from uwmap.common.errors import UwmapError
    from uwmap.common.run_layout import (
        CLOCK_FILE,
        COUNTERS_FILE,
        LINK_TOTALS_FILE,
        mission_file,
        robot_dir,
    )
    from uwmap.mission.loading import load_mission

    deadline = time.monotonic() + wait_s
    while not (run_dir / CLOCK_FILE).is_file() and time.monotonic() < deadline:
        time.sleep(0.5)
    path = mission_file(run_dir)
    if not path.is_file():
        return None, [str(path)]
    try:
        mission = load_mission(str(path), [])
    except UwmapError:
        return None, [f"{path} (readable)"]
    wanted = [run_dir / CLOCK_FILE, run_dir / LINK_TOTALS_FILE]
    wanted += [robot_dir(run_dir, robot) / COUNTERS_FILE for robot in mission.robot_ids]
    return mission, [str(p) for p in wanted if not p.is_file()]
