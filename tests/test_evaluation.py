"""Evaluation: known errors come out exactly, and evo's APE agrees with our figures."""

import json
import math

import numpy as np
import pytest

from uwmap.common.frames import wrap_angle
from uwmap.common.tum import read_tum, write_tum
from uwmap.launch.evaluation import map_errors, team_errors


def synthetic_truth(robot: int, count: int) -> dict:
    t = np.arange(count)
    return {(robot, int(v)): (100.0 + 30.0 * v, 500.0 + 40.0 * math.sin(v / 7), 0.1 * v) for v in t}


def test_known_offsets_give_known_errors():
    truth = synthetic_truth(1, 50) | synthetic_truth(2, 30)
    estimate = {}
    for index, (key, (x, y, h)) in enumerate(sorted(truth.items())):
        dx, dy = (3.0, 4.0) if index % 2 else (5.0, 0.0)  # both 5 px away
        estimate[key] = (x + dx, y + dy, h + 0.2)
    errors = map_errors(estimate, truth)
    assert errors.vertices == 80 and errors.missing_truth == 0
    assert errors.position_mean_px == pytest.approx(5.0)
    assert errors.position_std_px == pytest.approx(0.0, abs=1e-12)
    assert errors.heading_mean_rad == pytest.approx(0.2)


def test_heading_error_wraps_around_pi():
    truth = {(1, 0): (0.0, 0.0, math.pi - 0.05)}
    estimate = {(1, 0): (0.0, 0.0, -math.pi + 0.05)}
    assert map_errors(estimate, truth).heading_mean_rad == pytest.approx(0.1)
    assert wrap_angle(np.array([3 * math.pi]))[0] == pytest.approx(-math.pi)


def test_team_figure_is_the_mean_over_robot_maps():
    truth = synthetic_truth(1, 10)
    near = {k: (x + 1.0, y, h) for k, (x, y, h) in truth.items()}
    far = {k: (x + 3.0, y, h) for k, (x, y, h) in truth.items()}
    team = team_errors({1: map_errors(near, truth), 2: map_errors(far, truth)})
    assert team["position_error_px"]["mean"] == pytest.approx(2.0)


def test_a_map_without_a_vertex_to_score_says_so_and_is_left_out_of_the_team():
    """A robot that never took a frame (it starts after the mission's last step): its
    errors are None (null in metrics.json, not NaN, which JSON does not have)."""
    truth = synthetic_truth(1, 10)
    empty = map_errors({}, truth)
    assert empty.vertices == 0 and empty.position_mean_px is None
    assert json.loads(json.dumps(empty.as_dict()))["heading_mean_rad"] is None
    near = {k: (x + 1.0, y, h) for k, (x, y, h) in truth.items()}
    team = team_errors({1: map_errors(near, truth), 2: empty})
    assert team["position_error_px"]["mean"] == pytest.approx(1.0)


def test_tum_round_trip(tmp_path):
    rows = [(float(t), 10.0 * t, -3.0 * t, wrap_angle(np.array([0.4 * t]))[0]) for t in range(20)]
    write_tum(tmp_path / "a.tum", rows)
    back = read_tum(tmp_path / "a.tum")
    assert np.allclose(back, np.array(rows), atol=1e-6)


def test_evo_ape_agrees_with_our_mean_within_one_percent(tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    rng = np.random.default_rng(4)
    truth = synthetic_truth(1, 200)
    estimate = {
        k: (x + rng.normal(0, 6), y + rng.normal(0, 6), h + rng.normal(0, 0.05))
        for k, (x, y, h) in truth.items()
    }
    write_tum(tmp_path / "truth.tum", [(float(v), *truth[(1, v)]) for (_, v) in truth])
    write_tum(tmp_path / "est.tum", [(float(v), *estimate[(1, v)]) for (_, v) in estimate])
    reference = file_interface.read_tum_trajectory_file(str(tmp_path / "truth.tum"))
    estimated = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    reference, estimated = sync.associate_trajectories(reference, estimated)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((reference, estimated))  # no alignment: start poses are known
    ours = map_errors(estimate, truth).position_mean_px
    assert ape.get_statistic(metrics.StatisticsType.mean) == pytest.approx(ours, rel=0.01)


def test_own_drift_is_the_last_own_vertex_error_over_the_distance_travelled():
    from uwmap.launch.evaluation import own_drift_percent

    truth = {(1, k): (10.0 * k, 0.0, 0.0) for k in range(11)}  # 100 px travelled
    estimate = {**truth, (1, 10): (100.0, 3.0, 0.0), (2, 0): (5.0, 5.0, 0.0)}
    assert own_drift_percent(estimate, truth, 1) == pytest.approx(3.0)
    assert own_drift_percent(estimate, truth, 2) is None  # a peer's single vertex
