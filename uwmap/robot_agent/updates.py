"""Between graph edges and the wire's Start and Update messages.

An Update carries a registration edge as registered: (dx, dy) in the *reference* frame's
pixels, rotation, log-scale and the 4x4 covariance (see ``messages``). The receiver turns it
into a Pose2 edge with the reference robot's footprint scale, as the sender did (``pose``).
A Start carries the robot's first pose: position (x_px, y_px, log of the footprint scale)
and the camera angle theta as a rotation about z.
"""

from __future__ import annotations

import math

import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.graph import Edge, EdgeKind, classify
from uwmap.robot_agent.messages import StartMessage, UpdateMessage, similarity_update

Similarity = tuple[float, float, float, float, np.ndarray]  # dx, dy, rot, log_scale, cov4


def update_of(edge: Edge, similarity: Similarity) -> UpdateMessage:
    """The Update that tells peers about ``edge``, registered as ``similarity``."""
    return update_between(edge.from_ref, edge.to_ref, similarity)


def update_between(from_ref: VertexRef, to_ref: VertexRef, similarity: Similarity) -> UpdateMessage:
    """The Update of ``to_ref`` seen from ``from_ref`` as the 2-D ``similarity``."""
    dx, dy, rot, log_scale, cov4 = similarity
    return similarity_update(
        from_ref,
        to_ref,
        dx_px=dx,
        dy_px=dy,
        rotation_rad=rot,
        log_scale=log_scale,
        covariance=cov4,
    )


def edge_of(update: UpdateMessage, *, reference_scale: float, kind: EdgeKind | None = None) -> Edge:
    """The graph edge of a received Update (its kind from its two vertices by default)."""
    dx, dy, rot, _log_scale, cov4 = update.similarity()
    rel = P.relative_pose_from_similarity(dx, dy, rot, reference_scale=reference_scale)
    cov = P.tangent_covariance(cov4, reference_scale=reference_scale)
    return Edge(
        update.from_ref,
        update.to_ref,
        kind or classify(update.from_ref, update.to_ref),
        (rel.x(), rel.y(), rel.theta()),
        cov,
    )


def start_of(robot: int, pose_xyt: tuple[float, float, float], scale: float) -> StartMessage:
    """A robot's Start message: its first vertex's pose and its footprint scale."""
    x, y, theta = pose_xyt
    return StartMessage(robot, (x, y, math.log(scale)), P.quat_xyzw_from_yaw(theta))


def start_pose(message: StartMessage) -> tuple[VertexRef, tuple[float, float, float], float]:
    """(first vertex, its pose x, y, theta, footprint scale) of a received Start."""
    x, y, log_scale = (float(v) for v in message.position)
    theta = P.yaw_from_quat_xyzw(message.quat_xyzw)
    return VertexRef(message.robot, 0), (x, y, theta), math.exp(log_scale)
