"""Wire codec: sizes, exact round trips, and every malformed input raising WireError."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwmap.common.errors import WireError
from uwmap.robot_agent import compact
from uwmap.robot_agent.codec import (
    DENSE,
    IMAGE_OVERHEAD_BYTES,
    START_BYTES,
    MessageCodec,
    encode_jpeg,
)
from uwmap.robot_agent.messages import (
    HeadingMessage,
    ImageMessage,
    StartMessage,
    UpdateMessage,
    VertexRef,
    similarity_update,
)

ROBOTS = (1, 2, 3, 4)
FRAME = (128, 128)


@pytest.fixture(scope="module")
def codec() -> MessageCodec:
    return MessageCodec(robot_ids=ROBOTS, frame_shape=FRAME)


@pytest.fixture(scope="module")
def compact_codec() -> MessageCodec:
    return MessageCodec(robot_ids=ROBOTS, frame_shape=FRAME, compact_updates=True)


def registration_covariance(rng: np.random.Generator) -> np.ndarray:
    """A full 4x4 covariance over (dx, dy, rotation, log_scale) at realistic magnitudes."""
    sigmas = np.array([0.1, 0.12, 2e-3, 5e-3]) * rng.uniform(0.5, 3.0, 4)
    a = rng.normal(size=(4, 4))
    spd = a @ a.T + 4 * np.eye(4)
    scale = 1 / np.sqrt(np.diag(spd))
    correlation = spd * np.outer(scale, scale)
    return correlation * np.outer(sigmas, sigmas)


def registration_edge(rng: np.random.Generator, consecutive: bool = True) -> UpdateMessage:
    from_ref = VertexRef(int(rng.choice(ROBOTS)), int(rng.integers(0, 1000)))
    to_ref = (
        VertexRef(from_ref.robot, from_ref.vertex + 1)
        if consecutive
        else VertexRef(int(rng.choice(ROBOTS)), int(rng.integers(1000, 2000)))
    )
    return similarity_update(
        from_ref,
        to_ref,
        dx_px=float(rng.uniform(-60, 60)),
        dy_px=float(rng.uniform(-60, 60)),
        rotation_rad=float(rng.uniform(-math.pi, math.pi)),
        log_scale=float(rng.uniform(-0.2, 0.2)),
        covariance=registration_covariance(rng),
    )


@pytest.fixture(scope="module")
def jpeg() -> bytes:
    rng = np.random.default_rng(3)
    texture = rng.normal(128, 30, FRAME).clip(0, 255).astype(np.uint8)
    return encode_jpeg(texture, 30)


def valid_messages(jpeg: bytes) -> list:
    rng = np.random.default_rng(7)
    return [
        StartMessage(2, (1500.5, 800.25, 0.0), (0.0, 0.0, math.sin(0.3), math.cos(0.3))),
        registration_edge(rng),
        registration_edge(rng, consecutive=False),
        ImageMessage(VertexRef(3, 17), jpeg),
    ]


# --- sizes -----------------------------------------------------------------------------


def test_sizes_meet_the_reference(codec, compact_codec, jpeg):
    rng = np.random.default_rng(0)
    start, edge = valid_messages(jpeg)[:2]
    assert len(codec.encode(start)) == START_BYTES == 31
    assert np.count_nonzero(np.triu(edge.covariance)) == 10
    assert len(codec.encode(edge)) == 92
    assert len(codec.encode(edge, dense=True)) == 238
    assert len(codec.encode(ImageMessage(VertexRef(1, 2), jpeg))) == IMAGE_OVERHEAD_BYTES + len(
        jpeg
    )
    assert IMAGE_OVERHEAD_BYTES == 11
    assert len(compact_codec.encode(edge)) == compact.CONSECUTIVE_BYTES == 34
    other = registration_edge(rng, consecutive=False)
    assert len(compact_codec.encode(other)) == compact.EXPLICIT_BYTES <= 48


def test_sparse_or_dense_whichever_is_smaller(codec):
    full = np.full((7, 7), 0.01) + np.eye(7)
    message = UpdateMessage(VertexRef(1, 0), VertexRef(2, 0), (1, 2, 3), (0, 0, 0, 1), full)
    data = codec.encode(message)
    # 28 upper-triangle entries sparse = 140 bytes < 196 dense: sparse wins even when full
    assert len(data) == 42 + 5 * 28
    assert data[41] == 28
    assert codec.decode(data) == message
    dense = codec.encode(message, dense=True)
    assert dense[41] == DENSE and codec.decode(dense) == message


# --- round trips -----------------------------------------------------------------------


def test_every_message_round_trips_exactly(codec, jpeg):
    for message in valid_messages(jpeg):
        assert codec.decode(codec.encode(message)) == message


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), consecutive=st.booleans())
def test_updates_round_trip_exactly_as_float32(codec, seed, consecutive):
    message = registration_edge(np.random.default_rng(seed), consecutive)
    decoded = codec.decode(codec.encode(message))
    assert decoded == message
    assert decoded.covariance.dtype == np.float32
    assert np.array_equal(
        codec.decode(codec.encode(message, dense=True)).covariance, message.covariance
    )


@settings(max_examples=200, deadline=None)
@given(
    robot=st.sampled_from(ROBOTS),
    xy=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    heading=st.floats(-math.pi, math.pi),
)
def test_start_round_trips(codec, robot, xy, heading):
    message = StartMessage(robot, (*xy, 0.0), (0, 0, math.sin(heading / 2), math.cos(heading / 2)))
    assert codec.decode(codec.encode(message)) == message


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), consecutive=st.booleans())
def test_compact_loses_no_more_than_its_quanta(compact_codec, seed, consecutive):
    message = registration_edge(np.random.default_rng(seed), consecutive)
    decoded = compact_codec.decode(compact_codec.encode(message))
    assert decoded.edge_key == message.edge_key
    dx, dy, rot, log_scale, cov = message.similarity()
    dx2, dy2, rot2, log_scale2, cov2 = decoded.similarity()
    assert abs(dx2 - dx) <= compact.TRANSLATION_QUANTUM_PX / 2 + 1e-4
    assert abs(dy2 - dy) <= compact.TRANSLATION_QUANTUM_PX / 2 + 1e-4
    assert abs(math.remainder(rot2 - rot, 2 * math.pi)) <= compact.ROTATION_QUANTUM_RAD
    assert abs(log_scale2 - log_scale) <= compact.LOG_SCALE_QUANTUM / 2 + 1e-6
    sigmas = np.sqrt(np.diag(cov))
    relative = (cov2 - cov) / np.outer(sigmas, sigmas)
    assert np.max(np.abs(relative)) < 5e-3


def test_compact_falls_back_when_the_edge_does_not_fit(compact_codec):
    rng = np.random.default_rng(1)
    far = similarity_update(
        VertexRef(1, 0),
        VertexRef(2, 5),
        dx_px=900.0,
        dy_px=0.0,
        rotation_rad=0.0,
        log_scale=0.0,
        covariance=registration_covariance(rng),
    )
    assert len(compact_codec.encode(far)) == 92
    assert compact_codec.decode(compact_codec.encode(far)) == far


# --- validation ------------------------------------------------------------------------


def test_every_truncation_and_mutation_decodes_or_raises_wire_error(codec, compact_codec, jpeg):
    messages = valid_messages(jpeg)
    encoded = [codec.encode(m) for m in messages] + [compact_codec.encode(messages[1])]
    outcomes = {"decoded": 0, "rejected": 0}
    for data in encoded:
        variants = [data[:cut] for cut in range(len(data))]
        for position in range(len(data)):
            for value in (0x00, 0xFF, data[position] ^ 0x01, data[position] ^ 0x80):
                variants.append(data[:position] + bytes([value]) + data[position + 1 :])
        for variant in variants:
            try:
                compact_codec.decode(variant)
                outcomes["decoded"] += 1
            except WireError as error:
                assert error.reason
                outcomes["rejected"] += 1
    assert outcomes["rejected"] > 0 and outcomes["decoded"] > 0


def _update_bytes(codec, covariance, quat=(0, 0, 0, 1), position=(1.0, 2.0, 0.0)):
    message = UpdateMessage(VertexRef(1, 0), VertexRef(1, 1), position, quat, np.eye(7))
    data = bytearray(codec.encode(message, dense=True))
    data[42:] = np.asarray(covariance, dtype="<f4").tobytes()
    return bytes(data)


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda c: c.__setitem__((0, 0), np.nan), "non_finite"),
        (lambda c: c.__setitem__((1, 1), np.inf), "non_finite"),
        (lambda c: c.__setitem__((0, 1), 0.5), "asymmetric"),
        (lambda c: c.__setitem__((2, 2), -1.0), "not_psd"),
    ],
)
def test_bad_covariances_are_rejected(codec, mutate, reason):
    covariance = np.eye(7, dtype=np.float32)
    mutate(covariance)
    with pytest.raises(WireError) as caught:
        codec.decode(_update_bytes(codec, covariance))
    assert caught.value.reason == reason


def test_non_psd_symmetric_sparse_covariance_is_rejected(codec):
    covariance = np.eye(7)
    covariance[0, 1] = covariance[1, 0] = 2.0  # eigenvalues 3 and -1
    message = UpdateMessage(VertexRef(1, 0), VertexRef(1, 1), (0, 0, 0), (0, 0, 0, 1), covariance)
    with pytest.raises(WireError, match="not_psd"):
        codec.decode(codec.encode(message))


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "truncated"),
        (b"\x7fabc", "unknown_type"),
        (b"\x01" + b"\x00" * 40, "bad_length"),
    ],
)
def test_malformed_messages_name_their_reason(codec, data, reason):
    with pytest.raises(WireError) as caught:
        codec.decode(data)
    assert caught.value.reason == reason


def test_non_finite_pose_and_bad_quaternion_are_rejected(codec):
    eye = np.eye(7, dtype=np.float32)
    with pytest.raises(WireError, match="non_finite"):
        codec.decode(_update_bytes(codec, eye, position=(np.nan, 0, 0)))
    with pytest.raises(WireError, match="bad_quaternion"):
        codec.decode(_update_bytes(codec, eye, quat=(0, 0, 0, 2)))
    start = codec.encode(StartMessage(1, (0, 0, 0), (0, 0, 0, 1)))
    with pytest.raises(WireError, match="non_finite"):
        codec.decode(start[:3] + np.float32(np.inf).tobytes() + start[7:])


def test_unknown_robots_and_self_edges_are_rejected(codec, jpeg):
    eye = np.eye(7)
    with pytest.raises(WireError, match="unknown_robot"):
        codec.decode(codec.encode(StartMessage(9, (0, 0, 0), (0, 0, 0, 1))))
    with pytest.raises(WireError, match="unknown_robot"):
        codec.decode(codec.encode(ImageMessage(VertexRef(0, 1), jpeg)))
    self_edge = UpdateMessage(VertexRef(1, 3), VertexRef(1, 3), (0, 0, 0), (0, 0, 0, 1), eye)
    with pytest.raises(WireError, match="self_edge"):
        codec.decode(codec.encode(self_edge))


def test_a_vertex_after_the_missions_last_frame_is_refused_in_every_message(jpeg):
    """Nothing a peer sends can make the graph wait for a vertex no robot will take."""
    from uwmap.robot_agent.messages import AnchorMessage, RevisionMessage

    last = 500
    bounded = MessageCodec(robot_ids=ROBOTS, frame_shape=FRAME, max_vertex=last)
    lean = MessageCodec(robot_ids=ROBOTS, frame_shape=FRAME, max_vertex=last, lean_images=True)
    compact_codec = MessageCodec(
        robot_ids=ROBOTS, frame_shape=FRAME, max_vertex=last, compact_updates=True
    )
    eye = np.eye(7) * 1e-2

    def messages(vertex):
        update = UpdateMessage(
            VertexRef(2, vertex - 1), VertexRef(2, vertex), (1, 0, 0), (0, 0, 0, 1), eye
        )
        return [
            (bounded, update),
            (compact_codec, update),
            (bounded, RevisionMessage(update, 9)),
            (bounded, ImageMessage(VertexRef(2, vertex), jpeg)),
            (lean, ImageMessage(VertexRef(2, vertex), jpeg, 30, 1)),
            (bounded, HeadingMessage(VertexRef(2, vertex), 0.5, 0.03)),
            (bounded, AnchorMessage(VertexRef(2, vertex), 9, (1.0, 2.0, 0.5), np.eye(3))),
        ]

    for codec, message in messages(last):
        assert codec.decode(codec.encode(message)) is not None
    for codec, message in messages(last + 1):
        with pytest.raises(WireError) as error:
            codec.decode(codec.encode(message))
        assert error.value.reason == "no_such_vertex", type(message)


def test_images_must_decode_to_the_frame_size(codec, jpeg):
    small = encode_jpeg(np.full((64, 64), 100, np.uint8), 30)
    with pytest.raises(WireError, match="wrong_frame_size"):
        codec.decode(codec.encode(ImageMessage(VertexRef(1, 1), small)))
    with pytest.raises(WireError, match="bad_jpeg"):
        codec.decode(codec.encode(ImageMessage(VertexRef(1, 1), b"\xff\xd8" + b"\x00" * 50)))
    data = codec.encode(ImageMessage(VertexRef(1, 1), jpeg))
    with pytest.raises(WireError, match="bad_length"):
        codec.decode(data + b"\x00")


@pytest.mark.parametrize("theta", [0.0, 1.234, -3.14159, 3.14159, 7.0, -20.0])
def test_a_heading_round_trips_within_its_quanta_in_ten_bytes(codec, theta):
    data = codec.encode(HeadingMessage(VertexRef(2, 40), theta, math.radians(2.0)))
    assert len(data) == 10
    back = codec.decode(data)
    assert isinstance(back, HeadingMessage) and back.ref == VertexRef(2, 40)
    assert math.remainder(back.theta_rad - theta, 2 * math.pi) == pytest.approx(0, abs=1e-4)
    assert back.sigma_rad == pytest.approx(math.radians(2.0), abs=math.radians(0.05))


def test_bad_headings_are_rejected_with_a_reason(codec):
    good = codec.encode(HeadingMessage(VertexRef(2, 40), 0.5, 0.03))
    with pytest.raises(WireError, match="robot 9"):
        codec.decode(good[:1] + (9).to_bytes(2, "little") + good[3:])
    with pytest.raises(WireError) as error:
        codec.decode(good[:-1] + bytes([0]))
    assert error.value.reason == "bad_sigma"
    for cut in range(len(good)):
        with pytest.raises(WireError):
            codec.decode(good[:cut])
