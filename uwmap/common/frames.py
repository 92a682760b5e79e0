"""Where a frame lies in the world, written once for the camera that renders it and the
mosaic that puts it back, and the one way angles are wrapped.

World frame = the scene's pixel grid (x right, y down, origin at the centre of the
top-left pixel). A frame of N x N pixels with centre c = (N - 1) / 2 maps its pixel
(u = column, v = row) to the world by the pose (x, y, heading theta, scale s) as

    x_world = x + s * (cos(theta) * (u - c) - sin(theta) * (v - c))
    y_world = y + s * (sin(theta) * (u - c) + cos(theta) * (v - c))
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
