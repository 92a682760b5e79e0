"""Anchors: the owner's current estimate of a vertex its peer holds, on the wire, in the
peer's graph (replacing the vertex's older anchor) and chosen by what moved most."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from uwmap.common.errors import WireError
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import corrections as C
from uwmap.robot_agent.codec import ANCHOR_BYTES, MessageCodec
from uwmap.robot_agent.graph import ANCHOR_INFLATION, Edge, PoseGraph
from uwmap.robot_agent.messages import AnchorMessage

COV = np.diag([0.5, 0.5, 1e-4])
ANCHOR_COV = np.array([[4.0, 1.0, 1e-3], [1.0, 9.0, 2e-3], [1e-3, 2e-3, 1e-5]])


@pytest.fixture(scope="module")
def codec() -> MessageCodec:
    return MessageCodec(robot_ids=[1, 2, 3], frame_shape=(128, 128))


def test_an_anchor_round_trips_in_35_bytes(codec):
    anchor = AnchorMessage(VertexRef(2, 70_000), 123_456, (1234.5, -33.25, 3.1), ANCHOR_COV)
    data = codec.encode(anchor)
    assert len(data) == ANCHOR_BYTES == 35
    back = codec.decode(data)
    assert isinstance(back, AnchorMessage)
    assert (back.ref, back.made_step) == (anchor.ref, anchor.made_step)
    assert np.allclose(back.pose_xyt, anchor.pose_xyt, atol=1e-4)
    assert np.allclose(back.covariance, ANCHOR_COV, rtol=3e-3, atol=1e-8)  # float16 factor
    assert np.linalg.eigvalsh(back.covariance).min() > 0


def test_bad_anchors_are_refused_with_a_reason(codec):
    good = codec.encode(AnchorMessage(VertexRef(2, 7), 9, (1.0, 2.0, 0.5), ANCHOR_COV))
    for cut in range(len(good)):
        with pytest.raises(WireError):
            codec.decode(good[:cut])
    with pytest.raises(WireError, match="bad_length"):
        codec.decode(good + b"\x00")
    with pytest.raises(WireError, match="robot 9"):
        codec.decode(good[:1] + (9).to_bytes(2, "little") + good[3:])
    nan = np.array([np.nan], dtype="<f4").tobytes()
    with pytest.raises(WireError) as error:
        codec.decode(good[:11] + nan + good[15:])
    assert error.value.reason == "non_finite"
    with pytest.raises(ValueError, match="covariance"):
        codec.encode(AnchorMessage(VertexRef(2, 7), 9, (1.0, 2.0, 0.5), np.zeros((3, 3))))


def _chain(graph: PoseGraph, robot: int, n: int, step=(30.0, 0.0, 0.0)) -> None:
    graph.set_prior(VertexRef(robot, 0), (0.0, 0.0, 0.0))
    for v in range(n - 1):
        graph.add_edge(Edge(VertexRef(robot, v), VertexRef(robot, v + 1), "incremental", step, COV))
    graph.optimize()


def _alone(anchor_xyt, covariance, n=6) -> np.ndarray:
    """Vertex n-1 of the chain ``_chain`` builds with one prior on it, solved in batch."""
    graph = gtsam.NonlinearFactorGraph()
    floor = PoseGraph().noise_covariance
    graph.add(
        gtsam.PriorFactorPose2(
            0, gtsam.Pose2(), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.5, 0.5, 0.005]))
        )
    )
    values = gtsam.Values()
    values.insert(0, gtsam.Pose2())
    for v in range(n - 1):
        noise = gtsam.noiseModel.Gaussian.Covariance(floor(COV))
        graph.add(gtsam.BetweenFactorPose2(v, v + 1, gtsam.Pose2(30.0, 0.0, 0.0), noise))
        values.insert(v + 1, gtsam.Pose2(30.0 * (v + 1), 0.0, 0.0))
    noise = gtsam.noiseModel.Gaussian.Covariance(ANCHOR_INFLATION * floor(covariance))
    graph.add(gtsam.PriorFactorPose2(n - 1, gtsam.Pose2(*anchor_xyt), noise))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    pose = result.atPose2(n - 1)
    return np.array([pose.x(), pose.y(), pose.theta()])


def test_a_newer_anchor_replaces_the_older_and_an_older_changes_nothing():
    graph = PoseGraph()
    _chain(graph, 2, 6)
    ref = VertexRef(2, 5)
    assert graph.set_anchor(ref, (150.0, 20.0, 0.0), ANCHOR_COV, made_step=10)
    graph.optimize()
    first = graph.estimate(ref)
    assert first[1] > 2.0  # pulled toward the owner's estimate
    assert graph.set_anchor(ref, (150.0, -20.0, 0.0), ANCHOR_COV, made_step=12)
    assert not graph.set_anchor(ref, (150.0, 90.0, 0.0), ANCHOR_COV, made_step=11)
    graph.optimize()
    # as if only the newest had ever been there: the older one's factor is gone
    assert np.allclose(graph.estimate(ref), _alone((150.0, -20.0, 0.0), ANCHOR_COV), atol=0.1)
    final = graph.final_estimate()
    assert np.allclose(final[ref], _alone((150.0, -20.0, 0.0), ANCHOR_COV), atol=1e-3)
    assert graph.counters.anchors == 2


def test_an_anchor_waits_for_its_vertex_and_survives_a_restart():
    graph = PoseGraph()
    _chain(graph, 2, 3)
    ref = VertexRef(2, 5)
    graph.set_anchor(ref, (150.0, 20.0, 0.0), ANCHOR_COV, made_step=3)
    graph.optimize()
    assert not graph.has_vertex(ref) and graph.counters.anchors == 0
    for v in range(2, 5):
        graph.add_edge(
            Edge(VertexRef(2, v), VertexRef(2, v + 1), "incremental", (30.0, 0.0, 0.0), COV)
        )
    graph.optimize()
    expected = _alone((150.0, 20.0, 0.0), ANCHOR_COV)
    assert graph.counters.anchors == 1
    assert np.allclose(graph.estimate(ref), expected, atol=0.1)
    graph._restart()  # a batch solve and a fresh iSAM2 keep the anchor, and can replace it
    pose = graph._isam.calculateEstimatePose2(ref.key)
    assert np.allclose((pose.x(), pose.y(), pose.theta()), expected, atol=1e-3)
    graph.set_anchor(ref, (150.0, -20.0, 0.0), ANCHOR_COV, made_step=4)
    graph.optimize()
    assert np.allclose(graph.estimate(ref), _alone((150.0, -20.0, 0.0), ANCHOR_COV), atol=0.1)


def test_the_ledger_picks_what_moved_most_and_counts_its_neighbours_dragged_along():
    ledger = C.AnchorLedger(footprint_px=128.0)
    assert ledger.min_move_px == 128.0 * C.MIN_MOVE_FOOTPRINTS
    ids = list(range(0, 40))
    xy = np.column_stack([np.arange(40) * 30.0, np.zeros(40)])
    for v in (0, 10, 15, 20, 35):
        ledger.note_told(v, xy[v])
    assert ledger.most_moved(ids, xy) is None  # nothing moved
    moved = xy.copy()
    moved[10:25, 1] = 3.0 * ledger.min_move_px  # a loop moved a stretch of the trajectory
    moved[35, 1] = 0.5 * ledger.min_move_px  # too little to be worth an anchor
    first = ledger.most_moved(ids, moved)
    assert first in (10, 15, 20)
    ledger.note_anchor(first, ids, moved)
    second = ledger.most_moved(ids, moved)
    assert second in (10, 15, 20) and second != first
    assert abs(second - first) >= C.REACH // 2  # a neighbour counts as mostly told
    for vertex in (10, 15, 20):
        ledger.note_anchor(vertex, ids, moved)
    assert ledger.most_moved(ids, moved) is None
    assert ledger.most_moved([], np.zeros((0, 2))) is None


def test_the_ledger_spends_at_most_its_share_of_the_link():
    ledger = C.AnchorLedger(footprint_px=128.0)
    capacity, cost = 40.0, 40.0
    affordable = 0
    for _ in range(100):
        if ledger.earn(capacity, cost):
            ledger.spend(cost)
            affordable += 1
    assert affordable == pytest.approx(100 * C.SHARE, abs=1)


@pytest.mark.parametrize(
    ("strategy", "corrections", "sent"),
    [
        ("gain", "auto", False),
        ("multi", "auto", False),
        ("multi", "on", True),
        ("gain", "on", True),
        ("gain", "off", False),
    ],
)
def test_the_mission_says_who_corrects(strategy, corrections, sent):
    from uwmap.mission.loading import load_mission
    from uwmap.robot_agent.build import build_agent, sends_corrections

    overrides = [f"strategy.name={strategy}", f"strategy.corrections={corrections}"]
    mission = load_mission(overrides=overrides)
    assert sends_corrections(mission) is sent
    assert build_agent(mission, mission.robot_ids[0]).corrections is sent


def _peer_chain(graph: PoseGraph, turn: float) -> list[Edge]:
    """Robot 2's chain as a peer is told it: a Start and two composed segments."""
    graph.set_prior(VertexRef(2, 0), (0.0, 0.0, 0.0))
    segments = [
        Edge(VertexRef(2, 0), VertexRef(2, 5), "loop", (150.0, 0.0, turn), 5 * COV),
        Edge(VertexRef(2, 5), VertexRef(2, 9), "loop", (120.0, 0.0, 0.0), 4 * COV),
    ]
    for edge in segments:
        graph.add_edge(edge)
    graph.optimize()
    return segments


