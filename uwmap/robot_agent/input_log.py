"""An agent's input log: every step's inputs, written before the step runs, so that a
restarted agent replays them through a fresh ``RobotAgent`` and is where it was.

``RobotAgent.step`` is deterministic given (step, frame, received envelopes, backlog
report); those are what a record holds. The file is append-only:

    header   b"UWINLOG1", u16 robot, 32-byte SHA-256 of the mission (``mission_digest``)
    record   u32 body length, u32 CRC-32 of the body, body
    body     u8 kind, then
             kind 1 (inputs): u32 step, u8 has frame, [u32 vertex, f64 mission time,
               f64 altitude scale, f64 compass (NaN: none), u16 rows, u16 cols, pixels],
               u32 backlog length + its bytes (0: none), u32 count, each u32 length + bytes
             kind 2 (done): u32 step: its outputs were handed the modem and reported done
             kind 3 (end): the mission ended (final tick); the log is not resumed

A record is flushed to the OS before the step it describes runs (a killed process loses
nothing); ``fsync`` follows at most every ``fsync_every_s`` of wall time (a power cut
loses at most that much, docs/deployment.md). A torn last record (a crash mid-write) fails
its length or CRC and is cut off, never fatal.
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uwmap.common.errors import UwmapError
from uwmap.common.wire import CameraFrame

log = logging.getLogger("uwmap.agent")

MAGIC = b"UWINLOG1"
_HEADER = struct.Struct("<8sH32s")
_RECORD = struct.Struct("<II")  # body length, CRC-32 of the body
_STEP = struct.Struct("<BI")  # kind, step
_FRAME = struct.Struct("<Idddhh")
_U32 = struct.Struct("<I")
KIND_INPUTS, KIND_DONE, KIND_END = 1, 2, 3
MAX_RECORD_BYTES = 64 << 20  # a longer length is a torn or foreign tail, not a record
FSYNC_EVERY_S = 1.0  # see docs/deployment.md: what a power cut can lose

Frame = tuple[int, float, np.ndarray, float, float]  # vertex, time, image, scale, compass


def frame_of(vertex: int, frame: CameraFrame) -> Frame:
    """The frame as ``RobotAgent.step`` takes it, for own vertex ``vertex``."""
    return (vertex, frame.mission_time_s, frame.image, frame.altitude_scale, frame.compass_rad)


class InputLogError(UwmapError):
    """An input log that cannot be resumed (another mission's or robot's, or no log)."""


def mission_digest(mission_json: str) -> bytes:
    """What identifies a mission in a log's header: SHA-256 of its JSON (``output`` left
    out by the caller: where a run writes does not change it)."""
    return hashlib.sha256(mission_json.encode("utf-8")).digest()


@dataclass
class StepInputs:
    """One step as ``RobotAgent.step`` got it; ``done``: its outputs went out."""

    step: int
    frame: Frame | None
    received: list[bytes]
    backlog: bytes | None  # the encoded BacklogReport
    done: bool = False


@dataclass
class LogContents:
    steps: list[StepInputs] = field(default_factory=list)
    ended: bool = False  # the mission ended: nothing to resume
    torn_bytes: int = 0  # cut off the tail: a record half written


def encode_inputs(inputs: StepInputs) -> bytes:
    parts = [_STEP.pack(KIND_INPUTS, inputs.step)]
    if inputs.frame is None:
        parts.append(b"\0")
    else:
        vertex, time_s, image, scale, compass = inputs.frame
        rows, cols = image.shape
        parts += [b"\1", _FRAME.pack(vertex, time_s, scale, compass, rows, cols)]
        parts.append(np.ascontiguousarray(image, dtype=np.uint8).tobytes())
    backlog = inputs.backlog or b""
    parts += [_U32.pack(len(backlog)), backlog, _U32.pack(len(inputs.received))]
    for data in inputs.received:
        parts += [_U32.pack(len(data)), data]
    return b"".join(parts)


def _decode_inputs(body: bytes) -> StepInputs:
    _, step = _STEP.unpack_from(body)
    offset = _STEP.size + 1
    frame = None
    if body[_STEP.size] == 1:
        vertex, time_s, scale, compass, rows, cols = _FRAME.unpack_from(body, offset)
        offset += _FRAME.size
        pixels = np.frombuffer(body, np.uint8, rows * cols, offset).reshape(rows, cols)
        frame = (vertex, time_s, pixels.copy(), scale, compass)
        offset += rows * cols

    def chunk() -> bytes:
        nonlocal offset
        (length,) = _U32.unpack_from(body, offset)
        data = body[offset + _U32.size : offset + _U32.size + length]
        offset += _U32.size + length
        return data

    backlog = chunk() or None
    (count,) = _U32.unpack_from(body, offset)
    offset += _U32.size
    received = [chunk() for _ in range(count)]
    if offset != len(body):
        raise ValueError("record length")
    return StepInputs(step, frame, received, backlog)


def _records(data: bytes, offset: int) -> Iterator[tuple[int, bytes]]:
    """(offset after, body) of every whole record; stops at the first torn one."""
    while offset + _RECORD.size <= len(data):
        length, crc = _RECORD.unpack_from(data, offset)
        end = offset + _RECORD.size + length
        if length > MAX_RECORD_BYTES or end > len(data):
            return
        body = data[offset + _RECORD.size : end]
        if zlib.crc32(body) != crc:
            return
        yield end, body
        offset = end


def read_log(path: Path, *, robot: int, digest: bytes) -> LogContents:
    """What ``path`` holds for ``robot`` of the mission ``digest``; InputLogError if it is
    another mission's or robot's log. A torn tail is counted (``torn_bytes``), not fatal."""
    data = path.read_bytes()
    if len(data) < _HEADER.size:
        return LogContents(torn_bytes=len(data))  # died while writing the header
    magic, owner, logged = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise InputLogError(f"{path} is not an input log of uwmap (starts {magic!r})")
    if owner != robot or logged != digest:
        what = f"robot {owner}" if owner != robot else "another mission"
        raise InputLogError(
            f"{path} is the input log of {what} (mission digest {logged.hex()[:12]}, "
            f"this one {digest.hex()[:12]}); start the agent with --fresh to set it aside"
        )
    contents, end = LogContents(), _HEADER.size
    by_step: dict[int, StepInputs] = {}
    for end, body in _records(data, _HEADER.size):  # noqa: B007 (end: where they stop)
        try:
            kind = body[0]
            if kind == KIND_INPUTS:
                inputs = _decode_inputs(body)
                contents.steps.append(inputs)
                by_step[inputs.step] = inputs
            elif kind == KIND_DONE:
                by_step[_STEP.unpack_from(body)[1]].done = True
            elif kind == KIND_END:
                contents.ended = True
            else:
                raise ValueError(f"record kind {kind}")
        except (ValueError, struct.error, KeyError, IndexError):
            # a good CRC over a bad body: written by something else; what follows is no
            # more trustworthy
            end -= _RECORD.size + len(body)
            break
    contents.torn_bytes = len(data) - end
    return contents


def last_logged_step(path: Path) -> int | None:
    """The step of the last whole inputs record of the log at ``path`` (None: none yet),
    whoever's it is: for watching a run from outside."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    if len(data) < _HEADER.size or not data.startswith(MAGIC):
        return None
    last = None
    for _, body in _records(data, _HEADER.size):
        if body[:1] == bytes([KIND_INPUTS]) and len(body) >= _STEP.size:
            last = _STEP.unpack_from(body)[1]
    return last


