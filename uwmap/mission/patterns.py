"""Survey patterns as dense polylines in world pixels (axes and signs as in ``paths.py``).

Generated patterns are built about the origin in their own frame (x along ``size_px[0]``,
y along ``size_px[1]``), turned by ``rotation_rad`` (positive from +x towards +y) and moved
to ``center_px``. Curves are sampled every ~2 px; the robot's speed is applied later.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

_SAMPLE_PX = 2.0


def pattern_polyline(
    *,
    kind: str,
    waypoints_px: Sequence[tuple[float, float]] = (),
    center_px: tuple[float, float] | None = None,
    size_px: tuple[float, float] | None = None,
    lanes: int = 4,
    turns: float = 2.0,
    laps: int = 1,
    rotation_rad: float = 0.0,
) -> np.ndarray:
    """The pattern's polyline, shape (n, 2), in travel order."""
    if kind == "waypoints":
        return np.asarray(waypoints_px, dtype=float)
    assert center_px is not None and size_px is not None  # PathConfig validates this
    half_w, half_h = 0.5 * size_px[0], 0.5 * size_px[1]
    if kind == "lawnmower":
        local = _lawnmower(half_w, half_h, lanes)
    else:
        extent = math.pi * (half_w + half_h) * (laps if kind != "spiral" else turns)
        t = np.linspace(0.0, 1.0, max(int(extent / _SAMPLE_PX), 16))
        if kind == "loop":  # an ellipse, starting at its +x end
            angle = 2 * math.pi * laps * t
            local = np.column_stack([half_w * np.cos(angle), half_h * np.sin(angle)])
        elif kind == "figure_eight":  # a lemniscate of Gerono, crossing itself at the centre
            angle = 2 * math.pi * laps * t
            local = np.column_stack([half_w * np.sin(angle), half_h * np.sin(2 * angle)])
        elif kind == "spiral":  # Archimedean, outwards from a quarter of the size
            angle = 2 * math.pi * turns * t
            radius = 0.25 + 0.75 * t
            local = np.column_stack(
                [half_w * radius * np.cos(angle), half_h * radius * np.sin(angle)]
            )
        else:
            raise ValueError(f"unknown path kind {kind!r}")
    cos, sin = math.cos(rotation_rad), math.sin(rotation_rad)
    turned = local @ np.array([[cos, sin], [-sin, cos]])  # row vectors: R(rotation) @ p
    return turned + np.asarray(center_px, dtype=float)


def _lawnmower(half_w: float, half_h: float, lanes: int) -> np.ndarray:
    """Lanes along x, alternating direction, stepped along y."""
    ys = np.linspace(-half_h, half_h, lanes) if lanes > 1 else np.zeros(1)
    corners = []
    for lane, y in enumerate(ys):
        xs = (-half_w, half_w) if lane % 2 == 0 else (half_w, -half_w)
        corners += [(xs[0], y), (xs[1], y)]
    return np.array(corners, dtype=float)


def round_corners(points: np.ndarray, radius_px: float) -> np.ndarray:
    """Replace each interior corner by a circular arc (a fillet) of up to ``radius_px``,
    so the heading turns smoothly; the radius shrinks where segments are short."""
    if len(points) < 3:
        return points
    out = [points[0]]
    for prev, corner, nxt in zip(points[:-2], points[1:-1], points[2:], strict=True):
        a, b = prev - corner, nxt - corner
        la, lb = np.hypot(*a), np.hypot(*b)
        if la == 0 or lb == 0:
            continue
        ua, ub = a / la, b / lb
        inner = math.acos(float(np.clip(ua @ ub, -1.0, 1.0)))  # angle between the two legs
        if inner > math.pi - 1e-6:  # straight on
            out.append(corner)
            continue
        cut = radius_px / math.tan(inner / 2)  # distance from the corner to the tangent points
        cut = min(cut, 0.5 * la, 0.5 * lb)
        radius = cut * math.tan(inner / 2)
        start, end = corner + ua * cut, corner + ub * cut
        bisector = (ua + ub) / np.hypot(*(ua + ub))
        centre = corner + bisector * (radius / math.sin(inner / 2))
        a0 = math.atan2(*(start - centre)[::-1])
        a1 = math.atan2(*(end - centre)[::-1])
        sweep = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi  # the short way round
        n = max(int(abs(sweep) * radius / _SAMPLE_PX), 2)
        angles = a0 + sweep * np.linspace(0.0, 1.0, n)
        out += list(centre + radius * np.column_stack([np.cos(angles), np.sin(angles)]))
    out.append(points[-1])
    return np.array(out)
