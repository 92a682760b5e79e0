"""The compact Update: a registration edge in 34 bytes, or 38 when not consecutive.

It keeps only what registration estimates and the optimizer needs:

- type u8, flags u8 (bit 0: consecutive, the edge goes to the next vertex of the same
  robot, so the second reference is implied);
- from: robot u8, vertex u24; to (unless consecutive): robot u8, vertex u24;
- the similarity as four int16: dx and dy in 1/64 px (+-512 px), rotation in pi/32768
  rad, log of the scale in 2^-16 (+-0.5);
- the 4x4 covariance as the 10 entries of its lower Cholesky factor in float16, after
  scaling rotation and log-scale to milli-units so that every entry is a normal float16.
  L L^T is positive semi-definite by construction.

Precision lost (half a quantum at most): 0.0078 px, 4.8e-5 rad, 7.6e-6 in log-scale; the
covariance to about 1e-3 relative (float16's 11-bit significand). An edge that does not
fit (other robots than 0-255, vertices >= 2^24, |dx| > 512 px, a singular covariance)
is sent in the reference form instead.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from uwmap.common.errors import WireError
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.messages import UpdateMessage, similarity_update

CONSECUTIVE = 0x01
TRANSLATION_QUANTUM_PX = 1.0 / 64.0
ROTATION_QUANTUM_RAD = math.pi / 32768.0
LOG_SCALE_QUANTUM = 2.0**-16
# Covariance units: px, px, mrad, 1e-3 of log-scale: keeps float16 entries normal.
_UNITS = np.array([1.0, 1.0, 1e3, 1e3])

_HEAD = struct.Struct("<BB")
_REF = struct.Struct("<BHB")  # robot u8, vertex as u16 low + u8 high (u24)
_POSE = struct.Struct("<4h")


def cholesky_bytes(dim: int) -> int:
    """The bytes of a ``dim`` x ``dim`` covariance packed by ``pack_cholesky``."""
    return 2 * dim * (dim + 1) // 2


_CHOLESKY_BYTES = cholesky_bytes(4)
CONSECUTIVE_BYTES = _HEAD.size + _REF.size + _POSE.size + _CHOLESKY_BYTES
EXPLICIT_BYTES = CONSECUTIVE_BYTES + _REF.size


def _pack_ref(ref: VertexRef) -> bytes:
    return _REF.pack(ref.robot, ref.vertex & 0xFFFF, ref.vertex >> 16)


def _unpack_ref(data: bytes, offset: int) -> VertexRef:
    robot, low, high = _REF.unpack_from(data, offset)
    return VertexRef(robot, low | (high << 16))


def _fits_ref(ref: VertexRef) -> bool:
    return 0 <= ref.robot < 256 and 0 <= ref.vertex < (1 << 24) - 1


def _quantize(value: float, quantum: float) -> int | None:
    steps = round(value / quantum)
    return steps if -32768 <= steps <= 32767 else None


def encode(message: UpdateMessage, type_byte: int) -> bytes | None:
    """The compact bytes of a registration edge, or None if it does not fit."""
    if not (message.is_similarity() and _fits_ref(message.from_ref) and _fits_ref(message.to_ref)):
        return None
    dx, dy, rotation, log_scale, covariance = message.similarity()
    if rotation >= math.pi - ROTATION_QUANTUM_RAD / 2:
        rotation -= 2.0 * math.pi  # keep +pi inside the int16 range as -pi
    steps = [
        _quantize(dx, TRANSLATION_QUANTUM_PX),
        _quantize(dy, TRANSLATION_QUANTUM_PX),
        _quantize(rotation, ROTATION_QUANTUM_RAD),
        _quantize(log_scale, LOG_SCALE_QUANTUM),
    ]
    if any(step is None for step in steps):
        return None
    packed = pack_cholesky(covariance, _UNITS)
    if packed is None:
        return None
    to_ref = message.to_ref
    consecutive = to_ref == VertexRef(message.from_ref.robot, message.from_ref.vertex + 1)
    parts = [_HEAD.pack(type_byte, CONSECUTIVE if consecutive else 0)]
    parts.append(_pack_ref(message.from_ref))
    if not consecutive:
        parts.append(_pack_ref(to_ref))
    parts.append(_POSE.pack(*steps))
    parts.append(packed)
    return b"".join(parts)


def decode(data: bytes) -> UpdateMessage:
    """The Update in compact ``data``; robots are checked by the caller."""
    if len(data) < _HEAD.size:
        raise WireError("truncated", f"compact update of {len(data)} bytes")
    _, flags = _HEAD.unpack_from(data)
    if flags & ~CONSECUTIVE:
        raise WireError("bad_flag", f"compact update flags {flags:#04x}")
    consecutive = bool(flags & CONSECUTIVE)
    expected = CONSECUTIVE_BYTES if consecutive else EXPLICIT_BYTES
    if len(data) != expected:
        raise WireError("bad_length", f"compact update of {len(data)} bytes, expected {expected}")
    offset = _HEAD.size
    from_ref = _unpack_ref(data, offset)
    offset += _REF.size
    if consecutive:
        to_ref = VertexRef(from_ref.robot, from_ref.vertex + 1)
    else:
        to_ref = _unpack_ref(data, offset)
        offset += _REF.size
    dx, dy, rotation, log_scale = _POSE.unpack_from(data, offset)
    offset += _POSE.size
    covariance = unpack_cholesky(data, offset, _UNITS)
    return similarity_update(
        from_ref,
        to_ref,
        dx_px=dx * TRANSLATION_QUANTUM_PX,
        dy_px=dy * TRANSLATION_QUANTUM_PX,
        rotation_rad=rotation * ROTATION_QUANTUM_RAD,
        log_scale=log_scale * LOG_SCALE_QUANTUM,
        covariance=covariance,
    )


def pack_cholesky(covariance: np.ndarray, units: np.ndarray) -> bytes | None:
    """A covariance as its lower Cholesky factor in float16, each axis first multiplied by
    its ``units`` (so that every entry is a normal float16); None if it is singular or an
    entry overflows."""
    try:
        cholesky = np.linalg.cholesky(covariance * np.outer(units, units))
    except np.linalg.LinAlgError:
        return None
    packed = cholesky[np.tril_indices(len(units))].astype("<f2")
    if not np.all(np.isfinite(packed)):
        return None
    return packed.tobytes()


def unpack_cholesky(data: bytes, offset: int, units: np.ndarray) -> np.ndarray:
    """The covariance ``pack_cholesky`` packed at ``offset``: positive semi-definite by
    construction; ``WireError`` if an entry is not finite."""
    dim = len(units)
    lower = np.frombuffer(data, dtype="<f2", count=cholesky_bytes(dim) // 2, offset=offset)
    if not np.all(np.isfinite(lower)):
        raise WireError("non_finite", "packed covariance holds NaN or infinity")
    cholesky = np.zeros((dim, dim))
    cholesky[np.tril_indices(dim)] = lower
    return (cholesky @ cholesky.T) / np.outer(units, units)
