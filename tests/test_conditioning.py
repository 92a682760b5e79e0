"""The agent's frame conditioning: the fixed lamp pattern learnt and removed, specks masked."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uwmap.robot_agent.conditioning import FRAMES_TO_TRUST, FrameConditioner

N = 128


def _floor(rng: np.random.Generator, shape=(N, N)) -> np.ndarray:
    """Smooth random texture, mean about 1, like sand at a few px grain."""
    noise = rng.standard_normal(shape).astype(np.float32)
    texture = cv2.GaussianBlur(noise, (0, 0), 1.5)
    return 1 + 0.5 * texture / texture.std()


def _lamp() -> np.ndarray:
    """A lamp beside the camera: bright on one side, a quarter of it in the far corner."""
    v, u = np.mgrid[0:N, 0:N].astype(np.float32) / (N - 1)
    return np.float32(0.25) + np.float32(0.75) * np.exp(-((u - 0.1) ** 2 + (v - 0.5) ** 2) / 0.5)


def _camera(floor: np.ndarray, gain: float = 1.0) -> np.ndarray:
    veil = np.float32(20.0) * _lamp()
    frame = gain * (120 * _lamp() * floor + veil)
    return np.clip(frame + 0.5, 0, 255).astype(np.uint8)


def _contrast(frame: np.ndarray, rows: slice, cols: slice) -> float:
    f = frame.astype(np.float32)
    detail = f - cv2.GaussianBlur(f, (0, 0), 4)
    return float(detail[rows, cols].std())


def test_the_lamp_pattern_is_learnt_and_the_contrast_made_even_across_the_frame():
    rng = np.random.default_rng(0)
    conditioner = FrameConditioner((N, N))
    for _ in range(3 * FRAMES_TO_TRUST):
        raw = _camera(_floor(rng), gain=rng.uniform(0.8, 1.2))  # auto-exposure wanders
        out = conditioner.condition(raw)
    lit, dark = (slice(54, 74), slice(4, 24)), (slice(104, 124), slice(104, 124))
    assert _contrast(raw, *dark) < 0.5 * _contrast(raw, *lit)
    assert _contrast(out, *dark) == pytest.approx(_contrast(out, *lit), rel=0.25)
    # the flattened frame sits at mid-grey everywhere: no fixed gradient left
    smooth = cv2.GaussianBlur(out.astype(np.float32), (0, 0), 8)
    assert abs(smooth[64, 14] - smooth[114, 114]) < 10


def test_a_first_frame_is_flattened_from_its_own_background():
    rng = np.random.default_rng(1)
    out = FrameConditioner((N, N)).condition(_camera(_floor(rng)))
    smooth = cv2.GaussianBlur(out.astype(np.float32), (0, 0), 8)
    assert abs(smooth[64, 14] - smooth[114, 114]) < 15


def test_specks_and_saturation_are_filled_from_their_surroundings():
    rng = np.random.default_rng(2)
    conditioner = FrameConditioner((N, N))
    clean = _camera(_floor(rng))
    snowy = clean.copy()
    centres = [(30, 40), (90, 100), (64, 64)]
    for row, col in centres:
        cv2.circle(snowy, (col, row), 3, 255, -1)
    mask = conditioner.mask(snowy)
    for row, col in centres:
        assert mask[row, col] and mask[row + 4, col]  # the speck and its rim
    assert mask.mean() < 0.05  # the floor itself is kept
    out = conditioner.condition(snowy).astype(np.float32)
    for row, col in centres:
        assert abs(out[row, col] - np.median(out)) < 2.5 * out.std()


def test_a_frame_of_the_wrong_shape_is_refused_and_a_black_one_passes_through():
    conditioner = FrameConditioner((N, N))
    with pytest.raises(ValueError, match="uint8 frame"):
        conditioner.condition(np.zeros((N, N + 1), np.uint8))
    black = np.zeros((N, N), np.uint8)
    assert np.array_equal(conditioner.condition(black), black)
    assert conditioner.counters.dark_frames == 1
