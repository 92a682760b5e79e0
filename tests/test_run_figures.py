"""The fair-comparison figures of metrics.json on hand-made graphs, truths and counters:
false inter-robot edges, bytes and edges per kB, and the error against mission time."""

from __future__ import annotations

import math
from types import SimpleNamespace

import gtsam
import numpy as np
import pytest

from uwmap.common.g2o import G2O_ID_STRIDE, g2o_id, parse_g2o_edges, ref_of_g2o_id
from uwmap.common.vertex import VertexRef
from uwmap.launch.evaluation import (
    FALSE_EDGE_FOOTPRINT_SHARE,
    edge_translation_error_px,
    false_inter_robot_edges,
    team_errors_over_time,
)
from uwmap.launch.results import bytes_figures
from uwmap.robot_agent.outputs import EstimateHistory
from uwmap.robot_agent.pose import camera_angle_from_heading

# (robot, vertex) -> (x_px, y_px, heading_rad), headings of travel as the source writes them
TRUTH = {
    (1, 0): (100.0, 200.0, 0.3),
    (1, 1): (130.0, 210.0, 0.4),
    (2, 0): (150.0, 260.0, -2.0),
    (2, 1): (160.0, 230.0, -1.9),
    (3, 0): (400.0, 400.0, 1.0),
}
FOOTPRINT = {1: 128.0, 2: 128.0, 3: 256.0}  # robot 3 flies twice as high


def true_edge(a: tuple[int, int], b: tuple[int, int]) -> tuple[float, float, float]:
    """pose_a^-1 * pose_b of the truth with gtsam, theta the camera angle."""
    pa, pb = (gtsam.Pose2(x, y, camera_angle_from_heading(h)) for x, y, h in (TRUTH[a], TRUTH[b]))
    rel = pa.between(pb)
    return (rel.x(), rel.y(), rel.theta())


def edge_line(a: tuple[int, int], b: tuple[int, int], measurement) -> str:
    ids = (g2o_id(VertexRef(*a)), g2o_id(VertexRef(*b)))
    dx, dy, dt = measurement
    info = "1 0 0 1 0 100"
    return f"EDGE_SE2 {ids[0]} {ids[1]} {dx:.6f} {dy:.6f} {dt:.9f} {info}"


def graph_text(*edges: str) -> str:
    vertices = [f"VERTEX_SE2 {g2o_id(VertexRef(*k))} {x} {y} {h}" for k, (x, y, h) in TRUTH.items()]
    return "\n".join([*vertices, f"FIX {g2o_id(VertexRef(1, 0))}", *edges]) + "\n"


def test_g2o_ids_and_edges_read_back() -> None:
    assert ref_of_g2o_id(g2o_id(VertexRef(7, 123))) == VertexRef(7, 123)
    assert g2o_id(VertexRef(2, 5)) == 2 * G2O_ID_STRIDE + 5
    edges = parse_g2o_edges(graph_text(edge_line((1, 0), (2, 0), (1.5, -2.0, 0.25))))
    assert len(edges) == 1
    edge = edges[0]
    assert (edge.from_ref, edge.to_ref) == (VertexRef(1, 0), VertexRef(2, 0))
    assert edge.measurement == pytest.approx((1.5, -2.0, 0.25)) and edge.inter_robot


def test_the_truths_edge_has_no_error_and_an_offset_one_has_its_offset() -> None:
    measured = true_edge((1, 0), (2, 0))
    assert edge_translation_error_px(measured, TRUTH[(1, 0)], TRUTH[(2, 0)]) < 1e-9
    off = (measured[0] + 3.0, measured[1] - 4.0, measured[2])
    assert edge_translation_error_px(off, TRUTH[(1, 0)], TRUTH[(2, 0)]) == pytest.approx(5.0)
    # the same offset in the world is not the same in the frame: the frame's turn matters
    world = (TRUTH[(2, 0)][0] - TRUTH[(1, 0)][0], TRUTH[(2, 0)][1] - TRUTH[(1, 0)][1], 0.0)
    assert edge_translation_error_px(world, TRUTH[(1, 0)], TRUTH[(2, 0)]) > 10.0


