"""The lean encodings and the accounting of the acoustic envelope: header-less images on
the wire, composed odometry, graph completeness, and what counts as over capacity."""

from __future__ import annotations

import json

import gtsam
import numpy as np
import pytest

from uwmap.common.errors import WireError
from uwmap.common.vertex import VertexRef
from uwmap.launch.link_summary import LinkTable
from uwmap.launch.results import graph_completeness
from uwmap.robot_agent import codec as C
from uwmap.robot_agent import updates as U
from uwmap.robot_agent.graph import Edge
from uwmap.robot_agent.messages import ImageMessage
from uwmap.robot_agent.odometry import PeerChain, compose

FRAME = (128, 128)


def _frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.normal(128, 40, (32, 32)).astype(np.float32)
    import cv2

    return np.clip(cv2.resize(noise, FRAME[::-1], interpolation=cv2.INTER_CUBIC), 0, 255).astype(
        np.uint8
    )


def test_a_lean_image_arrives_as_the_same_jpeg_and_330_bytes_shorter() -> None:
    full = C.MessageCodec(robot_ids=[1, 2], frame_shape=FRAME)
    lean = C.MessageCodec(robot_ids=[1, 2], frame_shape=FRAME, lean_images=True)
    jpeg = C.encode_jpeg(_frame(3), 30)
    message = ImageMessage(VertexRef(2, 7), jpeg, 30)
    short, whole = lean.encode(message), full.encode(message)
    assert short[0] == C.IMAGE_LEAN and whole[0] == C.IMAGE
    assert len(whole) - len(short) == 330 + C.IMAGE_OVERHEAD_BYTES - 8
    decoded = lean.decode(short)
    assert decoded.jpeg == jpeg and decoded.ref == VertexRef(2, 7)  # bit for bit
    # without the quality the header cannot be rebuilt: the whole JPEG goes
    assert lean.encode(ImageMessage(VertexRef(2, 7), jpeg))[0] == C.IMAGE


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda b: b[:7] + bytes([0]) + b[8:], "bad_quality"),
        (lambda b: b[:7] + bytes([101]) + b[8:], "bad_quality"),
        (lambda b: b[:1] + (99).to_bytes(2, "little") + b[3:], "unknown_robot"),
        (lambda b: b[:8], "truncated"),
        (lambda b: b[:8] + b"\x00" * 2_000_000, "bad_jpeg"),  # a scan beyond any frame
    ],
)
def test_a_bad_lean_image_is_refused_by_reason(mutate, reason: str) -> None:
    # (a scan read with another quality's tables still decodes: to the wrong picture,
    # which registration then fails to match; the codec cannot tell)
    lean = C.MessageCodec(robot_ids=[1, 2], frame_shape=FRAME, lean_images=True)
    good = lean.encode(ImageMessage(VertexRef(2, 7), C.encode_jpeg(_frame(4), 30), 30))
    with pytest.raises(WireError) as error:
        lean.decode(mutate(good))
    assert error.value.reason == reason


def _chain(n: int, seed: int = 0) -> tuple[list[gtsam.Pose2], list[Edge], list[U.Similarity]]:
    rng = np.random.default_rng(seed)
    poses = [gtsam.Pose2(100.0, 50.0, 0.3)]
    for _ in range(n):
        step = gtsam.Pose2(30 + rng.normal(), rng.normal(), 0.05 * rng.normal())
        poses.append(poses[-1].compose(step))
    edges, similarities = [], []
    for i in range(n):
        rel = poses[i].between(poses[i + 1])
        cov = np.diag([0.05, 0.04, 1e-4])
        edges.append(
            Edge(
                VertexRef(1, i),
                VertexRef(1, i + 1),
                "incremental",
                (rel.x(), rel.y(), rel.theta()),
                cov,
            )
        )
        cov4 = np.zeros((4, 4))
        cov4[:3, :3], cov4[3, 3] = cov, 1e-6
        similarities.append((rel.x(), rel.y(), rel.theta(), 0.0, cov4))
    return poses, edges, similarities


def test_composed_odometry_is_the_chain_and_its_covariance_the_propagated_one() -> None:
    poses, edges, _ = _chain(6)
    (x, y, theta), covariance = compose(edges)
    truth = poses[0].between(poses[-1])
    assert (x, y, theta) == pytest.approx((truth.x(), truth.y(), truth.theta()), abs=1e-9)
    rng = np.random.default_rng(1)
    samples = []
    for _ in range(3000):
        pose = gtsam.Pose2()
        for edge in edges:
            noise = gtsam.Pose2.Expmap(rng.multivariate_normal(np.zeros(3), edge.covariance))
            pose = pose.compose(gtsam.Pose2(*edge.measurement)).compose(noise)
        samples.append(gtsam.Pose2.Logmap(truth.between(pose)))
    sampled = np.cov(np.array(samples).T)
    assert np.allclose(covariance, sampled, rtol=0.15, atol=2e-3)


def test_a_peer_is_told_what_it_needs_to_place_a_vertex() -> None:
    _, edges, similarities = _chain(8)
    parents = {e.to_ref.vertex: (e, s) for e, s in zip(edges, similarities, strict=True)}
    chain = PeerChain(robot=1)
    one = chain.update_to(1, parents, reference_scale=1.0)  # one edge: as registered
    assert one == U.update_of(edges[0], similarities[0]) and chain.last_chain == edges[:1]
    composed = chain.update_to(6, parents, reference_scale=1.0)  # 1 -> 6: five edges
    assert composed.from_ref == VertexRef(1, 1) and composed.to_ref == VertexRef(1, 6)
    assert chain.last_chain == edges[1:6] and chain.knows(6) and not chain.knows(4)
    edge = U.edge_of(composed, reference_scale=1.0)
    (x, y, theta), _ = compose(edges[1:6])
    assert edge.measurement == pytest.approx((x, y, theta), abs=1e-3)  # float32 on the wire
    assert chain.update_to(6, parents, reference_scale=1.0) is None  # it can already
    assert chain.update_to(12, parents, reference_scale=1.0) is None  # not on the backbone


