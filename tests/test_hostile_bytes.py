"""Hostile bytes on every way into a process: mutated and random messages never crash a
receiver, never hang it, and are turned away with a counted reason (a ``WireError``).

The mutations (fixed seed): bit flips, truncation, extension with random bytes, splices of
two messages, and wholly random bytes. The agent's modem path runs end to end: envelopes a
real peer sent, mutated, into a real agent's step (reassembly, codec, JPEG decoding,
registration, the pose graph)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from uwmap.common.errors import WireError
from uwmap.common.wire import (
    BROADCAST,
    BacklogReport,
    Bundle,
    CameraFrame,
    ChannelBacklog,
    ClockTick,
    DoneReport,
    Envelope,
    TruthPose,
)
from uwmap.launch.run import mission_for_strategy
from uwmap.mission.random_mission import random_mission
from uwmap.mosaic_source.world import World
from uwmap.robot_agent import reliable as R
from uwmap.robot_agent.build import build_agent
from uwmap.robot_agent.resume import shaper_reply, source_reply

FAST = int(os.environ.get("UWMAP_FUZZ_CASES", "3000"))  # per path in the default run
SLOW = 100_000  # per path, the slow run


def mutate(rng: np.random.Generator, data: bytes, other: bytes) -> bytes:
    """One mutation of ``data``."""
    kind = int(rng.integers(6))
    raw = bytearray(data)
    if kind == 0 and raw:  # flip a few bits
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(len(raw)))
            raw[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # truncate
        raw = raw[: int(rng.integers(len(raw) + 1))]
    elif kind == 2:  # extend
        raw += rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
    elif kind == 3:  # splice two messages
        cut = int(rng.integers(len(raw) + 1))
        raw = raw[:cut] + bytearray(other[int(rng.integers(len(other) + 1)) :])
    elif kind == 4:  # overwrite a run with random bytes
        if raw:
            i = int(rng.integers(len(raw)))
            n = int(rng.integers(1, 16))
            raw[i : i + n] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    else:  # wholly random
        raw = bytearray(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes())
    return bytes(raw)


SAMPLES = {
    "clock": [ClockTick(5, 5.0).encode(), ClockTick(9, 9.0, final=True).encode()],
    "camera": [
        CameraFrame(1, 3, 3.0, np.full((16, 16), 7, np.uint8)).encode(),
        CameraFrame(2, 4, 4.0, np.full((8, 8), 9, np.uint8), 1.04, 0.3).encode(),
    ],
    "truth": [TruthPose(1, 3, 3, 10.0, 20.0, 0.5, 1.0).encode()],
    "done": [DoneReport(2, 7, 40).encode(), DoneReport(1, 3, 2, 0x5EED).encode()],
    "backlog": [BacklogReport(1, 4, 3, (ChannelBacklog(2, 100, 600.0),)).encode()],
    "envelope": [Envelope(1, 2, 17, 0, b"\x10\x00\x00\x00\x01hello").encode()],
    # a restarted agent's catch-up: the source's kept frames, the shaper's kept deliveries
    "missed_frames": [
        Bundle(
            (
                ClockTick(5, 5.0).encode(),
                CameraFrame(1, 4, 4.0, np.full((8, 8), 9, np.uint8)).encode(),
            )
        ).encode()
    ],
    "missed_deliveries": [
        Bundle(
            (
                Bundle(
                    (
                        BacklogReport(1, 4, 1, ()).encode(),
                        Envelope(2, 1, 3, 0, b"payload").encode(),
                    )
                ).encode(),
            )
        ).encode()
    ],
}


def _link_payload(data: bytes) -> None:
    """A link payload of the reliable streams, and of a repair within a message."""
    received = R.decode(data)
    if received.segment is not None:
        R.parse_repair(received.segment.body)


SAMPLES["link_payload"] = [
    R.Segment(9, 0, 2, b"body").encode(R.Ack(3, ((5, 7),))),
    R.Segment(70000, 1, 2, b"half").encode_broadcast(floor=69990),
    R.Segment(4, 0, 1, R.repair(12, b"\x02update")).encode_broadcast(),
    R.acks_alone(R.Ack(2), R.Ack(8, ((10, 12), (14, 15)))),
    R.acks_alone(None, R.Ack(1)),
    R.team_ack(range(1, 11), {2: (None, R.Ack(4, ((6, 9),))), 9: (R.Ack(1), R.Ack(70000))}),
]
DECODERS = {
    "clock": ClockTick.decode,
    "camera": CameraFrame.decode,
    "truth": TruthPose.decode,
    "done": DoneReport.decode,
    "backlog": BacklogReport.decode,
    "envelope": Envelope.decode,
    "missed_frames": lambda data: source_reply(data, 1),
    "missed_deliveries": lambda data: shaper_reply(data, 1),
    "link_payload": _link_payload,
}


def _decode_all(path: str, cases: int) -> dict[str, int]:
    rng = np.random.default_rng(abs(hash(path)) % 2**32)
    samples, decode = SAMPLES[path], DECODERS[path]
    reasons: dict[str, int] = {}
    for _ in range(cases):
        data = mutate(rng, samples[int(rng.integers(len(samples)))], samples[0])
        try:
            decode(data)
        except WireError as exc:
            reasons[exc.reason] = reasons.get(exc.reason, 0) + 1
    return reasons


@pytest.mark.parametrize("path", sorted(DECODERS))
def test_every_decoder_turns_mutated_bytes_away_by_reason(path):
    reasons = _decode_all(path, FAST)
    assert reasons  # some were refused, each by a named reason


@pytest.mark.slow
@pytest.mark.parametrize("path", sorted(DECODERS))
def test_every_decoder_survives_a_hundred_thousand_mutations(path):
    assert _decode_all(path, SLOW)


def _peer_traffic(topology: str = "mesh") -> tuple[object, list[bytes], World]:
    """A two-robot mission: robot 2's real envelopes to robot 1 (Start, Updates, Images),
    and the world to give robot 1 its own frames; on the shared channel, broadcasts."""
    base = random_mission(4, robots=2, scene_size_px=(1024, 768), max_frames=30)
    data = base.model_dump()
    data["link"]["topology"] = topology
    for robot in data["robots"]:  # both from the start, crossing the same ground
        robot["path"].update(start_step=0, frames=30)
    data["robots"][1]["path"] = dict(data["robots"][0]["path"])
    mission = mission_for_strategy(type(base).model_validate(data), "full")
    world = World.from_mission(mission)
    sender = build_agent(mission, 2)
    sent = []
    for step in range(30):
        frames = {
            f.robot: (t.vertex, f.mission_time_s, f.image)
            for f, t in world.render(step, float(step))
        }
        for envelope in sender.step(step, frame=frames.get(2), received=[], backlog=None):
            sent.append(envelope.encode())
    return mission, sent, world


def _agent_under_fire(cases: int, topology: str = "mesh") -> dict[str, int]:
    mission, sent, world = _peer_traffic(topology)
    assert sent
    receiver = build_agent(mission, 1)
    rng = np.random.default_rng(11)
    per_step = max(1, cases // (world.steps * 4))
    fired, step = 0, 0
    while fired < cases:
        k = step % world.steps
        frames = {
            f.robot: (t.vertex, f.mission_time_s, f.image) for f, t in world.render(k, float(k))
        }
        batch = [mutate(rng, sent[int(rng.integers(len(sent)))], sent[0]) for _ in range(per_step)]
        batch += [sent[int(rng.integers(len(sent)))] for _ in range(2)]  # and some valid
        receiver.step(
            step, frame=frames.get(1) if step < world.steps else None, received=batch, backlog=None
        )
        fired += per_step
        step += 1
    return dict(receiver.state.counters.bad_messages)


def test_an_agent_takes_mutated_peer_traffic_without_harm():
    bad = _agent_under_fire(FAST)
    assert sum(bad.values()) > 0, bad  # turned away, by reason


def test_an_agent_takes_mutated_broadcasts_without_harm():
    mission, sent, _ = _peer_traffic("shared")
    assert any(Envelope.decode(raw).dst == BROADCAST for raw in sent)  # they are broadcasts
    bad = _agent_under_fire(FAST, "shared")
    assert sum(bad.values()) > 0, bad


@pytest.mark.slow
def test_an_agent_takes_a_hundred_thousand_mutated_envelopes_without_harm():
    bad = _agent_under_fire(SLOW)
    assert sum(bad.values()) > 0, bad


@pytest.mark.parametrize("side, reason", [(4000, "wrong_frame_size"), (60000, "bad_jpeg")])
def test_a_jpeg_bomb_is_refused_from_its_header_without_decoding(side, reason):
    import time

    from uwmap.robot_agent.codec import check_jpeg, encode_jpeg

    jpeg = bytearray(encode_jpeg(np.full((16, 16), 90, np.uint8), 30))
    sof = next(i for i in range(2, len(jpeg) - 1) if jpeg[i] == 0xFF and jpeg[i + 1] == 0xC0)
    jpeg[sof + 5 : sof + 9] = side.to_bytes(2, "big") * 2  # side x side declared
    started = time.perf_counter()
    with pytest.raises(WireError) as refused:
        check_jpeg(bytes(jpeg), (16, 16))
    assert refused.value.reason == reason  # past Pillow's bomb limit: unreadable header
    assert time.perf_counter() - started < 0.5  # nothing of that size was decoded
