"""The joint pose graph: a loop with a known optimum, outliers, out-of-order arrival."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from uwmap.common.frames import wrap_angle
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.graph import Edge, PoseGraph

R1 = 1


def ref(v: int, robot: int = R1) -> VertexRef:
    return VertexRef(robot, v)


def between(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple:
    rel = gtsam.Pose2(*a).between(gtsam.Pose2(*b))
    return (rel.x(), rel.y(), rel.theta())


def _three_steps_and_a_loop(*, solve_before_the_loop: bool) -> PoseGraph:
    """Three 10 px steps along x and a loop edge that says 33 px from 0 to 3, in plain
    least squares (to compare with the closed form), solved."""
    graph = PoseGraph(robust_k=1e9)
    graph.set_prior(ref(0), (0.0, 0.0, 0.0))
    cov = np.diag([1.0, 1.0, 1e-4])
    for v in range(3):
        graph.add_edge(Edge(ref(v), ref(v + 1), "incremental", (10.0, 0.0, 0.0), cov))
    if solve_before_the_loop:
        graph.optimize()
    graph.add_edge(Edge(ref(0), ref(3), "loop", (33.0, 0.0, 0.0), cov))
    graph.optimize()
    return graph


def test_chain_with_a_loop_reaches_the_least_squares_optimum():
    # Three 10 px steps along x and a loop edge that says 33 px from 0 to 3: with equal
    # weights the 3 px disagreement is shared by the four edges, 0.75 px each.
    graph = _three_steps_and_a_loop(solve_before_the_loop=False)
    estimate = graph.final_estimate()
    xs = [estimate[ref(v)][0] for v in range(4)]
    assert xs == pytest.approx([0.0, 10.75, 21.5, 32.25], abs=1e-6)
    assert graph.counters.accepted == {"incremental": 3, "loop": 1}


@pytest.mark.parametrize("release_solver", [False, True])
def test_the_final_solve_is_the_same_whether_or_not_isam2_goes_first(release_solver):
    graph = _three_steps_and_a_loop(solve_before_the_loop=True)
    marginal = graph.covariance(ref(2))
    estimate = graph.final_estimate(release_solver=release_solver)
    xs = [estimate[ref(v)][0] for v in range(4)]
    assert xs == pytest.approx([0.0, 10.75, 21.5, 32.25], abs=1e-6)
    # read after it as before: the solved estimate, a marginal (as stored, once released)
    assert graph.estimate(ref(3))[0] == pytest.approx(32.25, abs=1e-6)
    assert graph.positions(R1)[1][:, 0] == pytest.approx(xs, abs=1e-6)
    after = graph.covariance(ref(2))
    assert after is not None and np.all(np.linalg.eigvalsh(after) > 0)
    if not release_solver:
        assert after == pytest.approx(marginal)


def test_square_loop_with_exact_edges_recovers_the_truth():
    truth = [
        (100.0, 100.0, 0.0),
        (130.0, 100.0, math.pi / 2),
        (130.0, 130.0, math.pi),
        (100.0, 130.0, -math.pi / 2),
    ]
    graph = PoseGraph()
    graph.set_prior(ref(0), truth[0])
    cov = np.diag([0.1, 0.1, 1e-4])
    for v in range(3):
        graph.add_edge(
            Edge(ref(v), ref(v + 1), "incremental", between(truth[v], truth[v + 1]), cov)
        )
    graph.add_edge(Edge(ref(3), ref(0), "loop", between(truth[3], truth[0]), cov))
    graph.optimize()
    for v, pose in enumerate(truth):
        got = graph.estimate(ref(v))
        assert got[:2] == pytest.approx(pose[:2], abs=1e-6)
        assert wrap_angle(got[2] - pose[2]) == pytest.approx(0.0, abs=1e-9)


def test_outlier_loop_edge_is_rejected_and_counted():
    graph = PoseGraph()
    graph.set_prior(ref(0), (0.0, 0.0, 0.0))
    cov = np.diag([0.1, 0.1, 1e-4])
    for v in range(10):
        graph.add_edge(Edge(ref(v), ref(v + 1), "incremental", (30.0, 0.0, 0.0), cov))
    graph.optimize()
    # frame 10 really is 300 px from frame 0; this loop edge says 46 px and 2.6 rad off
    graph.add_edge(Edge(ref(0), ref(10), "loop", (254.0, 0.0, 2.6), cov))
    graph.add_edge(Edge(ref(2), ref(9), "loop", (210.0, 0.0, 0.0), cov))  # a good one
    accepted = graph.optimize()
    assert [e.key for e in accepted] == [(ref(2), ref(9))]
    assert graph.counters.rejected == {"mahalanobis": 1}
    assert graph.estimate(ref(10))[0] == pytest.approx(300.0, abs=1e-3)
    # a repeat of the rejected edge changes nothing
    assert not graph.add_edge(Edge(ref(0), ref(10), "loop", (254.0, 0.0, 2.6), cov))
    assert graph.optimize() == []


def test_edges_wait_for_their_vertices_and_arrive_in_any_order():
    truth = {ref(v): (10.0 * v, 5.0 * v, 0.1 * v) for v in range(6)}
    truth |= {ref(v, 2): (200.0 + 10.0 * v, 0.0, -0.05 * v) for v in range(4)}
    cov = np.diag([0.2, 0.2, 1e-4])
    edges = [
        Edge(ref(v), ref(v + 1), "incremental", between(truth[ref(v)], truth[ref(v + 1)]), cov)
        for v in range(5)
    ]
    edges += [
        Edge(
            ref(v, 2),
            ref(v + 1, 2),
            "incremental",
            between(truth[ref(v, 2)], truth[ref(v + 1, 2)]),
            cov,
        )
        for v in range(3)
    ]
    edges.append(
        Edge(ref(5), ref(3, 2), "inter_robot", between(truth[ref(5)], truth[ref(3, 2)]), cov)
    )
    results = []
    for seed in range(3):
        order = np.random.default_rng(seed).permutation(len(edges))
        graph = PoseGraph()
        graph.set_prior(ref(0), truth[ref(0)])
        for i in order[:4]:
            graph.add_edge(edges[i])
        graph.optimize()  # some edges must wait: robot 2 has no start yet
        graph.set_prior(ref(0, 2), truth[ref(0, 2)])
        for i in order[4:]:
            graph.add_edge(edges[i])
            graph.add_edge(edges[i])  # duplicates change nothing
        graph.optimize()
        assert not graph.pending
        results.append((sorted(graph.accepted), graph.final_estimate()))
    for keys, estimate in results[1:]:
        assert keys == results[0][0]
        for r in estimate:
            assert estimate[r] == pytest.approx(results[0][1][r], abs=1e-6)
    for r, pose in truth.items():
        assert results[0][1][r][:2] == pytest.approx(pose[:2], abs=1e-3)


def test_inter_robot_edge_never_places_a_vertex():
    graph = PoseGraph()
    graph.set_prior(ref(0), (0.0, 0.0, 0.0))
    graph.add_edge(Edge(ref(0), ref(0, 2), "inter_robot", (5.0, 0.0, 0.0), np.eye(3)))
    graph.optimize()
    assert not graph.has_vertex(ref(0, 2))
    assert len(graph.pending) == 1


def test_a_heading_waits_for_its_vertex_and_only_its_newest_joins():
    """Headings of a vertex not placed yet wait, one per vertex: a repeat replaces the
    one waiting instead of piling up beside it."""
    graph = PoseGraph()
    graph.set_prior(ref(0), (0.0, 0.0, 0.0))
    graph.add_heading(ref(1), 0.3, 0.01)
    graph.add_heading(ref(1), 0.2, 0.01)
    graph.optimize()
    assert graph.counters.headings == 0  # vertex 1 is not placed yet
    cov = np.diag([1.0, 1.0, 1.0])  # odometry that knows little of the heading
    graph.add_edge(Edge(ref(0), ref(1), "incremental", (10.0, 0.0, 0.0), cov))
    graph.optimize()
    assert graph.counters.headings == 1
    assert graph.estimate(ref(1))[2] == pytest.approx(0.2, abs=0.01)
