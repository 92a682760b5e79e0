"""What robots tell each other over the acoustic link: Start, Update, Image, Heading,
Anchor and Revision.

Values only; the bytes are in ``codec``. Conventions, written once here:

- A pose is a 3-D position and a unit quaternion ``quat_xyzw`` (x, y, z, w order).
- An Update's pose difference is the pose of ``to_ref`` expressed in the frame of
  ``from_ref`` (``pose_from^-1 * pose_to``).
- A registration edge is a 2-D similarity (dx, dy in px, rotation in rad, log of the
  footprint scale). It sits in the 7-vector as position (dx, dy, log_scale) and the
  rotation about z as the quaternion (0, 0, sin(rot/2), cos(rot/2)).
- The 7x7 covariance is indexed like the pose difference (x, y, z, qx, qy, qz, qw), but
  the slot of qz holds the rotation angle about z in rad (the tangent space), not the
  quaternion component, and the qw row stays zero. So a registration edge's 4x4
  covariance over (dx, dy, rotation, log_scale) fills slots (0, 1, 5, 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

import numpy as np

from uwmap.common.vertex import VertexRef

POSE_DIM = 7
# (dx, dy, rotation, log_scale) -> slots of the pose difference and its covariance
SIMILARITY_SLOTS = (0, 1, 5, 2)


def _frozen_f32(values: object, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(values, dtype=np.float32).reshape(shape)
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class StartMessage:
    """A robot's known start pose, which places its first vertex in the world frame."""

    robot: int
    position: np.ndarray  # (3,) float32, world frame (scene px; z = log of footprint scale)
    quat_xyzw: np.ndarray  # (4,) float32

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _frozen_f32(self.position, (3,)))
        object.__setattr__(self, "quat_xyzw", _frozen_f32(self.quat_xyzw, (4,)))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, StartMessage)
            and self.robot == other.robot
            and np.array_equal(self.position, other.position)
            and np.array_equal(self.quat_xyzw, other.quat_xyzw)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class UpdateMessage:
    """One edge of the joint graph: ``to_ref`` seen from ``from_ref``, with its covariance."""

    from_ref: VertexRef
    to_ref: VertexRef
    position: np.ndarray  # (3,) float32
    quat_xyzw: np.ndarray  # (4,) float32
    covariance: np.ndarray  # (7, 7) float32, see the module docstring for the slots

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _frozen_f32(self.position, (3,)))
        object.__setattr__(self, "quat_xyzw", _frozen_f32(self.quat_xyzw, (4,)))
        object.__setattr__(self, "covariance", _frozen_f32(self.covariance, (7, 7)))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, UpdateMessage)
            and self.from_ref == other.from_ref
            and self.to_ref == other.to_ref
            and np.array_equal(self.position, other.position)
            and np.array_equal(self.quat_xyzw, other.quat_xyzw)
            and np.array_equal(self.covariance, other.covariance)
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def edge_key(self) -> tuple[VertexRef, VertexRef]:
        """Identity of the edge, for idempotent insertion."""
        return (self.from_ref, self.to_ref)

    def similarity(self) -> tuple[float, float, float, float, np.ndarray]:
        """(dx_px, dy_px, rotation_rad, log_scale, 4x4 covariance) of a registration edge."""
        qx, qy, qz, qw = (float(v) for v in self.quat_xyzw)
        rotation_rad = 2.0 * math.atan2(qz, qw)
        rotation_rad = math.atan2(math.sin(rotation_rad), math.cos(rotation_rad))
        slots = np.array(SIMILARITY_SLOTS)
        covariance = self.covariance.astype(np.float64)[np.ix_(slots, slots)]
        dx, dy, log_scale = (float(v) for v in self.position)
        return dx, dy, rotation_rad, log_scale, covariance

    def is_similarity(self) -> bool:
        """True if the edge is a pure 2-D similarity (rotation about z only, covariance
        only in the similarity slots), as every registration edge is."""
        if self.quat_xyzw[0] != 0 or self.quat_xyzw[1] != 0:
            return False
        mask = np.ones((POSE_DIM, POSE_DIM), dtype=bool)
        slots = np.array(SIMILARITY_SLOTS)
        mask[np.ix_(slots, slots)] = False
        return not np.any(self.covariance[mask])


def similarity_update(
    from_ref: VertexRef,
    to_ref: VertexRef,
    *,
    dx_px: float,
    dy_px: float,
    rotation_rad: float,
    log_scale: float,
    covariance: np.ndarray,
) -> UpdateMessage:
    """The Update that carries a registration edge (2-D similarity, 4x4 covariance over
    dx, dy, rotation, log_scale)."""
    covariance = np.asarray(covariance, dtype=np.float64).reshape(4, 4)
    full = np.zeros((POSE_DIM, POSE_DIM))
    slots = np.array(SIMILARITY_SLOTS)
    full[np.ix_(slots, slots)] = (covariance + covariance.T) / 2.0
    half = rotation_rad / 2.0
    return UpdateMessage(
        from_ref,
        to_ref,
        position=(dx_px, dy_px, log_scale),
        quat_xyzw=(0.0, 0.0, math.sin(half), math.cos(half)),
        covariance=full,
    )


@dataclass(frozen=True)
class ImageMessage:
    """A vertex's camera image as JPEG, sent so the peer can register it. ``jpeg_quality``
    is the quality it was encoded at, when known (a lean encoding needs it); ``reduction``
    is how many times smaller than the frame its sides are (1, or 2 on a slow link)."""

    ref: VertexRef
    jpeg: bytes
    jpeg_quality: int | None = None
    reduction: int = 1


@dataclass(frozen=True)
class HeadingMessage:
    """A vertex's heading as the robot's compass measured it (graph convention: the
    Pose2 angle), with the compass's standard deviation; a peer puts it in its graph as a
    prior on that vertex's heading, which keeps the robot's chain from turning away."""

    ref: VertexRef
    theta_rad: float
    sigma_rad: float


@dataclass(frozen=True)
class AnchorMessage:
    """The owner's current estimate of one of its own vertices, world frame (graph
    convention: x_px, y_px, theta_rad) with its marginal covariance over Pose2's tangent,
    as of the owner's step ``made_step``. A peer holds the newest anchor per vertex, in
    place of any older one: it carries the owner's later loop corrections to a peer that
    was told the chain before them."""

    ref: VertexRef
    made_step: int
    pose_xyt: tuple[float, float, float]
    covariance: np.ndarray  # (3, 3)


@dataclass(frozen=True)
class RevisionMessage:
    """A newer mean of an own edge the sender told before, as of its step ``made_step``:
    the receiver puts it in place of the edge it holds (and of any older revision). On a
    slow link a peer is told the trajectory as composed odometry whose mean is the sender's
    estimate when sent; the loops the sender closes later reach the peer this way."""

    update: UpdateMessage
    made_step: int


Message = Union[  # noqa: UP007
    StartMessage, UpdateMessage, ImageMessage, HeadingMessage, AnchorMessage, RevisionMessage
]