def test_a_composed_update_carries_the_senders_estimate_with_the_chains_covariance() -> None:
    _, edges, similarities = _chain(8)
    parents = {e.to_ref.vertex: (e, s) for e, s in zip(edges, similarities, strict=True)}
    (x, y, theta), covariance = compose(edges[:6])
    # the sender's estimate, which its own loops moved off the chain's composition
    estimates = {0: np.zeros(3), 6: np.array([x + 4.0, y - 3.0, theta + 0.02])}
    chain = PeerChain(robot=1)
    composed = chain.update_to(6, parents, reference_scale=1.0, estimate=estimates.get)
    edge = U.edge_of(composed, reference_scale=1.0)
    assert edge.measurement == pytest.approx((x + 4.0, y - 3.0, theta + 0.02), abs=1e-3)
    assert np.allclose(edge.covariance, covariance, rtol=1e-3, atol=1e-6)
    # an own vertex the sender has no estimate of yet: the composition itself
    fallback = PeerChain(robot=1).update_to(6, parents, reference_scale=1.0, estimate={}.get)
    assert U.edge_of(fallback, reference_scale=1.0).measurement == pytest.approx(
        (x, y, theta), abs=1e-3
    )


def test_graph_completeness_counts_what_each_peer_confirmed() -> None:
    def holding(created: int, confirmed: dict[str, int]) -> dict:
        return {"edges_created": created, "edges_confirmed_by": confirmed}

    counters = {
        1: {"graph_at_last_frame": holding(10, {"2": 4}), "graph_at_end": holding(10, {"2": 10})},
        2: {"graph_at_last_frame": holding(5, {"1": 5}), "graph_at_end": holding(6, {"1": 6})},
    }
    got = graph_completeness(counters)
    # at the last frame robot 2 holds its 5 and 4 of robot 1's 10: 9 of 15
    assert got["at_last_frame"] == pytest.approx(9 / 15)
    assert got["after_drain"] == 1.0
    assert graph_completeness({1: {"graph_at_end": None}}) == {
        "at_last_frame": None,
        "after_drain": None,
    }


def test_a_line_of_37_5_bytes_a_step_may_carry_38_in_one_step_but_not_more_in_all() -> None:
    def table(sent: list[int]) -> LinkTable:
        steps = len(sent)
        return LinkTable(
            np.arange(steps),
            ["1-2"],
            np.array(sent, dtype=float)[:, None],
            np.full((steps, 1), 37.5),
            False,
        )

    assert table([37, 38, 37, 38]).summary()["over_capacity_steps"] == 0
    assert table([39, 30]).summary()["over_capacity_steps"] == 1  # 39 whole bytes in a step
    assert table([38, 38, 0]).summary()["over_capacity_steps"] == 2  # 76 > 75 by step 2


def test_a_half_image_is_a_third_of_the_bytes_and_comes_back_at_the_frame_size() -> None:
    import cv2

    lean = C.MessageCodec(robot_ids=[1, 2], frame_shape=FRAME, lean_images=True)
    frame = _frame(5)
    whole = lean.encode(ImageMessage(VertexRef(2, 3), C.encode_jpeg(frame, 30), 30))
    small = cv2.resize(frame, (64, 64), interpolation=cv2.INTER_AREA)
    half = lean.encode(ImageMessage(VertexRef(2, 3), C.encode_jpeg(small, 50), 50, reduction=2))
    assert half[0] == C.IMAGE_LEAN_HALF and len(half) < 0.6 * len(whole)
    message = lean.decode(half)
    assert message.reduction == 2 and message.jpeg_quality == 50
    restored = lean.frame_of(message)
    assert restored.shape == FRAME
    # the texture (contrast ~40 grey levels) comes back, less its finest detail
    assert np.abs(restored.astype(float) - frame.astype(float)).mean() < 8.0
    with pytest.raises(ValueError):  # a half image has no whole-JPEG form
        C.MessageCodec(robot_ids=[1, 2], frame_shape=FRAME).encode(
            ImageMessage(VertexRef(2, 3), C.encode_jpeg(small, 50), None, reduction=2)
        )


def test_the_link_summary_reads_a_shared_channel_as_one_channel(tmp_path):
    from uwmap.common.run_layout import LINK_STATS_FILE
    from uwmap.launch.link_summary import load_link_table

    def row(kind, step, sent, capacity, a=0, b=0):
        return {
            "kind": kind,
            "a": a,
            "b": b,
            "step": step,
            "sent_bytes": sent,
            "capacity_bytes": capacity,
        }

    rows = [row(1, 0, 0, 0.0), row(2, 0, 0, 0.0)]  # the shared channel and refusals
    rows += [row(1, s, 300, 600.0) for s in (1, 2)] + [row(2, s, 0, 0.0) for s in (1, 2)]
    (tmp_path / LINK_STATS_FILE).write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    summary = load_link_table(tmp_path).summary()
    assert summary["channels"] == 1
    assert summary["capacity_bytes_per_channel_step"] == 600.0
    assert summary["times_capacity_mean"] == pytest.approx(200 / 600)  # steps 0, 1, 2
