"""The frame store: the older frames compressed losslessly, every frame back bit for bit."""

from __future__ import annotations

import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.frame_store import FrameStore


def _floor(seed: int) -> np.ndarray:
    """A textured grey frame, smooth enough to compress as a sea floor does."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(32, 32))
    big = np.kron(noise, np.ones((4, 4)))
    return np.clip(128 + 40 * big + rng.normal(0, 3, size=big.shape), 0, 255).astype(np.uint8)


def test_every_frame_comes_back_bit_for_bit_and_in_order():
    store = FrameStore(raw=3)
    frames = {VertexRef(1 + i % 2, i): _floor(i) for i in range(10)}
    for ref, image in frames.items():
        store[ref] = image
    assert list(store) == list(frames) and len(store) == 10
    for ref, image in frames.items():
        assert ref in store
        got = store[ref]
        assert got.dtype == np.uint8 and got.shape == image.shape
        assert np.array_equal(got, image)
    # the seven oldest are held compressed, the newest three as they came
    raw = sum(image.nbytes for image in frames.values())
    assert store.held_bytes() < 3 * 128 * 128 + 7 * 0.9 * 128 * 128 < raw
    assert all(store[ref] is frames[ref] for ref in list(frames)[-3:])


def test_a_frame_png_cannot_hold_stays_as_it_is_and_deletes_go():
    store = FrameStore(raw=1)
    odd = np.linspace(0, 1, 64 * 64, dtype=np.float32).reshape(64, 64)
    store[VertexRef(1, 0)] = odd
    store[VertexRef(1, 1)] = _floor(1)
    store[VertexRef(1, 2)] = _floor(2)
    assert store[VertexRef(1, 0)] is odd
    assert np.array_equal(store[VertexRef(1, 1)], _floor(1))
    del store[VertexRef(1, 1)]
    assert VertexRef(1, 1) not in store and len(store) == 2
    assert list(store) == [VertexRef(1, 0), VertexRef(1, 2)]
