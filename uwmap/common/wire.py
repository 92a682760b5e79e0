"""Binary headers that two processes share: clock ticks, camera frames, truth, done
reports and the link envelope. Little-endian ``struct`` layouts, each defined once.

These travel on Zenoh between processes, not over the acoustic link, except the
envelope: its addressing stands for the modem's own frame header, which the link
shaper charges as ``link.frame_overhead_bytes``.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass

import numpy as np

from uwmap.common.errors import WireError


def _unpack(layout: struct.Struct, data: bytes, what: str) -> tuple:
    if len(data) < layout.size:
        raise WireError("truncated", f"{what}: {len(data)} bytes, header needs {layout.size}")
    return layout.unpack_from(data)


def _finite(value: float, what: str) -> float:
    if not math.isfinite(value):
        raise WireError("non_finite", f"{what} is {value}")
    return value


@dataclass(frozen=True)
class ClockTick:
    """One step of the mission clock; ``final`` closes the mission."""

    step: int
    mission_time_s: float
    final: bool = False

    _LAYOUT = struct.Struct("<IdB")

    def encode(self) -> bytes:
        return self._LAYOUT.pack(self.step, self.mission_time_s, int(self.final))

    @classmethod
    def decode(cls, data: bytes) -> ClockTick:
        if len(data) != cls._LAYOUT.size:
            raise WireError("bad_length", f"clock tick of {len(data)} bytes")
        step, time_s, final = cls._LAYOUT.unpack(data)
        if final > 1:
            raise WireError("bad_flag", f"clock final flag {final}")
        return cls(step, _finite(time_s, "mission time"), bool(final))


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """A robot's grey frame at one step (uint8, rows x cols), with what the robot's own
    sensors say at that moment: ``altitude_scale``, the DVL's altitude over the nominal
    altitude (the frame's footprint scale as measured; exactly the path's planned
    ``altitude`` in an ideal world), and ``compass_rad``, its compass heading in the world
    frame's convention (NaN: the robot has no compass)."""

    robot: int
    step: int
    mission_time_s: float
    image: np.ndarray
    altitude_scale: float = 1.0
    compass_rad: float = math.nan

    _LAYOUT = struct.Struct("<HIdddHH")

    def encode(self) -> bytes:
        rows, cols = self.image.shape
        header = self._LAYOUT.pack(
            self.robot,
            self.step,
            self.mission_time_s,
            self.altitude_scale,
            self.compass_rad,
            rows,
            cols,
        )
        return header + np.ascontiguousarray(self.image, dtype=np.uint8).tobytes()

    @classmethod
    def decode(cls, data: bytes) -> CameraFrame:
        robot, step, time_s, altitude, compass, rows, cols = _unpack(
            cls._LAYOUT, data, "camera frame"
        )
        if len(data) != cls._LAYOUT.size + rows * cols or rows == 0 or cols == 0:
            raise WireError("bad_length", f"camera frame {rows}x{cols} in {len(data)} bytes")
        if not _finite(altitude, "altitude scale") > 0:
            raise WireError("bad_altitude", f"camera frame altitude scale {altitude}")
        if math.isinf(compass):  # NaN is "no compass"
            raise WireError("non_finite", f"compass heading is {compass}")
        pixels = np.frombuffer(data, dtype=np.uint8, offset=cls._LAYOUT.size)
        return cls(
            robot,
            step,
            _finite(time_s, "mission time"),
            pixels.reshape(rows, cols),
            altitude,
            compass,
        )


@dataclass(frozen=True)
class TruthPose:
    """Where a frame really was: world frame = scene pixels, heading in rad, scale = the
    ratio of the footprint to the nominal one. For evaluation only."""

    robot: int
    step: int
    vertex: int
    x_px: float
    y_px: float
    heading_rad: float
    scale: float

    _LAYOUT = struct.Struct("<HIIdddd")

    def encode(self) -> bytes:
        return self._LAYOUT.pack(
            self.robot, self.step, self.vertex, self.x_px, self.y_px, self.heading_rad, self.scale
        )

    @classmethod
    def decode(cls, data: bytes) -> TruthPose:
        if len(data) != cls._LAYOUT.size:
            raise WireError("bad_length", f"truth pose of {len(data)} bytes")
        robot, step, vertex, *values = cls._LAYOUT.unpack(data)
        for value in values:
            _finite(value, "truth pose")
        return cls(robot, step, vertex, *values)


@dataclass(frozen=True)
class DoneReport:
    """An agent has finished ``step`` and has handed its modem ``tx_total`` envelopes since
    its process started; the shaper waits for that many before it advances past ``step``.
    ``boot_id`` is random per process start: a new one tells the shaper that the agent
    restarted (its count starts from 0 again), whatever its count says."""

    robot: int
    step: int
    tx_total: int
    boot_id: int = 0

    _LAYOUT = struct.Struct("<HIQQ")

    def encode(self) -> bytes:
        return self._LAYOUT.pack(self.robot, self.step, self.tx_total, self.boot_id)

    @classmethod
    def decode(cls, data: bytes) -> DoneReport:
        if len(data) != cls._LAYOUT.size:
            raise WireError("bad_length", f"done report of {len(data)} bytes")
        return cls(*cls._LAYOUT.unpack(data))


def new_boot_id() -> int:
    """A random, non-zero 64-bit id for one start of a process (``DoneReport.boot_id``)."""
    return int.from_bytes(os.urandom(8), "little") | 1


