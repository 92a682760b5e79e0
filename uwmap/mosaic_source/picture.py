"""The survey picture, as the seed's Figure 1: the scene with every robot's path and its start
point circled (pure: takes arrays, returns a BGR image)."""

from __future__ import annotations

import cv2
import numpy as np

from uwmap.mission.path_stats import footprints
from uwmap.mission.paths import RobotPath

_FONT = cv2.FONT_HERSHEY_SIMPLEX
# BGR, one per robot in mission order; bright enough to read over grey sand
COLOURS = [(40, 40, 230), (230, 160, 30), (40, 200, 40), (0, 200, 240), (200, 60, 200)]


def draw_paths(
    scene: np.ndarray, paths: list[RobotPath], *, frame_px: int, width_px: int = 1600
) -> np.ndarray:
    """The scene shrunk to ``width_px`` wide, each path drawn over it, starts circled and
    labelled, and the footprint of each start frame outlined."""
    factor = min(width_px / scene.shape[1], 1.0)
    size = (round(scene.shape[1] * factor), round(scene.shape[0] * factor))
    small = cv2.resize(scene, size, interpolation=cv2.INTER_AREA)
    picture = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    shift = 4  # sub-pixel drawing: coordinates carry 4 fractional bits
    thick = 2
    for n, path in enumerate(paths):
        colour = COLOURS[n % len(COLOURS)]
        points = np.round(path.xy_px * factor * (1 << shift)).astype(np.int32)
        cv2.polylines(picture, [points], False, colour, thick, cv2.LINE_AA, shift)
        start = tuple(int(v) for v in points[0])
        radius = max(round(frame_px * path.scale * factor), 10) << shift
        cv2.circle(picture, start, radius, colour, thick, cv2.LINE_AA, shift)
        corners = footprints(path, frame_px)[0] * factor * (1 << shift)
        cv2.polylines(
            picture, [np.round(corners).astype(np.int32)], True, colour, 1, cv2.LINE_AA, shift
        )
        label_at = (int(path.xy_px[0, 0] * factor) + 12, int(path.xy_px[0, 1] * factor) - 12)
        for ink, width in (((0, 0, 0), 4), (colour, 2)):  # a dark outline, then the colour
            cv2.putText(picture, str(path.robot), label_at, _FONT, 0.9, ink, width, cv2.LINE_AA)
    return picture
