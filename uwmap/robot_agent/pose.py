"""Pose conventions of the agent, written once: frames, headings, scale, quaternions.

- World frame = the scene image's pixel grid (x = column to the right, y = row down).
- A vertex's pose is a ``gtsam.Pose2`` ``pose_world_from_frame`` = (x_px, y_px, theta_rad):
  a frame pixel p (measured from the frame centre, x right, y down) sits in the world at
  ``(x, y) + s * R(theta) @ p``, with s the robot's footprint scale (altitude; 1 = 128 px
  footprint for a 128 px frame) and ``R(a) = [[cos a, -sin a], [sin a, cos a]]``.
- theta is the *camera* angle; ``camera_angle_from_heading`` converts the mission's heading
  (direction of travel) into it, in one place.
- Scale is not a graph variable: each robot flies its path at one altitude (the mission's
  ``path.altitude``), known to itself and sent to its peers as the Start pose's z = log(s).
  A registration's own scale estimate is only used as a consistency check (see frontend).
- An edge from vertex a to vertex b is the relative pose ``pose_a^-1 * pose_b`` (b seen
  from a), as in ``messages.UpdateMessage``.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from uwmap.common.frames import wrap_angle

# The camera's x axis points along the direction of travel (see mosaic_source's renderer);
# change this one constant if the renderer's convention differs.
CAMERA_ANGLE_OFFSET_RAD = 0.0


def camera_angle_from_heading(heading_rad: float) -> float:
    """The graph's theta of a frame whose robot travels along ``heading_rad``."""
    return wrap_angle(heading_rad + CAMERA_ANGLE_OFFSET_RAD)


def heading_from_camera_angle(theta_rad: float) -> float:
    """Inverse of ``camera_angle_from_heading`` (for outputs compared with the truth)."""
    return wrap_angle(theta_rad - CAMERA_ANGLE_OFFSET_RAD)


def quat_xyzw_from_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w order) of a rotation by ``yaw_rad`` about z."""
    return (0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0))


def yaw_from_quat_xyzw(quat_xyzw: np.ndarray | tuple[float, ...]) -> float:
    """Rotation about z of a quaternion given in (x, y, z, w) order; tilt is ignored."""
    qx, qy, qz, qw = (float(q) for q in quat_xyzw)
    # yaw of a general quaternion (ZYX Euler); equals 2 atan2(qz, qw) for a pure z rotation
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def relative_pose_from_similarity(
    dx_px: float, dy_px: float, rotation_rad: float, *, reference_scale: float
) -> gtsam.Pose2:
    """The Pose2 edge ``pose_ref^-1 * pose_moving`` of a registration that says the moving
    frame's centre lies at (dx, dy) reference-frame pixels and is turned by ``rotation_rad``.

    Reference-frame pixels are ``reference_scale`` world pixels each, so the translation in
    the reference's world-scaled body frame is ``reference_scale * (dx, dy)``.
    """
    return gtsam.Pose2(reference_scale * dx_px, reference_scale * dy_px, wrap_angle(rotation_rad))


def tangent_covariance(covariance4: np.ndarray, *, reference_scale: float) -> np.ndarray:
    """The 3x3 covariance over Pose2's (x, y, theta) of a registration's 4x4 covariance over
    (dx, dy, rotation, log_scale): the log-scale row and column are dropped (scale is not a
    graph variable) and the translation is scaled to world pixels."""
    cov = np.asarray(covariance4, dtype=np.float64)[:3, :3]
    jac = np.diag([reference_scale, reference_scale, 1.0])
    cov = jac @ cov @ jac.T
    return 0.5 * (cov + cov.T)


def similarity_from_relative_pose(
    relative: gtsam.Pose2, *, reference_scale: float
) -> tuple[float, float, float]:
    """Inverse of ``relative_pose_from_similarity``: (dx, dy) in reference pixels, rotation."""
    return (relative.x() / reference_scale, relative.y() / reference_scale, relative.theta())


def pose_array(pose: gtsam.Pose2) -> np.ndarray:
    """(x, y, theta) of a Pose2 as a float64 array."""
    return np.array([pose.x(), pose.y(), pose.theta()])
