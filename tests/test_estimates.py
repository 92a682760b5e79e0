"""The estimate table reads poses from the solver when asked, exactly as a whole read."""

from __future__ import annotations

import gtsam
import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.estimates import EstimateTable
from uwmap.robot_agent.graph import Edge, PoseGraph


def _chain_with_loop(n: int) -> PoseGraph:
    graph = PoseGraph(robust_k=1e9)
    graph.set_prior(VertexRef(1, 0), (0.0, 0.0, 0.0))
    cov = np.diag([1.0, 1.0, 1e-4])
    for v in range(n - 1):
        graph.add_edge(
            Edge(VertexRef(1, v), VertexRef(1, v + 1), "incremental", (10.0, 0.0, 0.01), cov)
        )
    graph.optimize()
    # a loop that disagrees with the chain moves every vertex
    graph.add_edge(
        Edge(VertexRef(1, 0), VertexRef(1, n - 1), "loop", (10.0 * (n - 1) + 2.0, 0.0, 0.0), cov)
    )
    graph.optimize()
    return graph


def test_poses_read_lazily_equal_the_whole_estimate_bit_for_bit():
    graph = _chain_with_loop(12)
    whole = gtsam.utilities.extractPose2(graph._isam.calculateEstimate())  # key order
    one = graph.estimate(VertexRef(1, 5))  # one row, read alone
    _, xy = graph.positions(1)  # the rest
    assert np.array_equal(one, whole[5])
    assert np.array_equal(xy, whole[:, :2])
    assert graph.accepted[(VertexRef(1, 0), VertexRef(1, 11))].kind == "loop"


def test_few_rows_are_read_one_by_one_many_at_once():
    refs = [VertexRef(r, v) for r in (1, 2) for v in range(8)]
    table = EstimateTable()
    table.add(refs, [(0.0, 0.0, 0.0)] * len(refs))
    truth = {ref.key: (float(ref.robot), float(ref.vertex), 0.5) for ref in refs}
    calls = {"one": 0, "all": 0}

    def read_one(key: int) -> tuple[float, float, float]:
        calls["one"] += 1
        return truth[key]

    def read_all() -> gtsam.Values:
        calls["all"] += 1
        values = gtsam.Values()
        for key, xyt in truth.items():
            values.insert(key, gtsam.Pose2(*xyt))
        return values

    table.stale(read_one, read_all)
    assert table.held()[refs[3]].tolist() == [0.0, 0.0, 0.0]  # held: nothing read
    assert table.get(refs[3]).tolist() == [1.0, 3.0, 0.5]
    assert table.get(refs[3]).tolist() == [1.0, 3.0, 0.5]  # read once
    assert calls == {"one": 1, "all": 0}
    ids, xy = table.positions(2)  # 8 more rows: past a quarter of 16, so all at once
    assert calls == {"one": 1, "all": 1}
    assert ids == list(range(8)) and xy[:, 1].tolist() == list(range(8))
    table.positions(1)
    assert calls == {"one": 1, "all": 1}  # fresh until the solver changes again
    table.stale(read_one, read_all)
    table.get(refs[0])
    assert calls == {"one": 2, "all": 1}


def test_a_robots_positions_include_the_vertices_placed_after_it_was_last_asked():
    graph = _chain_with_loop(6)
    assert graph.positions(1)[0] == list(range(6))
    assert graph.positions(2)[0] == []
    graph.set_prior(VertexRef(2, 0), (0.0, 50.0, 0.0))
    cov = np.diag([1.0, 1.0, 1e-4])
    graph.add_edge(Edge(VertexRef(1, 5), VertexRef(1, 6), "incremental", (10.0, 0.0, 0.0), cov))
    graph.optimize()
    ids, xy = graph.positions(1)
    assert ids == list(range(7))
    whole = gtsam.utilities.extractPose2(graph._isam.calculateEstimate())
    assert np.array_equal(xy, whole[:7, :2])  # robot 1's keys sort before robot 2's
    assert graph.positions(2)[0] == [0]


def test_after_an_update_whose_spell_read_every_row_the_next_of_its_kind_reads_all_at_once():
    refs = [VertexRef(r, v) for r in (1, 2, 3, 4) for v in range(4)]
    table = EstimateTable()
    table.add(refs, [(0.0, 0.0, 0.0)] * len(refs))
    calls = {"one": 0, "all": 0}

    def read_one(key: int) -> tuple[float, float, float]:
        calls["one"] += 1
        return (1.0, 2.0, 0.0)

    def read_all() -> gtsam.Values:
        calls["all"] += 1
        values = gtsam.Values()
        for ref in refs:
            values.insert(ref.key, gtsam.Pose2(1.0, 2.0, 0.0))
        return values

    def spell(kind: str, robots: tuple[int, ...]) -> dict[str, int]:
        calls.update(one=0, all=0)
        table.stale(read_one, read_all, kind)
        for robot in robots:
            table.positions(robot)
        return dict(calls)

    assert spell("gating", (1, 2, 3, 4)) == {"one": 4, "all": 1}  # a quarter, then the rest
    assert spell("placing", (1,)) == {"one": 4, "all": 0}
    assert spell("gating", (1, 2, 3, 4)) == {"one": 0, "all": 1}  # all at once this time
    assert spell("placing", (1,)) == {"one": 4, "all": 0}  # still few after this kind
    assert table.positions(2)[1].tolist() == [[1.0, 2.0]] * 4


def test_a_whole_read_puts_each_pose_in_its_row_however_the_rows_came():
    rng = np.random.default_rng(5)
    table = EstimateTable()
    refs: list[VertexRef] = []
    for _ in range(40):  # batches of new rows, robots and indices out of key order
        batch = {VertexRef(int(rng.integers(1, 9)), int(rng.integers(0, 10_000))) for _ in range(5)}
        batch -= set(refs)
        refs += sorted(batch, key=lambda r: -r.key)
        table.add(sorted(batch, key=lambda r: -r.key), [(0.0, 0.0, 0.0)] * len(batch))
    values = gtsam.Values()
    for ref in refs:
        values.insert(ref.key, gtsam.Pose2(float(ref.robot), float(ref.vertex), 0.25))
    table.set_from_values(values)
    held = table.held()
    assert all(held[r].tolist() == [float(r.robot), float(r.vertex), 0.25] for r in refs)