def set_aside(path: Path) -> Path | None:
    """Move an existing log out of the way (``<name>.prev``, replacing an older one)."""
    if not path.exists():
        return None
    aside = path.with_name(path.name + ".prev")
    path.replace(aside)
    return aside


class InputLog:
    """The log an agent writes, opened for appending after what is there (a torn tail is
    cut off first)."""

    def __init__(
        self,
        path: Path,
        *,
        robot: int,
        digest: bytes,
        keep_bytes: int | None = None,
        fsync_every_s: float = FSYNC_EVERY_S,
    ) -> None:
        self.path = path
        self.fsync_every_s = fsync_every_s
        path.parent.mkdir(parents=True, exist_ok=True)
        new = keep_bytes is None or keep_bytes < _HEADER.size
        self._file = path.open("wb" if new else "r+b")
        if new:
            self._file.write(_HEADER.pack(MAGIC, robot, digest))
        else:
            self._file.truncate(keep_bytes)
            self._file.seek(keep_bytes)
        self._last_sync = time.monotonic()
        self.fsync_s = 0.0  # time spent in fsync, for the bench
        self.fsyncs = 0
        if new:
            self._write(b"", sync=True)

    def inputs(self, inputs: StepInputs) -> None:
        """Before the step runs."""
        self._write(encode_inputs(inputs))

    def done(self, step: int) -> None:
        """After the step's envelopes and done report went out."""
        self._write(_STEP.pack(KIND_DONE, step))

    def end(self) -> None:
        """The mission ended: a later start of the agent begins afresh."""
        self._write(_STEP.pack(KIND_END, 0), sync=True)

    def _write(self, body: bytes, sync: bool = False) -> None:
        if body:
            self._file.write(_RECORD.pack(len(body), zlib.crc32(body)) + body)
        self._file.flush()  # in the OS's hands: a killed process loses nothing
        now = time.monotonic()
        if sync or now - self._last_sync >= self.fsync_every_s:
            t = time.perf_counter()
            os.fsync(self._file.fileno())
            self.fsync_s += time.perf_counter() - t
            self.fsyncs += 1
            self._last_sync = now

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def log_length(path: Path, contents: LogContents) -> int:
    """The bytes of ``path`` to keep: all but the torn tail."""
    return path.stat().st_size - contents.torn_bytes