def test_a_revision_takes_the_place_of_the_edge_it_revises():
    revised_graph, fresh = PoseGraph(), PoseGraph()
    first, _ = _peer_chain(revised_graph, turn=0.05)
    _peer_chain(fresh, turn=0.0)  # as if told the revised mean from the start
    revision = Edge(first.from_ref, first.to_ref, first.kind, (150.0, 0.0, 0.0), first.covariance)
    assert revised_graph.revise_edge(revision, made_step=7)
    assert not revised_graph.revise_edge(first, made_step=6)  # an older one changes nothing
    revised_graph.optimize()
    end = VertexRef(2, 9)
    assert revised_graph.counters.revisions == 1
    assert np.allclose(revised_graph.estimate(end), fresh.estimate(end), atol=1e-3)
    assert revised_graph.accepted[first.key].measurement == (150.0, 0.0, 0.0)
    assert np.allclose(revised_graph.final_estimate()[end], fresh.final_estimate()[end], atol=1e-6)
    revised_graph._restart()  # a fresh iSAM2 holds the revision, and takes the next one
    again = Edge(first.from_ref, first.to_ref, first.kind, (150.0, 0.0, -0.05), first.covariance)
    assert revised_graph.revise_edge(again, made_step=8)
    revised_graph.optimize()
    assert revised_graph.estimate(end)[1] < -5.0  # turned the other way now


