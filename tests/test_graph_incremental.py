"""A loop or inter-robot edge can wait for the next optimize: placed now, gated then."""

from __future__ import annotations

import numpy as np

from uwmap.common.vertex import VertexRef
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
