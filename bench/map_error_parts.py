"""Where a mission's map error lies: for each robot's final map (in one in-process run,
lockstep), the position error of its own vertices and of its copies of the peers'; how far
each copy lies from the owner's own estimate of that vertex (what the exchange has yet to
carry); and the own vertices' error and heading error by quarter of the robot's path.

If the copies lie close to their owners' estimates and the own vertices carry the error,
the map is as good as the team's joint estimate, and a choice of what to send can only
make it better through the edges it brings, not through fresher copies.

    .venv/bin/python bench/map_error_parts.py --mission realistic --strategy gain \
        --set link.rate_bps=1200 --seeds 0
    .venv/bin/python bench/map_error_parts.py --mission realistic --strategy full \
        --json bench/results/map_error_parts_full.json
"""

from __future__ import annotations

import os

# Single-threaded, set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from figures import emit, mission_parser, missions_by_seed  # noqa: E402
from team_figures import final_maps  # noqa: E402

from uwmap.launch.evaluation import Poses, vertex_errors  # noqa: E402
from uwmap.launch.in_process import run_team  # noqa: E402

QUARTERS = 4


def _mean(values) -> float | None:
    values = np.asarray(values, dtype=float)
    return round(float(values.mean()), 3) if values.size else None


def map_parts(maps: dict[int, Poses], truth: Poses) -> dict:
    """Per robot and for the team: own and copied vertices' errors, copies against their
    owners' estimates, and the own path's errors by quarter."""
    robots = {}
    for robot, estimate in maps.items():
        keys, errors = vertex_errors(estimate, truth)
        own = np.array([key[0] == robot for key in keys], dtype=bool)
        own_count = int(own.sum())
        copy_gap = [
            np.hypot(
                estimate[key][0] - maps[key[0]][key][0], estimate[key][1] - maps[key[0]][key][1]
            )
            for key in keys
            if key[0] != robot and key[0] in maps and key in maps[key[0]]
        ]
        own_errors = errors[own]  # vertex_errors gives (0, 2) for a map with no truth
        quarters = np.array_split(np.arange(own_count), QUARTERS) if own_count else []
        robots[str(robot)] = {
            "own_vertices": own_count,
            "copied_vertices": len(keys) - own_count,
            "all_px": _mean(errors[:, 0]),
            "own_px": _mean(own_errors[:, 0]),
            "copies_px": _mean(errors[~own, 0]),
            "copy_from_owner_px": _mean(copy_gap),
            "own_px_by_quarter": [_mean(own_errors[q, 0]) for q in quarters],
            "own_heading_mrad_by_quarter": [_mean(1e3 * own_errors[q, 1]) for q in quarters],
        }
    team = {
        key: _mean([r[key] for r in robots.values() if r[key] is not None])
        for key in ("all_px", "own_px", "copies_px", "copy_from_owner_px")
    }
    return {"team": team, "robots": robots}


def main() -> int:
    args = mission_parser(__doc__.split("\n")[0]).parse_args()
    figures = {}
    for seed, mission in missions_by_seed(args):
        run = run_team(mission)
        with tempfile.TemporaryDirectory() as folder:
            maps = final_maps(run, mission, Path(folder))
        found = figures[str(seed)] = map_parts(maps, run.truth_poses())
        print(f"seed {seed} team " + " ".join(f"{k} {v}" for k, v in found["team"].items()))
        for robot, row in found["robots"].items():
            print(f"seed {seed} robot {robot} " + " ".join(f"{k} {v}" for k, v in row.items()))
    emit({"mission": args.mission, "strategy": args.strategy, **figures}, args.json, show=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
