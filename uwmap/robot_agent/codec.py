"""Bytes of Start, Update and Image messages: little-endian, one message-type byte first.

Sizes, type byte included (docs/design.md, "Wire format"):

- Start: type u8, robot u16, position 3 x f32, quat_xyzw 4 x f32 = 31 bytes.
- Update: type u8, from (robot u16, vertex u32), to (robot u16, vertex u32), pose
  difference 7 x f32, covariance format u8, covariance. The format byte is either
  ``DENSE`` (then 49 x f32, row-major) or the number n of sparse entries, each a u8
  holding two 4-bit indices (row high, column low, row <= column: the matrix is
  symmetric, so the upper triangle says it all) and an f32. 42 + 5 n bytes; a
  registration edge (10 entries) is 92 bytes, dense is 238.
- Image: type u8, robot u16, vertex u32, length u32, JPEG = 11 + JPEG bytes.
- Lean image: type u8, robot u16, vertex u32, quality u8, the JPEG's scan data = 8 + scan
  bytes. Its header (330 bytes for a grey frame), which both ends can make from the frame
  size and the quality, is left out and rebuilt by the receiver (``lean_jpeg``). A half
  image (its own type) is the same for a frame reduced to half its sides.
- Compact Update (``compact`` module): a registration edge in 34 or 38 bytes.
- Heading: type u8, robot u16, vertex u32, heading i16 (2 pi / 65536 rad), its standard
  deviation u8 (0.1 degree) = 10 bytes.
- Anchor: type u8, robot u16, vertex u32, made at step u32, pose x, y (px), theta (rad) 3 x
  f32, the 3x3 covariance as its float16 lower Cholesky factor (px, px, mrad; as the
  compact Update packs its own) = 35 bytes.
- Revision: type u8, made at step u32, then the Update it carries, compact when it fits
  (else as an Update is sent whole) = 39 or 43 bytes (5 + the whole Update).

Decoding validates everything and raises ``WireError`` with a reason tag to count by.
"""

from __future__ import annotations

import io
import math
import struct
from collections.abc import Collection

import cv2
import numpy as np

from uwmap.common.errors import WireError
from uwmap.robot_agent import compact, lean_jpeg
from uwmap.robot_agent.messages import (
    POSE_DIM,
    AnchorMessage,
    HeadingMessage,
    ImageMessage,
    Message,
    RevisionMessage,
    StartMessage,
    UpdateMessage,
    VertexRef,
)

START, UPDATE, IMAGE, UPDATE_COMPACT, IMAGE_LEAN, IMAGE_LEAN_HALF, HEADING = 1, 2, 3, 4, 5, 6, 7
ANCHOR, REVISION = 8, 9
DENSE = 0xFF
QUAT_NORM_TOLERANCE = 1e-3
PSD_TOLERANCE = 1e-6  # relative to the largest eigenvalue

_START = struct.Struct("<BH3f4f")
_UPDATE_HEAD = struct.Struct("<BHIHI7f")  # the covariance format byte follows
_SPARSE_ENTRY = struct.Struct("<Bf")
_DENSE_BODY = struct.Struct(f"<{POSE_DIM * POSE_DIM}f")
_IMAGE_HEAD = struct.Struct("<BHII")
_LEAN_HEAD = struct.Struct("<BHIB")
_HEADING = struct.Struct("<BHIhB")
_ANCHOR_HEAD = struct.Struct("<BHII3f")
ANCHOR_UNITS = np.array([1.0, 1.0, 1e3])  # px, px, mrad: normal float16 factors
ANCHOR_BYTES = _ANCHOR_HEAD.size + compact.cholesky_bytes(3)
_MADE_STEP = struct.Struct("<I")
REVISION_HEAD_BYTES = 1 + _MADE_STEP.size
REVISION_BYTES = REVISION_HEAD_BYTES + compact.EXPLICIT_BYTES  # a compact composed edge
HEADING_QUANTUM_RAD = 2 * math.pi / 65536
HEADING_SIGMA_QUANTUM_RAD = math.radians(0.1)
_UPPER = np.triu_indices(POSE_DIM)

