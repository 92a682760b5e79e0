"""A loop or inter-robot edge can wait for the next optimize: placed now, gated then."""

from __future__ import annotations

import gtsam
import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import graph as graph_module
from uwmap.robot_agent.graph import Edge, PoseGraph

COV = np.diag([0.1, 0.1, 1e-4])


def test_gated_edges_wait_for_the_next_optimize_when_asked():
    graph = PoseGraph()
    graph.set_prior(VertexRef(1, 0), (0.0, 0.0, 0.0))
    graph.set_prior(VertexRef(2, 0), (0.0, 50.0, 0.0))
    for v in range(3):
        graph.add_edge(
            Edge(VertexRef(1, v), VertexRef(1, v + 1), "incremental", (30.0, 0.0, 0.0), COV)
        )
    graph.optimize()
    inter = Edge(VertexRef(1, 3), VertexRef(2, 0), "inter_robot", (-90.0, 50.0, 0.0), COV)
    outlier = Edge(VertexRef(1, 0), VertexRef(1, 3), "loop", (10.0, 0.0, 1.0), COV)
    graph.add_edge(inter)
    graph.add_edge(outlier)
    graph.add_edge(Edge(VertexRef(1, 3), VertexRef(1, 4), "incremental", (30.0, 0.0, 0.0), COV))
    accepted = graph.optimize(gate=False)
    assert [e.kind for e in accepted] == ["incremental"]  # the new vertex is placed
    assert graph.has_vertex(VertexRef(1, 4))
    assert set(graph.pending) == {inter.key, outlier.key}  # nothing gated yet
    assert not graph.add_edge(inter)  # still known: a repeat is a duplicate
    accepted = graph.optimize()
    assert [e.key for e in accepted] == [inter.key]
    assert graph.rejected == {outlier.key: "mahalanobis"}
    assert not graph.pending


def test_the_graph_counts_its_updates_and_what_they_re_eliminated():
    graph = PoseGraph()
    graph.set_prior(VertexRef(1, 0), (0.0, 0.0, 0.0))
    graph.add_edge(Edge(VertexRef(1, 0), VertexRef(1, 1), "incremental", (30.0, 0.0, 0.0), COV))
    graph.optimize()
    assert graph.counters.updates == 1
    assert graph.counters.reeliminated == 2  # both vertices, first time


def test_a_vertex_placed_before_the_solve_has_the_pose_and_marginal_the_solve_gives():
    graph = PoseGraph()
    graph.set_prior(VertexRef(1, 0), (0.0, 0.0, 0.0))
    turn = (30.0, 2.0, 0.05)
    for v in range(3):
        graph.add_edge(Edge(VertexRef(1, v), VertexRef(1, v + 1), "incremental", turn, COV))
    graph.optimize()
    graph.add_edge(Edge(VertexRef(1, 3), VertexRef(1, 4), "incremental", turn, COV))
    backwards = Edge(VertexRef(1, 6), VertexRef(1, 5), "skip", (-30.0, -2.0, -0.05), COV)
    graph.add_edge(Edge(VertexRef(1, 4), VertexRef(1, 6), "skip", (60.0, 0.0, 0.1), COV))
    graph.add_edge(backwards)
    updates = graph.counters.updates
    graph.optimize(gate=False)
    assert graph.counters.updates == updates  # placed, not solved
    placed = {v: graph.estimate(VertexRef(1, v)) for v in (4, 5, 6)}
    marginals = {v: graph.covariance(VertexRef(1, v)) for v in (4, 5, 6)}
    assert graph.optimize() == []  # nothing new to accept: the placed edges came before
    assert graph.counters.updates == updates + 1
    for v in (4, 6):  # held by one edge each: the solve leaves them where they were placed
        assert np.allclose(graph.estimate(VertexRef(1, v)), placed[v], atol=1e-9)
        assert np.allclose(graph.covariance(VertexRef(1, v)), marginals[v], rtol=1e-6)
    # and vertex 5, placed back from 6 by the inverse of its edge
    assert np.allclose(graph.estimate(VertexRef(1, 5)), placed[5], atol=1e-9)
    assert np.allclose(graph.covariance(VertexRef(1, 5)), marginals[5], rtol=1e-6)
    assert set(graph.accepted) >= {backwards.key}


