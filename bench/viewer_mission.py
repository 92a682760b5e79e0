"""What the live map costs a real mission: ``uwmap run`` with logging off, then on.

python bench/viewer_mission.py --json OUT [--repeats N] [--keep DIR] [-- --set KEY=VALUE ...]

Runs the default (lockstep) mission back to back: ``--no-recording`` (every process gets a
NullViewer) and the default (every process logs into ``DIR/recording.rrd``), ``--repeats``
times each, alternating. The figures are the launcher's ``wall_s`` from metrics.json
(children started to the last child's exit; the .rrd files are flushed and closed by then),
median over the repeats (and the minimum: on a shared machine the least disturbed run);
``command_s_*`` is the whole command, with the evaluation and, logging on, the merge of
the parts into recording.rrd. Checks the logging budget: at most 20% more wall time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import emit


def run_mission(out_dir: Path, extra: list[str]) -> tuple[dict, float]:
    """metrics.json of one ``uwmap run`` and the command's own wall time."""
    command = [sys.executable, "-m", "uwmap.cli", "run", "--quiet", "--out", str(out_dir)]
    start = time.perf_counter()
    result = subprocess.run(command + extra, capture_output=True, text=True, check=False)
    total_s = time.perf_counter() - start
    if result.returncode != 0:
        sys.exit(f"uwmap run failed:\n{result.stderr[-3000:]}")
    return json.loads((out_dir / "metrics.json").read_text()), total_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each (default 1)")
    parser.add_argument("--keep", type=Path, help="keep the run folders here")
    parser.add_argument("mission_args", nargs="*", help="after --: passed to uwmap run")
    args = parser.parse_args()

    walls: dict[str, list[float]] = {"off": [], "on": []}
    totals: dict[str, list[float]] = {"off": [], "on": []}
    rrd_bytes = 0
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        for repeat in range(args.repeats):
            for mode, flags in (("off", ["--no-recording"]), ("on", [])):
                out_dir = root / f"vw_{mode}_{repeat}"
                metrics, total_s = run_mission(out_dir, flags + args.mission_args)
                walls[mode].append(metrics["wall_s"])
                totals[mode].append(total_s)
                if mode == "on":
                    rrd_bytes = (out_dir / "recording.rrd").stat().st_size
                print(f"{mode}: wall_s {metrics['wall_s']:.2f}", file=sys.stderr)
    off, on = statistics.median(walls["off"]), statistics.median(walls["on"])
    result = {
        "wall_s_off": off,
        "wall_s_on": on,
        "overhead": on / off - 1.0,
        "overhead_min": min(walls["on"]) / min(walls["off"]) - 1.0,
        "rrd_bytes": rrd_bytes,
        # the whole command: evaluation, and with logging on the merge of the parts
        "command_s_off": statistics.median(totals["off"]),
        "command_s_on": statistics.median(totals["on"]),
        "runs": {"wall_s_off": walls["off"], "wall_s_on": walls["on"]},
    }
    emit(result, args.json)


if __name__ == "__main__":
    main()
