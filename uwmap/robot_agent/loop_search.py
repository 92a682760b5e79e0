"""Which stored frames may overlap a frame: a k-d tree over estimated positions.

The tree is rebuilt whenever the estimates it was built from change (iSAM2 moves old
vertices after every loop closure); for a few hundred vertices a rebuild costs less than a
tenth of a millisecond, so exactness wins over incremental bookkeeping. A query returns the
nearest candidates first, spread along the trajectory so that a handful of registrations
covers different passes over the same place rather than neighbouring frames of one pass.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
from scipy.spatial import cKDTree

FOOTPRINT_OVERLAP_RADIUS = 0.8  # of the footprint side: beyond it the overlap is < ~20%


class FootprintIndex:
    """Estimated positions of one set of vertices (indices of one robot), searchable."""

    def __init__(self) -> None:
        self._ids = np.zeros(0, dtype=np.int64)
        self._xy = np.zeros((0, 2))
        self._tree: cKDTree | None = None

    def update(self, ids: Sequence[int], xy: np.ndarray) -> None:
        """Point the index at the current estimates; rebuilds the tree if they changed."""
        ids_arr = np.asarray(ids, dtype=np.int64)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if np.array_equal(ids_arr, self._ids) and np.array_equal(xy, self._xy):
            return
        self._ids, self._xy = ids_arr, xy.copy()
        self._tree = cKDTree(self._xy) if len(self._ids) else None

    def __len__(self) -> int:
        return len(self._ids)

    def near(
        self,
        xy: np.ndarray,
        radius_px: float,
        *,
        exclude: Collection[int] = (),
        max_count: int = 2,
        min_separation: int = 4,
    ) -> list[int]:
        """Up to ``max_count`` indices within ``radius_px`` of ``xy``, nearest first, none in
        ``exclude`` and no two closer than ``min_separation`` along the trajectory."""
        if self._tree is None or max_count <= 0:
            return []
        found = self._tree.query_ball_point(np.asarray(xy, dtype=np.float64), radius_px)
        if not found:
            return []
        rows = np.asarray(found)
        dist = np.hypot(*(self._xy[rows] - np.asarray(xy)[None, :]).T)
        chosen: list[int] = []
        for row in rows[np.argsort(dist, kind="stable")]:
            vertex = int(self._ids[row])
            if vertex in exclude or any(abs(vertex - c) < min_separation for c in chosen):
                continue
            chosen.append(vertex)
            if len(chosen) == max_count:
                break
        return chosen


def search_radius_px(footprint_px: float) -> float:
    """How far to look: the radius within which two footprints overlap enough to register.
    (Growing it by the estimates' uncertainty would need their marginals each step.)"""
    return FOOTPRINT_OVERLAP_RADIUS * footprint_px
