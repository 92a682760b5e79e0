"""How well each kind of edge a mission's agents accepted knows its own error: every
accepted edge (each once, whichever agent holds it) against the truth, in one in-process
run (lockstep), by kind: the NEES per degree of freedom (1 for a covariance that is right),
the mean translation and rotation errors (and the rotation's spread), and the spread the
covariance claims. Also how many robot pairs of frames carry more than one inter-robot edge
(one registered by each robot: two measurements of one pair, not independent).

    .venv/bin/python bench/edge_nees.py --mission realistic --strategy multi
    .venv/bin/python bench/edge_nees.py --mission realistic --strategy gain \
        --set link.rate_bps=1200 --seeds 0,1,2 --json bench/results/edge_nees.json

The covariances are as the optimizer takes them (``PoseGraph.noise_covariance``: with the
noise floor). ``registration.covariance_scale`` is calibrated on a camera's own frames
(``bench/registration.py``); ``registration.peer_covariance_scale`` on the inter-robot
edges' NEES against the own loops' that this prints.
"""

from __future__ import annotations

import os

# Single-threaded, set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import sys  # noqa: E402
from collections import Counter, defaultdict  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402
from figures import emit, mission_parser, missions_by_seed  # noqa: E402

from uwmap.launch.in_process import TeamRun, run_team  # noqa: E402


def edge_figures(run: TeamRun) -> dict:
    """Per edge kind: count, NEES per dof (mean, median), mean errors and claimed spread;
    and the inter-robot pairs of frames with more than one edge."""
    truth = {ref: gtsam.Pose2(*pose) for ref, pose in run.truth_poses().items()}
    rows: dict[str, list[tuple[float, float, float, float, float]]] = defaultdict(list)
    seen = set()
    pairs: Counter = Counter()
    for agent in run.agents.values():
        graph = agent.state.graph
        for edge in graph.accepted.values():
            a, b = edge.from_ref, edge.to_ref
            ident = (a, b, edge.kind)
            if ident in seen:
                continue
            seen.add(ident)
            if edge.kind == "inter_robot":
                pairs[frozenset((a, b))] += 1
            true_a, true_b = truth.get((a.robot, a.vertex)), truth.get((b.robot, b.vertex))
            if true_a is None or true_b is None:
                continue
            measured = gtsam.Pose2(*edge.measurement)
            error = gtsam.Pose2.Logmap(measured.between(true_a.between(true_b)))
            cov = graph.noise_covariance(edge.covariance)
            nees = float(error @ np.linalg.solve(cov, error)) / 3.0
            rows[edge.kind].append(
                (
                    nees,
                    float(np.hypot(error[0], error[1])),
                    abs(float(error[2])),
                    float(np.sqrt(np.trace(cov[:2, :2]) / 2.0)),
                    float(error[2]),
                )
            )
    kinds = {}
    for kind, values in sorted(rows.items()):
        table = np.array(values)
        kinds[kind] = {
            "edges": len(table),
            "nees_per_dof_mean": round(float(table[:, 0].mean()), 3),
            "nees_per_dof_median": round(float(np.median(table[:, 0])), 3),
            "translation_error_px": round(float(table[:, 1].mean()), 3),
            "rotation_error_mrad": round(float(table[:, 2].mean()) * 1e3, 3),
            # the spread of the signed rotation error: what a chain of them turns by
            "rotation_error_std_mrad": round(float(table[:, 4].std()) * 1e3, 3),
            "claimed_sigma_px": round(float(table[:, 3].mean()), 3),
        }
    return {
        "kinds": kinds,
        "inter_robot_pairs": len(pairs),
        "inter_robot_pairs_more_than_once": sum(1 for n in pairs.values() if n > 1),
    }


def main() -> int:
    args = mission_parser(__doc__.split("\n")[0]).parse_args()
    figures = {}
    for seed, mission in missions_by_seed(args):
        found = figures[str(seed)] = edge_figures(run_team(mission))
        for kind, row in found["kinds"].items():
            print(f"seed {seed} {kind:12s} " + " ".join(f"{k} {v}" for k, v in row.items()))
        print(
            f"seed {seed} inter-robot pairs {found['inter_robot_pairs']}, "
            f"with more than one edge {found['inter_robot_pairs_more_than_once']}"
        )
    emit({"mission": args.mission, "strategy": args.strategy, **figures}, args.json, show=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
