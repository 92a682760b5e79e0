"""Lean JPEG: header stripped and rebuilt bit for bit, refused when it is not OpenCV's."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwmap.robot_agent.codec import check_jpeg, encode_jpeg
from uwmap.robot_agent.lean_jpeg import (
    EOI,
    MAX_SCAN_BYTES,
    header_template,
    rebuild,
    strip_header,
)

PHOTO = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "seabed_sand_1920x1080.png"
QUALITIES = (10, 30, 50, 90)
SHAPES = ((128, 128), (64, 64))


def texture(kind: str, shape: tuple[int, int], seed: int) -> np.ndarray:
    """A grey uint8 frame: smooth noise, sand-like grain with ripples, white noise, a
    gradient or a constant."""
    rng = np.random.default_rng(seed)
    height, width = shape
    if kind == "smooth":
        noise = rng.normal(0.0, 1.0, shape).astype(np.float32)
        sigma = float(rng.uniform(1.0, 8.0))
        blurred = cv2.GaussianBlur(noise, (0, 0), sigma)
        frame = 128 + blurred / (blurred.std() + 1e-6) * rng.uniform(5, 60)
    elif kind == "sand":
        y, x = np.mgrid[0:height, 0:width].astype(np.float32)
        angle, period = rng.uniform(0, np.pi), rng.uniform(6, 30)
        ripples = np.sin((x * np.cos(angle) + y * np.sin(angle)) * 2 * np.pi / period)
        grain = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 0.7)
        frame = rng.uniform(90, 170) + rng.uniform(3, 25) * ripples + rng.uniform(5, 30) * grain
    elif kind == "white":
        frame = rng.integers(0, 256, shape)
    elif kind == "gradient":
        frame = np.add.outer(
            np.linspace(0, rng.uniform(0, 255), height), np.linspace(0, 255, width)
        )
    else:
        frame = np.full(shape, rng.integers(0, 256))
    return np.clip(frame, 0, 255).astype(np.uint8)


def header_end(jpeg: bytes) -> int:
    """End of the SOS segment, walking the segment lengths (independent of the module)."""
    assert jpeg[:2] == b"\xff\xd8"
    pos = 2
    while True:
        assert jpeg[pos] == 0xFF
        marker, length = jpeg[pos + 1], int.from_bytes(jpeg[pos + 2 : pos + 4], "big")
        pos += 2 + length
        if marker == 0xDA:
            return pos


def encode_with(frame: np.ndarray, quality: int, *params: int) -> bytes:
    ok, buffer = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality, *params])
    assert ok
    return buffer.tobytes()


# --- round trip -----------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["smooth", "sand", "white", "gradient", "constant"]),
    shape=st.sampled_from(SHAPES),
    quality=st.sampled_from(QUALITIES),
    seed=st.integers(0, 2**32 - 1),
)
def test_round_trip_is_bit_exact(kind, shape, quality, seed):
    jpeg = encode_jpeg(texture(kind, shape, seed), quality)
    scan = strip_header(jpeg, shape, quality)
    assert scan == jpeg[header_end(jpeg) : -2]
    assert rebuild(scan, shape, quality) == jpeg


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("quality", QUALITIES)
def test_rebuilt_jpeg_decodes_to_the_same_pixels(shape, quality):
    jpeg = encode_jpeg(texture("sand", shape, quality), quality)
    rebuilt = rebuild(strip_header(jpeg, shape, quality), shape, quality)
    np.testing.assert_array_equal(check_jpeg(rebuilt, shape), check_jpeg(jpeg, shape))


def test_strip_accepts_bytearray_and_memoryview():
    jpeg = encode_jpeg(texture("smooth", (64, 64), 1), 30)
    scan = strip_header(jpeg, (64, 64), 30)
    assert strip_header(bytearray(jpeg), (64, 64), 30) == scan
    assert rebuild(memoryview(scan), (64, 64), 30) == jpeg


# --- the template ---------------------------------------------------------------------


@pytest.mark.parametrize("shape", [*SHAPES, (1, 1), (127, 129), (8, 300)])
@pytest.mark.parametrize("quality", [1, *QUALITIES, 100])
def test_template_does_not_depend_on_the_image(shape, quality):
    rng = np.random.default_rng(quality)
    frames = [
        np.zeros(shape, np.uint8),
        np.full(shape, 255, np.uint8),
        rng.integers(0, 256, shape, dtype=np.uint8),
        texture("gradient", shape, 0),
        (np.indices(shape).sum(axis=0) % 2 * 255).astype(np.uint8),
    ]
    template = header_template(shape, quality)
    for frame in frames:
        jpeg = encode_jpeg(frame, quality)
        assert jpeg[: header_end(jpeg)] == template


def test_template_is_the_header_and_cached():
    template = header_template((128, 128), 30)
    assert template[:2] == b"\xff\xd8"
    assert header_end(template) == len(template) == 328  # libjpeg-turbo, grey, baseline
    assert template[-10:-8] == b"\xff\xda"  # the 1-component SOS segment closes it
    assert header_template((128, 128), 30) is template
    assert header_template.cache_info().hits >= 1
    assert header_template((128, 128), 31) != template
    assert header_template((128, 64), 30) != template


# --- refusals -------------------------------------------------------------------------


def test_refuses_another_shape():
    jpeg = encode_jpeg(texture("sand", (64, 64), 3), 30)
    with pytest.raises(ValueError, match="SOF0.*64x64.*128x128"):
        strip_header(jpeg, (128, 128), 30)
    with pytest.raises(ValueError, match="SOF0"):
        strip_header(encode_jpeg(texture("sand", (128, 64), 3), 30), (64, 128), 30)


def test_refuses_another_quality():
    jpeg = encode_jpeg(texture("sand", (128, 128), 4), 50)
    with pytest.raises(ValueError, match="DQT.*quality 30"):
        strip_header(jpeg, (128, 128), 30)


@pytest.mark.parametrize(
    ("params", "what"),
    [
        ((cv2.IMWRITE_JPEG_OPTIMIZE, 1), "DHT"),
        ((cv2.IMWRITE_JPEG_PROGRESSIVE, 1), "SOF2"),
        ((cv2.IMWRITE_JPEG_RST_INTERVAL, 4), "DRI"),
        ((cv2.IMWRITE_JPEG_LUMA_QUALITY, 60), "DQT"),
    ],
)
def test_refuses_other_encoder_settings(params, what):
    jpeg = encode_with(texture("sand", (128, 128), 5), 30, *params)
    with pytest.raises(ValueError, match=what):
        strip_header(jpeg, (128, 128), 30)


def test_refuses_a_colour_jpeg():
    frame = cv2.cvtColor(texture("sand", (128, 128), 6), cv2.COLOR_GRAY2BGR)
    with pytest.raises(ValueError, match="component"):
        strip_header(encode_jpeg(frame, 30), (128, 128), 30)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"not a jpeg at all",
        cv2.imencode(".png", np.zeros((128, 128), np.uint8))[1].tobytes(),
        b"\xff\xd8\xff\xe0\x00",  # truncated inside the first segment
        b"\xff\xd8\xff\xe0\x00\x01" + bytes(20),  # length below 2
        b"\xff\xd8\xff\xd9",  # SOI, EOI: no header
    ],
)
def test_refuses_non_jpeg(data):
    with pytest.raises(ValueError):
        strip_header(data, (128, 128), 30)


def test_refuses_missing_eoi_and_trailing_bytes():
    jpeg = encode_jpeg(texture("smooth", (128, 128), 7), 30)
    with pytest.raises(ValueError, match="EOI"):
        strip_header(jpeg[:-2], (128, 128), 30)
    with pytest.raises(ValueError, match="EOI"):
        strip_header(jpeg + b"\x00", (128, 128), 30)
    template = header_template((128, 128), 30)
    with pytest.raises(ValueError, match="empty scan"):
        strip_header(template + EOI, (128, 128), 30)


def test_refuses_markers_inside_the_scan():
    template = header_template((128, 128), 30)
    with pytest.raises(ValueError, match="EOI inside the scan"):
        strip_header(template + b"\x12\xff\xd9\x34" + EOI, (128, 128), 30)
    with pytest.raises(ValueError, match="RST0 inside the scan"):
        strip_header(template + b"\x12\xff\xd0\x34" + EOI, (128, 128), 30)
    with pytest.raises(ValueError, match="fill byte"):
        strip_header(template + b"\x12\xff" + EOI, (128, 128), 30)
    assert strip_header(template + b"\x12\xff\x00\x34" + EOI, (128, 128), 30) == b"\x12\xff\x00\x34"


# --- validation -----------------------------------------------------------------------


@pytest.mark.parametrize("quality", [0, 101, -5, 30.0, True, "30", None])
def test_rejects_bad_quality(quality):
    for call in (
        lambda: header_template((128, 128), quality),
        lambda: rebuild(b"\x12", (128, 128), quality),
        lambda: strip_header(b"\xff\xd8", (128, 128), quality),
    ):
        with pytest.raises(ValueError, match="quality"):
            call()


@pytest.mark.parametrize(
    "shape", [(0, 128), (128, -1), (128,), (128, 128, 1), (128.0, 128), None, (70000, 8)]
)
def test_rejects_bad_shape(shape):
    with pytest.raises(ValueError, match="frame shape"):
        header_template(shape, 30)
    with pytest.raises(ValueError, match="frame shape"):
        rebuild(b"\x12", shape, 30)


def test_accepts_numpy_integers():
    shape = (np.int64(64), np.int32(64))
    assert header_template(shape, np.int64(30)) == header_template((64, 64), 30)


def test_rebuild_rejects_empty_huge_and_non_bytes_scans():
    with pytest.raises(ValueError, match="empty"):
        rebuild(b"", (128, 128), 30)
    with pytest.raises(ValueError, match="more than"):
        rebuild(bytes(MAX_SCAN_BYTES + 1), (128, 128), 30)
    assert len(rebuild(bytes(MAX_SCAN_BYTES), (128, 128), 30)) == MAX_SCAN_BYTES + 330
    with pytest.raises(TypeError):
        rebuild(1000, (128, 128), 30)
    with pytest.raises(TypeError):
        strip_header("\xff\xd8", (128, 128), 30)


# --- the real photo -------------------------------------------------------------------


def test_real_photo_frames_save_at_least_250_bytes():
    if not PHOTO.exists():
        pytest.skip(f"real photo {PHOTO} is absent")
    photo = cv2.imread(str(PHOTO), cv2.IMREAD_GRAYSCALE)
    assert photo is not None
    rng = np.random.default_rng(0)
    for _ in range(20):
        y, x = rng.integers(0, photo.shape[0] - 128), rng.integers(0, photo.shape[1] - 128)
        frame = np.ascontiguousarray(photo[y : y + 128, x : x + 128])
        jpeg = encode_jpeg(frame, 30)
        scan = strip_header(jpeg, (128, 128), 30)
        assert len(jpeg) - len(scan) >= 250
        assert rebuild(scan, (128, 128), 30) == jpeg
        small = cv2.resize(frame, (64, 64), interpolation=cv2.INTER_AREA)
        jpeg = encode_jpeg(small, 30)
        assert rebuild(strip_header(jpeg, (64, 64), 30), (64, 64), 30) == jpeg