def test_when_the_solve_fails_the_vertices_placed_for_it_are_unplaced_again(monkeypatch):
    graph = PoseGraph()
    graph.set_prior(VertexRef(1, 0), (0.0, 0.0, 0.0))
    graph.optimize()

    class NothingSolves:
        def update(self, factors, values, params=None):
            raise RuntimeError("indeterminate")

    def batch_fails_too() -> None:
        raise RuntimeError("indeterminate")

    edge = Edge(VertexRef(1, 0), VertexRef(1, 1), "incremental", (30.0, 0.0, 0.0), COV)
    graph.add_edge(edge)
    graph.optimize(gate=False)
    assert graph.has_vertex(VertexRef(1, 1))
    graph._isam = NothingSolves()  # the graph starts a fresh one from what it keeps
    monkeypatch.setattr(graph, "_restart", batch_fails_too)
    assert graph.optimize() == []
    assert not graph.has_vertex(VertexRef(1, 1))
    assert graph.rejected == {edge.key: "unsolvable"}
    assert graph.vertices() == [VertexRef(1, 0)]
    assert graph.positions(1)[0] == [0]


def _step_with_deep_edges() -> PoseGraph:
    """Two robots' chains, then a step that moves both on with a loop and an inter-robot
    edge far back (each a little off what the odometry says)."""
    graph = PoseGraph()
    step = gtsam.Pose2(20.0, 0.3, 0.01)
    chain = [gtsam.Pose2()]
    for _ in range(12):
        chain.append(chain[-1].compose(step))
    for robot, y in ((1, 0.0), (2, 60.0)):
        graph.set_prior(VertexRef(robot, 0), (0.0, y, 0.0))
        for v in range(12):
            graph.add_edge(
                Edge(
                    VertexRef(robot, v),
                    VertexRef(robot, v + 1),
                    "incremental",
                    (20.0, 0.3, 0.01),
                    COV,
                )
            )
    graph.optimize()
    for robot in (1, 2):
        graph.add_edge(
            Edge(VertexRef(robot, 12), VertexRef(robot, 13), "incremental", (20.0, 0.0, 0.0), COV)
        )
    loop = chain[2].between(chain[11])
    graph.add_edge(
        Edge(
            VertexRef(1, 2), VertexRef(1, 11), "loop", (loop.x() + 1.0, loop.y(), loop.theta()), COV
        )
    )
    inter = chain[3].between(gtsam.Pose2(0.0, 60.0, 0.0).compose(chain[4]))
    graph.add_edge(
        Edge(
            VertexRef(1, 3),
            VertexRef(2, 4),
            "inter_robot",
            (inter.x(), inter.y() - 1.0, inter.theta()),
            COV,
        )
    )
    assert [e.kind for e in graph.optimize(gate=False)] == ["incremental", "incremental"]
    assert sorted(e.kind for e in graph.optimize()) == ["inter_robot", "loop"]
    return graph


def test_only_a_steps_new_vertices_go_on_top_and_the_solution_is_iSAM2s_own(monkeypatch):
    """The step's update orders only its new vertices last, not the old ones its loop and
    inter-robot edges reach (iSAM2's default): the estimate and the marginals are the same."""

    ours = _step_with_deep_edges()
    monkeypatch.setattr(graph_module, "_new_on_top", lambda values: gtsam.ISAM2UpdateParams())
    default = _step_with_deep_edges()
    for ref in ours.vertices():
        assert np.allclose(ours.estimate(ref), default.estimate(ref), atol=1e-9)
    for robot in (1, 2):
        new = VertexRef(robot, 13)
        assert np.allclose(ours._marginals[new], default._marginals[new], rtol=1e-9, atol=1e-12)
        assert np.allclose(ours.covariance(new), default.covariance(new), rtol=1e-9, atol=1e-12)
        # read jointly after the solve, as iSAM2 gives each alone
        alone = ours._isam.marginalCovariance(new.key)
        assert np.allclose(ours._marginals[new], alone, rtol=1e-9, atol=1e-12)
    old = VertexRef(1, 3)
    assert np.allclose(ours.covariance(old), default.covariance(old), rtol=1e-9, atol=1e-12)