def test_a_revision_of_an_edge_not_held_yet_is_the_edge():
    graph = PoseGraph()
    graph.set_prior(VertexRef(2, 0), (0.0, 0.0, 0.0))
    edge = Edge(VertexRef(2, 0), VertexRef(2, 5), "loop", (150.0, 0.0, 0.0), 5 * COV)
    assert graph.revise_edge(edge, made_step=3)
    graph.optimize()
    assert np.allclose(graph.estimate(VertexRef(2, 5)), (150.0, 0.0, 0.0), atol=1e-6)
    told_late = Edge(edge.from_ref, edge.to_ref, edge.kind, (150.0, 9.0, 0.1), edge.covariance)
    assert not graph.add_edge(told_late)  # the first telling, arriving after: a conflict
    graph.optimize()
    assert np.allclose(graph.estimate(VertexRef(2, 5)), (150.0, 0.0, 0.0), atol=1e-6)


@pytest.mark.parametrize("dx_px", [40.0, 900.0])  # compact, and too long for it: whole
def test_a_revision_round_trips_compact_or_whole(codec, dx_px):
    from uwmap.robot_agent.codec import REVISION_BYTES
    from uwmap.robot_agent.messages import RevisionMessage, similarity_update

    update = similarity_update(
        VertexRef(2, 10),
        VertexRef(2, 35),
        dx_px=dx_px,
        dy_px=-3.5,
        rotation_rad=0.2,
        log_scale=0.01,
        covariance=np.diag([2.0, 3.0, 1e-3, 1e-4]),
    )
    data = codec.encode(RevisionMessage(update, 77))
    assert len(data) == (REVISION_BYTES if dx_px < 512 else 5 + len(codec.encode(update)))
    back = codec.decode(data)
    assert isinstance(back, RevisionMessage) and back.made_step == 77
    assert back.update.edge_key == update.edge_key
    assert np.allclose(back.update.similarity()[:4], update.similarity()[:4], atol=1e-2)
    for cut in range(len(data)):
        with pytest.raises(WireError):
            codec.decode(data[:cut])
    with pytest.raises(WireError, match="bad_revision"):
        codec.decode(
            data[:5] + codec.encode(AnchorMessage(VertexRef(2, 7), 9, (1, 2, 0), ANCHOR_COV))
        )