def test_false_edges_are_counted_once_over_every_graph() -> None:
    good = edge_line((1, 0), (2, 0), true_edge((1, 0), (2, 0)))
    wrong = true_edge((2, 1), (1, 1))
    wrong = edge_line((2, 1), (1, 1), (wrong[0] + 20.0, wrong[1], wrong[2]))  # 20 px off
    slight = true_edge((1, 1), (2, 1))
    slight = edge_line((1, 1), (2, 1), (slight[0], slight[1] + 2.0, slight[2]))  # within 6.4
    loop = edge_line((1, 0), (1, 1), (99.0, 99.0, 0.0))  # far off, but not inter-robot
    unknown = edge_line((1, 0), (2, 9), (1.0, 1.0, 0.0))  # vertex 9 has no truth
    graphs = [
        parse_g2o_edges(graph_text(good, wrong, loop)),
        parse_g2o_edges(graph_text(good, wrong, slight, unknown)),  # good and wrong again
    ]
    found = false_inter_robot_edges(graphs, TRUTH, FOOTPRINT)
    assert found["count"] == 1 and found["total"] == 3 and found["unjudged"] == 1
    assert found["threshold_px"]["1"] == pytest.approx(FALSE_EDGE_FOOTPRINT_SHARE * 128.0)
    assert found["worst"] == [{"from": [2, 1], "to": [1, 1], "error_px": pytest.approx(20.0)}]
    assert found["error_px_max"] == pytest.approx(20.0)
    assert found["error_px_median"] == pytest.approx(2.0)


def test_the_threshold_follows_the_from_robots_footprint() -> None:
    for a, b in (((1, 0), (3, 0)), ((3, 0), (1, 0))):
        rel = true_edge(a, b)
        line = edge_line(a, b, (rel[0] + 9.0, rel[1], rel[2]))  # 9 px: > 6.4, < 12.8
        found = false_inter_robot_edges([parse_g2o_edges(line)], TRUTH, FOOTPRINT)
        assert found["count"] == (1 if a[0] == 1 else 0)


def test_no_inter_robot_edges_is_zero_of_zero() -> None:
    found = false_inter_robot_edges([[]], TRUTH, FOOTPRINT)
    assert (found["count"], found["total"], found["error_px_max"]) == (0, 0, None)


def test_bytes_are_the_agents_envelopes_and_edges_per_kb_follow() -> None:
    counters = {
        1: {"bytes_sent": 3000, "recovery_bytes": 500, "acks_sent": 4},
        2: {"bytes_sent": 1000, "recovery_bytes": 100},
    }
    figures = bytes_figures(counters, inter_robot_edges=6)
    assert figures["bytes_sent"] == 4000  # recovery bytes are inside bytes_sent already
    assert figures["bytes_sent_by_robot"] == {"1": 3000, "2": 1000}
    assert figures["inter_robot_edges_per_kb"] == pytest.approx(1.5)
    assert bytes_figures({1: {"bytes_sent": 0}}, 0)["inter_robot_edges_per_kb"] is None


def history_arrays(rows: list[tuple[int, int, int, float, float]]) -> dict[str, np.ndarray]:
    table = np.array(rows, dtype=float)
    names = ("step", "owner", "vertex", "x_px", "y_px")
    return {name: table[:, i] for i, name in enumerate(names)}


def test_error_over_time_averages_each_map_then_the_robots() -> None:
    truth = {(1, 0): (0.0, 0.0, 0.0), (1, 1): (10.0, 0.0, 0.0), (2, 0): (0.0, 50.0, 0.0)}
    robot_1 = history_arrays(
        [
            (0, 1, 0, 3.0, 4.0),  # 5 px off
            (25, 1, 0, 0.0, 1.0),  # 1 px
            (25, 1, 1, 13.0, 0.0),  # 3 px
            (25, 2, 0, 0.0, 50.0),  # 0 px
            (25, 2, 7, 0.0, 0.0),  # no truth: left out
        ]
    )
    robot_2 = history_arrays([(25, 2, 0, 0.0, 54.0)])  # 4 px
    series = team_errors_over_time({1: robot_1, 2: robot_2}, truth, step_s=2.0)
    assert series["steps"] == [0, 25] and series["mission_s"] == [0.0, 50.0]
    assert series["robots"] == [1, 2]
    assert series["position_error_mean_px"] == pytest.approx([5.0, (4 / 3 + 4.0) / 2])
    assert team_errors_over_time({}, truth, 1.0)["steps"] == []