START_BYTES = _START.size
UPDATE_HEAD_BYTES = _UPDATE_HEAD.size + 1
IMAGE_OVERHEAD_BYTES = _IMAGE_HEAD.size


class MessageCodec:
    """Encodes and validates messages of one mission (its robots and frame size)."""

    def __init__(
        self,
        *,
        robot_ids: Collection[int],
        frame_shape: tuple[int, int],
        compact_updates: bool = False,
        lean_images: bool = False,
        max_vertex: int | None = None,
    ) -> None:
        self.robot_ids = frozenset(robot_ids)
        # no robot of the mission has a vertex beyond its last frame step: a message of one
        # would wait in the graph for good
        self.max_vertex = max_vertex
        self.frame_shape = tuple(frame_shape)
        self.compact_updates = compact_updates
        self.lean_images = lean_images

    # --- encoding -----------------------------------------------------------------

    def encode(self, message: Message, *, dense: bool = False) -> bytes:
        """The bytes of ``message``. Updates go compact when the mission asks for it and
        the edge fits; otherwise sparse or dense covariance, whichever is smaller (or
        dense when ``dense`` is set)."""
        if isinstance(message, StartMessage):
            return _START.pack(START, message.robot, *message.position, *message.quat_xyzw)
        if isinstance(message, UpdateMessage):
            if self.compact_updates and not dense:
                packed = compact.encode(message, UPDATE_COMPACT)
                if packed is not None:
                    return packed
            return _encode_update(message, dense=dense)
        if isinstance(message, HeadingMessage):
            ref = message.ref
            turns = math.remainder(message.theta_rad, 2 * math.pi) / HEADING_QUANTUM_RAD
            sigma = round(message.sigma_rad / HEADING_SIGMA_QUANTUM_RAD)
            heading = max(-32768, min(32767, round(turns)))
            return _HEADING.pack(HEADING, ref.robot, ref.vertex, heading, max(1, min(255, sigma)))
        if isinstance(message, AnchorMessage):
            return _encode_anchor(message)
        if isinstance(message, RevisionMessage):
            if not 0 <= message.made_step < 2**32:
                raise ValueError(f"revision made at step {message.made_step}: out of range")
            update = message.update
            packed = compact.encode(update, UPDATE_COMPACT) or _encode_update(update, dense=False)
            return bytes([REVISION]) + _MADE_STEP.pack(message.made_step) + packed
        if isinstance(message, ImageMessage):
            ref = message.ref
            if message.reduction not in (1, 2):
                raise ValueError(f"image reduction must be 1 or 2, got {message.reduction}")
            kind = IMAGE_LEAN if message.reduction == 1 else IMAGE_LEAN_HALF
            if (self.lean_images or message.reduction == 2) and message.jpeg_quality is not None:
                try:
                    shape = self.image_shape(message.reduction)
                    scan = lean_jpeg.strip_header(message.jpeg, shape, message.jpeg_quality)
                except ValueError:
                    pass  # not the header the receiver would rebuild: send it whole
                else:
                    head = _LEAN_HEAD.pack(kind, ref.robot, ref.vertex, message.jpeg_quality)
                    return head + scan
            if message.reduction != 1:
                raise ValueError("a half image goes lean only: encode it with its quality")
            head = _IMAGE_HEAD.pack(IMAGE, ref.robot, ref.vertex, len(message.jpeg))
            return head + message.jpeg
        raise TypeError(f"not a message: {type(message).__name__}")

    # --- decoding -----------------------------------------------------------------

    def decode(self, data: bytes) -> Message:
        """The message in ``data``; raises ``WireError`` naming what is wrong."""
        if not data:
            raise WireError("truncated", "empty message")
        kind = data[0]
        if kind == START:
            return self._decode_start(data)
        if kind == UPDATE:
            return self._decode_update(data)
        if kind == UPDATE_COMPACT:
            message = compact.decode(data)
            self._check_refs(message.from_ref, message.to_ref)
            return message
        if kind == IMAGE:
            return self._decode_image(data)
        if kind in (IMAGE_LEAN, IMAGE_LEAN_HALF):
            return self._decode_lean_image(data, reduction=1 if kind == IMAGE_LEAN else 2)
        if kind == HEADING:
            return self._decode_heading(data)
        if kind == ANCHOR:
            return self._decode_anchor(data)
        if kind == REVISION:
            if len(data) <= REVISION_HEAD_BYTES:
                raise WireError("truncated", f"revision of {len(data)} bytes")
            (made_step,) = _MADE_STEP.unpack_from(data, 1)
            carried = data[REVISION_HEAD_BYTES:]
            if carried[0] not in (UPDATE, UPDATE_COMPACT):
                raise WireError("bad_revision", f"a revision carries message type {carried[0]}")
            update = self.decode(carried)
            assert isinstance(update, UpdateMessage)
            return RevisionMessage(update, made_step)
        raise WireError("unknown_type", f"message type {kind}")

    def _decode_start(self, data: bytes) -> StartMessage:
        if len(data) != _START.size:
            raise WireError("bad_length", f"start message of {len(data)} bytes")
        _, robot, *values = _START.unpack(data)
        self._check_robot(robot)
        _check_finite(values, "start pose")
        _check_quaternion(values[3:])
        return StartMessage(robot, values[:3], values[3:])

    def _decode_update(self, data: bytes) -> UpdateMessage:
        if len(data) < _UPDATE_HEAD.size + 1:
            raise WireError("truncated", f"update of {len(data)} bytes")
        _, r_from, v_from, r_to, v_to, *pose = _UPDATE_HEAD.unpack_from(data)
        form = data[_UPDATE_HEAD.size]
        from_ref, to_ref = VertexRef(r_from, v_from), VertexRef(r_to, v_to)
        self._check_refs(from_ref, to_ref)
        _check_finite(pose, "pose difference")
        _check_quaternion(pose[3:])
        body = memoryview(data)[_UPDATE_HEAD.size + 1 :]
        covariance = _decode_dense(body) if form == DENSE else _decode_sparse(body, form)
        check_covariance(covariance)
        return UpdateMessage(from_ref, to_ref, pose[:3], pose[3:], covariance)

    def _decode_image(self, data: bytes) -> ImageMessage:
        if len(data) < _IMAGE_HEAD.size:
            raise WireError("truncated", f"image message of {len(data)} bytes")
        _, robot, vertex, length = _IMAGE_HEAD.unpack_from(data)
        if length != len(data) - _IMAGE_HEAD.size:
            raise WireError(
                "bad_length", f"image says {length} bytes, carries {len(data) - _IMAGE_HEAD.size}"
            )
        self._check_ref(VertexRef(robot, vertex))
        jpeg = bytes(data[_IMAGE_HEAD.size :])
        check_jpeg(jpeg, self.frame_shape)
        return ImageMessage(VertexRef(robot, vertex), jpeg)

    def _decode_heading(self, data: bytes) -> HeadingMessage:
        if len(data) != _HEADING.size:
            raise WireError("bad_length", f"heading message of {len(data)} bytes")
        _, robot, vertex, heading, sigma = _HEADING.unpack(data)
        self._check_ref(VertexRef(robot, vertex))
        if sigma == 0:
            raise WireError("bad_sigma", "heading with a standard deviation of 0")
        return HeadingMessage(
            VertexRef(robot, vertex),
            heading * HEADING_QUANTUM_RAD,
            sigma * HEADING_SIGMA_QUANTUM_RAD,
        )

    def _decode_anchor(self, data: bytes) -> AnchorMessage:
        if len(data) != ANCHOR_BYTES:
            raise WireError("bad_length", f"anchor message of {len(data)} bytes")
        _, robot, vertex, made_step, *pose = _ANCHOR_HEAD.unpack_from(data)
        self._check_ref(VertexRef(robot, vertex))
        _check_finite(pose, "anchor pose")
        covariance = compact.unpack_cholesky(data, _ANCHOR_HEAD.size, ANCHOR_UNITS)
        return AnchorMessage(VertexRef(robot, vertex), made_step, tuple(pose), covariance)

    def image_shape(self, reduction: int) -> tuple[int, int]:
        """The shape of an image ``reduction`` times smaller than a frame."""
        rows, cols = self.frame_shape
        return (rows // reduction, cols // reduction)

    def _decode_lean_image(self, data: bytes, *, reduction: int) -> ImageMessage:
        if len(data) <= _LEAN_HEAD.size:
            raise WireError("truncated", f"lean image message of {len(data)} bytes")
        _, robot, vertex, quality = _LEAN_HEAD.unpack_from(data)
        self._check_ref(VertexRef(robot, vertex))
        if not 1 <= quality <= 100:
            raise WireError("bad_quality", f"JPEG quality {quality}")
        shape = self.image_shape(reduction)
        try:
            jpeg = lean_jpeg.rebuild(bytes(data[_LEAN_HEAD.size :]), shape, quality)
        except ValueError as exc:
            raise WireError("bad_jpeg", str(exc)) from None
        check_jpeg(jpeg, shape)
        return ImageMessage(VertexRef(robot, vertex), jpeg, quality, reduction)

    def frame_of(self, message: ImageMessage) -> np.ndarray:
        """The frame an Image carries, at the frame size (a half image is enlarged)."""
        image = check_jpeg(message.jpeg, self.image_shape(message.reduction))
        if message.reduction == 1:
            return image
        rows, cols = self.frame_shape
        return cv2.resize(image, (cols, rows), interpolation=cv2.INTER_CUBIC)

    def _check_robot(self, robot: int) -> None:
        if robot not in self.robot_ids:
            raise WireError("unknown_robot", f"robot {robot}")

    def _check_ref(self, ref: VertexRef) -> None:
        self._check_robot(ref.robot)
        if self.max_vertex is not None and ref.vertex > self.max_vertex:
            raise WireError("no_such_vertex", f"vertex {ref} after the mission's last frame")

    def _check_refs(self, from_ref: VertexRef, to_ref: VertexRef) -> None:
        self._check_ref(from_ref)
        self._check_ref(to_ref)
        if from_ref == to_ref:
            raise WireError("self_edge", f"edge from {from_ref} to itself")


def _encode_update(message: UpdateMessage, *, dense: bool) -> bytes:
    head = _UPDATE_HEAD.pack(
        UPDATE,
        message.from_ref.robot,
        message.from_ref.vertex,
        message.to_ref.robot,
        message.to_ref.vertex,
        *message.position,
        *message.quat_xyzw,
    )
    covariance = message.covariance
    rows, cols = _UPPER
    nonzero = np.flatnonzero(covariance[rows, cols])
    sparse_bytes = _SPARSE_ENTRY.size * len(nonzero)
    if dense or sparse_bytes >= _DENSE_BODY.size:
        return head + bytes([DENSE]) + _DENSE_BODY.pack(*covariance.ravel())
    entries = b"".join(
        _SPARSE_ENTRY.pack((rows[k] << 4) | cols[k], covariance[rows[k], cols[k]]) for k in nonzero
    )
    return head + bytes([len(nonzero)]) + entries


def _encode_anchor(message: AnchorMessage) -> bytes:
    ref = message.ref
    if not (0 <= message.made_step < 2**32 and 0 <= ref.vertex < 2**32):
        raise ValueError(f"anchor of {ref} at step {message.made_step}: out of the wire's range")
    covariance = np.asarray(message.covariance, dtype=np.float64)
    packed = compact.pack_cholesky(0.5 * (covariance + covariance.T), ANCHOR_UNITS)
    if packed is None:
        raise ValueError(f"anchor of {ref}: covariance not positive definite or too large")
    head = _ANCHOR_HEAD.pack(ANCHOR, ref.robot, ref.vertex, message.made_step, *message.pose_xyt)
    return head + packed


def _decode_dense(body: memoryview) -> np.ndarray:
    if len(body) != _DENSE_BODY.size:
        raise WireError("bad_length", f"dense covariance of {len(body)} bytes")
    return np.frombuffer(body, dtype="<f4").reshape(POSE_DIM, POSE_DIM).copy()


def _decode_sparse(body: memoryview, count: int) -> np.ndarray:
    if count > len(_UPPER[0]):
        raise WireError("bad_format", f"covariance format byte {count}")
    if len(body) != count * _SPARSE_ENTRY.size:
        raise WireError("bad_length", f"{count} sparse entries in {len(body)} bytes")
    covariance = np.zeros((POSE_DIM, POSE_DIM), dtype=np.float32)
    seen = set()
    for index, value in _SPARSE_ENTRY.iter_unpack(body):
        row, col = index >> 4, index & 0x0F
        if not row <= col < POSE_DIM:
            raise WireError("bad_index", f"covariance entry ({row}, {col})")
        if index in seen:
            raise WireError("duplicate_index", f"covariance entry ({row}, {col}) twice")
        seen.add(index)
        covariance[row, col] = covariance[col, row] = value
    return covariance


def _check_finite(values: object, what: str) -> None:
    if not np.all(np.isfinite(np.asarray(values, dtype=np.float64))):
        raise WireError("non_finite", f"{what} holds NaN or infinity")


def _check_quaternion(quat_xyzw: object) -> None:
    norm = math.sqrt(sum(float(q) * float(q) for q in quat_xyzw))  # type: ignore[attr-defined]
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise WireError("bad_quaternion", f"quaternion norm {norm:.6f}")


def check_covariance(covariance: np.ndarray) -> None:
    """Raise ``WireError`` unless ``covariance`` is finite, symmetric and PSD."""
    if not np.all(np.isfinite(covariance)):
        raise WireError("non_finite", "covariance holds NaN or infinity")
    if not np.array_equal(covariance, covariance.T):
        raise WireError("asymmetric", "covariance is not symmetric")
    eigenvalues = np.linalg.eigvalsh(covariance.astype(np.float64))
    floor = -PSD_TOLERANCE * max(1.0, float(np.max(np.abs(eigenvalues))))
    if eigenvalues[0] < floor:
        raise WireError("not_psd", f"covariance eigenvalue {eigenvalues[0]:.3g} < 0")


def check_jpeg(jpeg: bytes, frame_shape: tuple[int, int]) -> np.ndarray:
    """The grey frame in ``jpeg``; raises ``WireError`` unless it decodes to the frame size."""
    if len(jpeg) < 4 or jpeg[:2] != b"\xff\xd8":
        raise WireError("bad_jpeg", "no JPEG start marker")
    declared = _declared_shape(jpeg)  # from the header: a bomb is refused undecoded
    if declared != tuple(frame_shape):
        raise WireError("wrong_frame_size", f"image {declared}, frames are {frame_shape}")
    image = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise WireError("bad_jpeg", "JPEG does not decode")
    if image.shape != tuple(frame_shape):
        raise WireError("wrong_frame_size", f"image {image.shape}, frames are {frame_shape}")
    return image


def _declared_shape(jpeg: bytes) -> tuple[int, int]:
    """(rows, cols) as the JPEG's frame header declares them, read without decoding."""
    from PIL import Image  # Pillow reads the header alone

    try:
        with Image.open(io.BytesIO(jpeg)) as header:
            cols, rows = header.size
    except Exception as exc:  # Pillow raises many kinds on garbage, bombs included
        raise WireError("bad_jpeg", f"JPEG header unreadable: {type(exc).__name__}") from None
    return rows, cols


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """A grey uint8 frame as JPEG (OpenCV) at ``quality``."""
    ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buffer.tobytes()
