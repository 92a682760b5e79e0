"""Where a frame lies in the world, written once for the camera that renders it and the
mosaic that puts it back, and the one way angles are wrapped.

World frame = the scene's pixel grid (x right, y down, origin at the centre of the
top-left pixel). A frame of N x N pixels with centre c = (N - 1) / 2 maps its pixel
(u = column, v = row) to the world by the pose (x, y, heading theta, scale s) as

    x_world = x + s * (cos(theta) * (u - c) - sin(theta) * (v - c))
    y_world = y + s * (sin(theta) * (u - c) + cos(theta) * (v - c))

A camera tilted by roll and pitch sees the floor through a homography instead
(``floor_homography``, the source's alone: the robots know nothing of their tilt); (x, y) is
then where the optical axis meets the floor, still the frame centre.
"""

import math
from typing import overload

import numpy as np


@overload
def wrap_angle(angle_rad: float) -> float: ...
@overload
def wrap_angle(angle_rad: np.ndarray) -> np.ndarray: ...
def wrap_angle(angle_rad: float | np.ndarray) -> float | np.ndarray:
    """An angle (or an array of them) wrapped into [-pi, pi)."""
    if isinstance(angle_rad, np.ndarray):
        return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi
    return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


def frame_to_world(
    x_px: float, y_px: float, heading_rad: float, scale: float, frame_px: int
) -> np.ndarray:
    """The 2x3 affine matrix taking frame pixel (u, v, 1) to world (x, y)."""
    c = (frame_px - 1) / 2
    cos, sin = scale * math.cos(heading_rad), scale * math.sin(heading_rad)
    return np.array(
        [
            [cos, -sin, x_px - cos * c + sin * c],
            [sin, cos, y_px - sin * c - cos * c],
        ]
    )


def focal_px(frame_px: int, opening_deg: float) -> float:
    """The pinhole's focal length in frame pixels: (N / 2) / tan(opening / 2)."""
    return 0.5 * frame_px / math.tan(math.radians(opening_deg) / 2)


def camera_rotation(heading_rad: float, roll_rad: float, pitch_rad: float) -> np.ndarray:
    """The camera's axes in the world, as the columns of a 3x3 rotation: Rz(heading) Ry(pitch)
    Rx(roll). World z points down into the floor (x right, y down, so z = x cross y); the
    camera's x is +u (along the heading), y is +v, z its optical axis, down when level.
    Roll turns the starboard (+v) side down, pitch the nose (+u) up."""
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    rz = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def floor_homography(
    x_px: float,
    y_px: float,
    heading_rad: float,
    scale: float,
    frame_px: int,
    *,
    roll_rad: float,
    pitch_rad: float,
    focal_length_px: float,
) -> np.ndarray:
    """The 3x3 homography taking frame pixel (u, v, 1) to the floor point (x, y, 1) it sees,
    for a pinhole of focal length ``focal_length_px`` (frame pixels) at altitude
    ``scale * focal_length_px`` world pixels, turned by ``camera_rotation``. The pose is where
    the optical axis meets the floor, so the frame centre maps to (x, y) whatever the tilt;
    without tilt this is ``frame_to_world``."""
    c = (frame_px - 1) / 2
    f = focal_length_px
    h = scale * f
    rotation = camera_rotation(heading_rad, roll_rad, pitch_rad)
    axis = rotation[:, 2]  # the optical axis in the world, its z > 0 (downwards)
    cx, cy = x_px - h * axis[0] / axis[2], y_px - h * axis[1] / axis[2]
    to_ray = np.array([[1.0, 0.0, -c], [0.0, 1.0, -c], [0.0, 0.0, f]])
    onto_floor = np.array([[h, 0.0, cx], [0.0, h, cy], [0.0, 0.0, 1.0]])
    homography = onto_floor @ rotation @ to_ray
    return homography / homography[2, 2]
