"""A robot's photomosaic: every image it holds, placed at its optimized pose.

Pure: arrays in, an image out. A frame is placed as the camera took it
(``uwmap.common.frames``); the canvas is the world scaled by ``zoom``.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from uwmap.common.frames import frame_to_world
from uwmap.common.vertex import VertexRef


def frame_to_canvas(
    pose_xyt: tuple[float, float, float], scale: float, frame_px: int, zoom: float
) -> np.ndarray:
    """2x3 affine from frame pixel (u, v) to canvas pixel, for ``cv2.warpAffine``."""
    x, y, theta = pose_xyt
    return zoom * frame_to_world(x, y, theta, scale, frame_px)


def render_mosaic(
    frames: Mapping[VertexRef, np.ndarray],
    poses: Mapping[VertexRef, tuple[float, float, float]],
    *,
    scales: Mapping[int, float],
    scene_size_px: tuple[int, int] | None = None,
    zoom: float = 0.25,
) -> np.ndarray:
    """The grey mosaic (uint8, zero where no image lies) of every frame that has a pose,
    later vertices of a robot over earlier ones, robots in id order. The canvas is the
    scene (width, height) if given, else the world from the origin to the farthest tile."""
    if scene_size_px is None:
        extent_x = max((p[0] for p in poses.values()), default=0.0)
        extent_y = max((p[1] for p in poses.values()), default=0.0)
        margin = max((img.shape[1] for img in frames.values()), default=0) * max(
            scales.values(), default=1.0
        )
        scene_size_px = (int(extent_x + margin), int(extent_y + margin))
    width, height = (max(1, int(round(d * zoom))) for d in scene_size_px)
    canvas = np.zeros((height, width), np.uint8)
    for ref in sorted(ref for ref in frames if ref in poses):
        image = frames[ref]
        frame_px = image.shape[1]
        matrix = frame_to_canvas(poses[ref], scales.get(ref.robot, 1.0), frame_px, zoom)
        corners = np.array([[0, 0, 1], [frame_px, 0, 1], [0, frame_px, 1], [frame_px, frame_px, 1]])
        projected = corners @ matrix.T
        left, top = np.floor(projected.min(axis=0)).astype(int)
        right, bottom = np.ceil(projected.max(axis=0)).astype(int)
        left, top = max(left, 0), max(top, 0)
        right, bottom = min(right, width), min(bottom, height)
        if right <= left or bottom <= top:
            continue  # outside the scene
        local = matrix.copy()
        local[:, 2] -= (left, top)  # warp only into the tile's bounding box
        size = (right - left, bottom - top)
        patch = cv2.warpAffine(image, local, size, flags=cv2.INTER_LINEAR)
        mask = cv2.warpAffine(np.full_like(image, 255), local, size, flags=cv2.INTER_NEAREST)
        region = canvas[top:bottom, left:right]
        np.copyto(region, patch, where=mask > 0)
    return canvas
