"""The current pose estimates of the graph's placed vertices, kept in arrays.

The graph asks iSAM2 for the whole estimate after every update; copying it into a dict of
``VertexRef`` costs more than the update itself once there are a thousand vertices. Here the
poses stay one (n, 3) array, written in one assignment from gtsam's key-sorted order, and
per-robot queries are array masks.
"""

from __future__ import annotations

import gtsam
import numpy as np

from uwmap.common.vertex import VertexRef


class EstimateTable:
    """(x_px, y_px, theta_rad) of every placed vertex, in placement order."""

    def __init__(self) -> None:
        self._row: dict[VertexRef, int] = {}
        self._robots = np.zeros(0, dtype=np.int64)
        self._vertices = np.zeros(0, dtype=np.int64)
        self._keys = np.zeros(0, dtype=np.uint64)
        self._poses = np.zeros((0, 3))
        self._sorted_rows = np.zeros(0, dtype=np.int64)  # rows in gtsam's key order

    def __contains__(self, ref: object) -> bool:
        return ref in self._row

    def __len__(self) -> int:
        return len(self._row)

    def get(self, ref: VertexRef) -> np.ndarray | None:
        row = self._row.get(ref)
        return None if row is None else self._poses[row].copy()

    def add(self, refs: list[VertexRef]) -> None:
        """New vertices (their poses come with the next ``set_from_values``)."""
        refs = [r for r in refs if r not in self._row]
        if not refs:
            return
        for ref in refs:
            self._row[ref] = len(self._row)
        self._robots = np.concatenate([self._robots, [r.robot for r in refs]])
        self._vertices = np.concatenate([self._vertices, [r.vertex for r in refs]])
        self._keys = np.concatenate([self._keys, np.array([r.key for r in refs], dtype=np.uint64)])
        self._poses = np.vstack([self._poses, np.zeros((len(refs), 3))])
        self._sorted_rows = np.argsort(self._keys, kind="stable")

    def set_from_values(self, values: gtsam.Values) -> None:
        """Every pose from a gtsam solution holding exactly these vertices."""
        poses = gtsam.utilities.extractPose2(values)
        if len(poses) != len(self._row):
            raise ValueError(f"{len(poses)} poses for {len(self._row)} vertices")
        self._poses[self._sorted_rows] = poses

    def refs(self) -> list[VertexRef]:
        return sorted(self._row)

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]:
        """Indices (ascending) and (n, 2) positions of ``robot``'s vertices."""
        rows = np.flatnonzero(self._robots == robot)
        rows = rows[np.argsort(self._vertices[rows], kind="stable")]
        return self._vertices[rows].tolist(), self._poses[rows, :2].copy()

    def as_dict(self) -> dict[VertexRef, np.ndarray]:
        return {ref: self._poses[row].copy() for ref, row in self._row.items()}
