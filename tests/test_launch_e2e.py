"""`uwmap run` end to end: every process spawned, the run folder complete, the figures
repeatable in lockstep, and evo's APE agreeing with our evaluation."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.slow

SHORT = ["--set", "clock.max_steps=90", "--quiet"]
TIMING = {"wall_s", "realtime_factor"}


def run_mission(out_dir, *extra: str) -> dict:
    result = subprocess.run(
        [sys.executable, "-m", "uwmap.cli", "run", "--out", str(out_dir), *SHORT, *extra],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "report:" in result.stdout
    return json.loads((out_dir / "metrics.json").read_text())


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    return root / "a", run_mission(root / "a"), run_mission(root / "b")


def test_run_folder_holds_every_output(two_runs):
    out_dir, metrics, _ = two_runs
    for name in (
        "mission.toml",
        "metrics.json",
        "report.md",
        "errors.png",
        "bandwidth.png",
        "link_stats.jsonl",
    ):
        assert (out_dir / name).stat().st_size > 0, name
    for robot in (1, 2, 3):
        folder = out_dir / f"robot_{robot}"
        assert (folder / "graph.g2o").stat().st_size > 0
        assert (folder / f"trajectory_robot_{robot}.tum").stat().st_size > 0
        assert (out_dir / "truth" / f"robot_{robot}.tum").stat().st_size > 0
    assert metrics["strategy"] == "multi"
    assert metrics["steps"] == 90
    assert metrics["link"]["over_capacity_steps"] == 0
    assert metrics["link"]["max_bytes_per_channel_step"] <= 600
    assert metrics["inter_robot_edges"] > 0


def test_lockstep_runs_repeat_exactly(two_runs):
    _, first, second = two_runs
    strip = lambda m: {k: v for k, v in m.items() if k not in TIMING}  # noqa: E731
    assert strip(first) == strip(second)


def test_evo_ape_agrees_with_our_position_error(two_runs):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    out_dir, ours, _ = two_runs
    errors, counts = [], []
    for path in sorted((out_dir / "robot_1").glob("trajectory_robot_*.tum")):
        owner = path.stem.rsplit("_", 1)[1]
        truth = out_dir / "truth" / f"robot_{owner}.tum"
        if not truth.exists():  # a robot known only by its Start: not flown yet
            continue
        reference = file_interface.read_tum_trajectory_file(str(truth))
        estimate = file_interface.read_tum_trajectory_file(str(path))
        reference, estimate = sync.associate_trajectories(reference, estimate, max_diff=1e-3)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((reference, estimate))  # no alignment: start poses are known
        errors.append(ape.get_statistic(metrics.StatisticsType.mean))
        counts.append(estimate.num_poses)
    evo_mean = float(np.average(errors, weights=counts))
    assert evo_mean == pytest.approx(ours["per_robot"]["1"]["position_mean_px"], rel=0.01)
