"""Statistics of a team's paths, comparable with the seed paper's (frames, steps, travel per
step, back edges per vertex) and the overlaps that make loops and inter-robot edges.

Overlap criterion: two frames "overlap enough to register" when the intersection of their
footprints (squares of side ``frame_px * scale`` turned by the heading) covers at least
``MIN_OVERLAP`` of the smaller footprint. A vertex's back edges are, as in the seed, its edges
to earlier vertices of the same robot: the incremental edge to the previous frame (always)
plus every earlier frame that overlaps enough.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwmap.mission.paths import RobotPath, mission_steps

MIN_OVERLAP = 0.5


@dataclass(frozen=True)
class PathStats:
    frames: int
    longest_path: int
    steps: int
    mean_px_per_step: float
    back_edges_per_vertex: float
    back_edges_std: float
    inter_robot_pairs: int  # overlapping frame pairs of different robots


def footprints(path: RobotPath, frame_px: int) -> np.ndarray:
    """Corners of every frame's footprint, shape (frames, 4, 2), in world pixels."""
    half = 0.5 * frame_px * path.scale
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * half
    cos, sin = np.cos(path.heading_rad)[:, None], np.sin(path.heading_rad)[:, None]
    xs = path.xy_px[:, :1] + cos * local[:, 0] - sin * local[:, 1]
    ys = path.xy_px[:, 1:] + sin * local[:, 0] + cos * local[:, 1]
    return np.stack([xs, ys], axis=-1)


def _overlap(a: np.ndarray, b: np.ndarray, area: float) -> float:
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    return inter / area


def overlapping_pairs(
    a: RobotPath, b: RobotPath, frame_px: int, min_overlap: float = MIN_OVERLAP
) -> list[tuple[int, int]]:
    """Pairs (i, j) of frames of ``a`` and ``b`` whose footprints overlap enough."""
    reach = frame_px * max(a.scale, b.scale) * np.sqrt(2)  # beyond this no overlap at all
    area = (frame_px * min(a.scale, b.scale)) ** 2
    poly_a, poly_b = footprints(a, frame_px), footprints(b, frame_px)
    pairs = []
    for i, centre in enumerate(a.xy_px):
        near = np.flatnonzero(np.hypot(*(b.xy_px - centre).T) < reach)
        pairs += [(i, int(j)) for j in near if _overlap(poly_a[i], poly_b[j], area) >= min_overlap]
    return pairs


def back_edges(path: RobotPath, frame_px: int, min_overlap: float = MIN_OVERLAP) -> np.ndarray:
    """Back edges of each vertex: the incremental one plus earlier overlapping frames."""
    counts = np.zeros(path.frames, dtype=int)
    for i, j in overlapping_pairs(path, path, frame_px, min_overlap):
        if j < i - 1:
            counts[i] += 1
    counts[1:] += 1  # the incremental edge to the previous vertex
    return counts


def path_stats(
    paths: list[RobotPath], frame_px: int, min_overlap: float = MIN_OVERLAP
) -> PathStats:
    """The team's statistics over all vertices of all robots."""
    edges = np.concatenate([back_edges(p, frame_px, min_overlap) for p in paths])
    travel = np.concatenate([np.hypot(*np.diff(p.xy_px, axis=0).T) for p in paths])
    inter = sum(
        len(overlapping_pairs(a, b, frame_px, min_overlap))
        for n, a in enumerate(paths)
        for b in paths[n + 1 :]
    )
    return PathStats(
        frames=sum(p.frames for p in paths),
        longest_path=max(p.frames for p in paths),
        steps=mission_steps(paths) - min(p.start_step for p in paths),
        mean_px_per_step=float(travel.mean()),
        back_edges_per_vertex=float(edges.mean()),
        back_edges_std=float(edges.std()),
        inter_robot_pairs=inter,
    )