class _Graph:
    def __init__(self, positions: dict[int, np.ndarray]) -> None:
        self._positions = positions

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]:
        xy = self._positions.get(robot, np.zeros((0, 2)))
        return list(range(len(xy))), xy


def test_the_history_snapshots_every_nth_step(tmp_path) -> None:
    graph = _Graph({1: np.array([[1.0, 2.0], [3.0, 4.0]]), 2: np.array([[5.0, 6.0]])})
    agent = SimpleNamespace(state=SimpleNamespace(robot=1, peers=[2, 3], graph=graph))
    history = EstimateHistory(agent, every=5)
    for step in range(11):
        history.after_step(step)
    arrays = history.arrays()
    assert sorted(set(arrays["step"].tolist())) == [0, 5, 10]
    assert len(arrays["step"]) == 9  # three vertices at each of three snapshots
    at_5 = arrays["step"] == 5
    assert arrays["owner"][at_5].tolist() == [1, 1, 2]
    assert arrays["vertex"][at_5].tolist() == [0, 1, 0]
    assert arrays["x_px"][at_5].tolist() == [1.0, 3.0, 5.0]
    path = tmp_path / "history.npz"
    history.write(path)
    with np.load(path) as data:
        assert data["y_px"].tolist() == arrays["y_px"].tolist()
    assert math.isclose(float(arrays["y_px"][-1]), 6.0)
    history.after_step(11)
    history.finish()  # the last step run, before the final solve
    history.finish()  # once
    assert sorted(set(history.arrays()["step"].tolist())) == [0, 5, 10, 11]
    assert len(history.arrays()["step"]) == 12
    done = EstimateHistory(agent, every=5)
    done.after_step(10)
    done.finish()  # the last step had its snapshot already
    assert len(done.arrays()["step"]) == 3


def test_a_robot_whose_steps_were_mostly_bridged_is_warned_of_in_the_report() -> None:
    """No registration trusted (frames too small, or a featureless floor): the chain is
    guessed, and the report says so instead of showing only a large error."""
    from uwmap.launch.report import _robot_warnings
    from uwmap.launch.results import _bridged_share

    assert _bridged_share({"frames": 381, "bridge_edges": 380}) == 1.0
    assert _bridged_share({"frames": 100, "bridge_edges": 3}) == pytest.approx(3 / 99)
    assert _bridged_share({"frames": 1, "bridge_edges": 0}) is None
    lines = _robot_warnings({"bridged_share": {"1": 0.03, "2": 1.0, "3": None}})
    assert len([line for line in lines if "robot" in line]) == 1
    assert "robot 2: 100% of its own steps bridged" in "\n".join(lines)
    assert _robot_warnings({"bridged_share": {"1": 0.0}}) == []
    missed = _robot_warnings({"bridged_share": {}, "frames_missed": {"1": 0, "4": 188}})
    assert len(missed) == 4 and "robot 4 missed 188 of its frames" in missed[-1]
    from uwmap.launch.report import summary_line

    metrics = {
        "strategy": "multi",
        "position_error_px": {"mean": 300.0},
        "heading_error_rad": {"mean": 0.5},
        "inter_robot_edges": 0,
        "realtime_factor": 20.0,
        "bridged_share": {"1": 0.9, "2": 0.95},
    }
    assert summary_line(metrics).endswith("; robots 1, 2 bridged most steps (see the report)")
    metrics["frames_missed"] = {"1": 0, "2": 5}
    assert summary_line(metrics).endswith("; robot 2 missed frames (see the report)")