@dataclass(frozen=True)
class ChannelBacklog:
    """One of a robot's channels as the shaper sees it at the end of a step: what it has
    queued for ``peer`` and the airtime it can count on for it. On a shared channel a
    ``BROADCAST`` entry gives all the robot has queued there and its whole airtime."""

    peer: int
    queued_bytes: int
    capacity_bytes_per_step: float


@dataclass(frozen=True)
class BacklogReport:
    """The shaper's end-of-step word to one robot: how many envelopes it delivered to it
    in ``step`` (the agent waits for them all, which makes lockstep repeatable) and the
    backlog of each of its channels (flow control)."""

    robot: int
    step: int
    delivered: int
    channels: tuple[ChannelBacklog, ...]

    _HEAD = struct.Struct("<HIIH")
    _CHANNEL = struct.Struct("<HIf")

    def encode(self) -> bytes:
        head = self._HEAD.pack(self.robot, self.step, self.delivered, len(self.channels))
        body = b"".join(
            self._CHANNEL.pack(c.peer, c.queued_bytes, c.capacity_bytes_per_step)
            for c in self.channels
        )
        return head + body

    @classmethod
    def decode(cls, data: bytes) -> BacklogReport:
        robot, step, delivered, count = _unpack(cls._HEAD, data, "backlog report")
        if len(data) != cls._HEAD.size + count * cls._CHANNEL.size:
            raise WireError("bad_length", f"backlog report of {count} channels in {len(data)} B")
        channels = []
        for offset in range(cls._HEAD.size, len(data), cls._CHANNEL.size):
            peer, queued, capacity = cls._CHANNEL.unpack_from(data, offset)
            channels.append(ChannelBacklog(peer, queued, _finite(capacity, "capacity")))
        return cls(robot, step, delivered, tuple(channels))


PRIORITY_GRAPH = 0  # graph updates: never wait behind images
PRIORITY_BULK = 1  # images
ENVELOPE_VERSION = 1
# An envelope's dst for every other robot at once: only on a channel the whole team hears
# (the shared topology), where the shaper delivers one transmission to each robot. Robot
# ids start at 1, so no robot is it. In a backlog report, the robot's whole airtime there.
# What a broadcast carries (a segment of the sender's broadcast stream, or its team ack of
# several peers' streams) is the reliable streams' wire (``robot_agent/reliable.py``).
BROADCAST = 0


@dataclass(frozen=True)
class Envelope:
    """A message handed to the modem: who sends it to whom (``BROADCAST``: every robot
    that hears the channel), in which order, how urgent. The payload is opaque to the
    link shaper."""

    src: int
    dst: int
    seq: int
    priority: int
    payload: bytes

    _LAYOUT = struct.Struct("<BHHIB")
    HEADER_BYTES = _LAYOUT.size

    def encode(self) -> bytes:
        header = self._LAYOUT.pack(ENVELOPE_VERSION, self.src, self.dst, self.seq, self.priority)
        return header + self.payload

    @classmethod
    def decode(cls, data: bytes) -> Envelope:
        version, src, dst, seq, priority = _unpack(cls._LAYOUT, data, "envelope")
        if version != ENVELOPE_VERSION:
            raise WireError("bad_version", f"envelope version {version}")
        if priority not in (PRIORITY_GRAPH, PRIORITY_BULK):
            raise WireError("bad_priority", f"envelope priority {priority}")
        if src == dst:
            raise WireError("bad_address", f"envelope from {src} to itself")
        return cls(src, dst, seq, priority, bytes(data[cls._LAYOUT.size :]))


BUNDLE_MAX_ITEMS = 1 << 16
# How many past steps the source (frames) and the shaper (deliveries) keep for a restarted
# agent's catch-up: over a minute at the default 1 s step, twice the 30 s restart target.
KEPT_STEPS = 64


def since_parameter(query: object) -> int | None:
    """The ``since=<step>`` of a query for missed steps (a ``zenoh.Query``); None if bad."""
    text = query.parameters.get("since")  # type: ignore[attr-defined]
    return int(text) if text is not None and text.isdigit() else None


@dataclass(frozen=True)
class Bundle:
    """Byte strings in one message (a reply to a restarted agent's query for the steps it
    missed): ``u32 count``, then each as ``u32 length`` + its bytes."""

    items: tuple[bytes, ...]

    _COUNT = struct.Struct("<I")

    def encode(self) -> bytes:
        parts = [self._COUNT.pack(len(self.items))]
        for item in self.items:
            parts += [self._COUNT.pack(len(item)), item]
        return b"".join(parts)

    @classmethod
    def decode(cls, data: bytes) -> Bundle:
        (count,) = _unpack(cls._COUNT, data, "bundle")
        if count > BUNDLE_MAX_ITEMS or count * cls._COUNT.size > len(data):
            raise WireError("bad_count", f"bundle of {count} items in {len(data)} bytes")
        items, offset = [], cls._COUNT.size
        for _ in range(count):
            if offset + cls._COUNT.size > len(data):
                raise WireError("truncated", f"bundle item at byte {offset}")
            (length,) = cls._COUNT.unpack_from(data, offset)
            offset += cls._COUNT.size
            if offset + length > len(data):
                raise WireError("truncated", f"bundle item of {length} bytes at byte {offset}")
            items.append(bytes(data[offset : offset + length]))
            offset += length
        if offset != len(data):
            raise WireError("bad_length", f"bundle with {len(data) - offset} bytes left over")
        return cls(tuple(items))