def test_the_segment_revised_is_the_one_furthest_off():
    from uwmap.robot_agent.odometry import PeerChain

    step = (30.0, 0.0, 0.0)
    parents = {}
    for v in range(1, 13):
        edge = Edge(VertexRef(1, v - 1), VertexRef(1, v), "incremental", step, COV)
        parents[v] = (edge, (30.0, 0.0, 0.0, 0.0, np.diag([0.1, 0.1, 1e-4, 1e-4])))
    chain = PeerChain(1)
    for key in (4, 8, 12):  # three segments told, composed from the backbone
        assert chain.update_to(key, parents, reference_scale=1.0) is not None
    assert set(chain.segments) == {4, 8, 12}
    ids = list(range(13))
    poses = np.column_stack([np.arange(13) * 30.0, np.zeros(13), np.zeros(13)])
    kwargs = {"lever_px": 100.0, "min_px": 2.0}
    assert chain.most_off(ids, poses, **kwargs) is None  # as told
    poses[5:, 1] += 3.0  # segment 4 -> 8 now holds a 3 px sidestep
    poses[9:, 1] += 6.0  # and 8 -> 12 twice that
    assert chain.most_off(ids, poses, **kwargs) == 12
    relative = gtsam.Pose2(*poses[8]).between(gtsam.Pose2(*poses[12]))
    revised = chain.revise(12, relative, reference_scale=1.0)
    assert np.allclose(revised.similarity()[:3], (120.0, 6.0, 0.0), atol=1e-4)
    assert np.allclose(revised.similarity()[4], chain.segments[12][2].similarity()[4])
    assert chain.most_off(ids, poses, **kwargs) == 8  # 12 is as told now
    chain.revise(8, gtsam.Pose2(*poses[4]).between(gtsam.Pose2(*poses[8])), reference_scale=1.0)
    assert chain.most_off(ids, poses, **kwargs) is None  # all as told now
    poses[9:, 1] -= 1.0  # segment 8 -> 12 off by 1 px again: under the 2 px asked
    assert chain.most_off(ids, poses, **kwargs) is None
    poses[9:, 1] -= 4.0  # and by 5 px
    assert chain.most_off(ids, poses, **kwargs) == 12
