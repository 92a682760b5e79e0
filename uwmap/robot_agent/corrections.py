"""Corrections: what a slow link's peer holds of the own trajectory, brought up to date.

On a link too slow for every own loop edge, the loops wait (``deferred``) and a peer is told
the trajectory as composed odometry whose mean is the owner's estimate when sent. The loops
the owner closes later move its estimate of vertices told long ago, and the peer's copy of
them stays where it was: at 300 bit/s on the realistic mission the peers' chains in a map
were up to four times as far off as their owners' maps hold them. Two kinds of message, a
few bytes each, carry the owner's estimate now, within a share of the link (``SHARE``):

- an anchor (35 bytes): the owner's estimate of one vertex the peer holds, with its
  marginal, a prior in the peer's graph in place of the vertex's older anchor. It moves a
  copy that is far off (``MIN_MOVE_FOOTPRINTS``) back where the owner has it; but it is
  absolute and counts the chain again, so it is kept for large moves;
- a revision (39 or 43 bytes, compact): one told segment of the chain (a composed
  Update) with the owner's estimate of it now for its mean and the chain's covariance as
  before, in place of the segment the peer holds: it mends the copy's shape and adds no
  information twice.

Each opportunity goes to an anchor if a vertex moved that far, else to the revision of the
segment furthest off (``PeerChain.most_off``). On `realistic` (3 seeds) anchors alone took
`gain` at 300 bit/s from 15.71 to 8.08 px but made 600 bit/s worse (4.18 to 4.47);
revisions alone gave 10.18 and 4.04; both, 9.03 and 4.00 (docs/results.md).

Pure. ``AnchorLedger`` keeps, for one peer, where the owner's estimate of each own vertex
that peer can place stood when the peer was last told of it (by the chain or an anchor),
and picks the vertex that has moved most since. An anchor also moves the peer's copy of the
vertices around it, so those count as told in part (``REACH``, a linear fall-off).
"""

from __future__ import annotations

import numpy as np

# A vertex that moved less since the peer was told is not worth 35 bytes that an image's
# share of the link would carry: on `realistic` (128 px footprints) at 600 bit/s, anchors of
# moves from 1 px on cost a fifth of the images and made the maps worse (4.86 px against
# 4.18 without); from 8 px on they were as good at 300 bit/s and no worse at 600.
MIN_MOVE_FOOTPRINTS = 1.0 / 16.0
SHARE = 0.2  # of a link's capacity, at most, while it does not keep up
REACH = 10  # own vertices either side that an anchor drags along in the peer's copy
# A segment is as far off as its translation plus its turn times this lever (a turn moves
# what follows it), and worth a revision from this far off on
REVISION_LEVER_FOOTPRINTS = 4.0
REVISION_MIN_FOOTPRINTS = 1.0 / 32.0


class AnchorLedger:
    """What one peer was last told of where the own vertices it can place are."""

    def __init__(self, footprint_px: float) -> None:
        self.min_move_px = MIN_MOVE_FOOTPRINTS * footprint_px
        self._told: dict[int, np.ndarray] = {}  # own vertex -> (x, y) when last told
        self.credit_bytes = 0.0

    def note_told(self, vertex: int, xy: np.ndarray | None) -> None:
        """The peer was told ``vertex`` (by the chain) with the owner's estimate ``xy``."""
        if xy is not None:
            self._told[vertex] = np.asarray(xy[:2], dtype=np.float64).copy()

    def earn(self, capacity_bytes: float, cost_bytes: float) -> bool:
        """A step's share of the link; True if it affords an anchor of ``cost_bytes``.
        Credit is held to two anchors: a link idle for long does not buy a burst."""
        self.credit_bytes = min(self.credit_bytes + SHARE * capacity_bytes, 2.0 * cost_bytes)
        return self.credit_bytes >= cost_bytes

    def most_moved(self, ids: list[int], xy: np.ndarray) -> int | None:
        """The told vertex whose estimate (``ids`` ascending with positions ``xy``, as the
        graph gives them) moved most since the peer was told, if by ``min_move_px``."""
        if not self._told or not ids:
            return None
        told = np.fromiter(self._told, dtype=np.int64, count=len(self._told))
        rows, placed = rows_of(np.asarray(ids), told)
        if not placed.any():
            return None
        told, rows = told[placed], rows[placed]
        was = np.array([self._told[int(v)] for v in told])
        moved = np.hypot(*(xy[rows] - was).T)
        best = int(np.argmax(moved))
        return int(told[best]) if moved[best] >= self.min_move_px else None

    def spend(self, cost_bytes: float) -> None:
        self.credit_bytes -= cost_bytes

    def note_anchor(self, vertex: int, ids: list[int], xy: np.ndarray) -> None:
        """An anchor of ``vertex`` went to the peer: it and, in part, the told vertices
        within ``REACH`` of it are now where the estimate (``ids``, ``xy``) has them."""
        near = np.array([v for v in range(vertex - REACH, vertex + REACH + 1) if v in self._told])
        if not near.size:
            return
        rows, placed = rows_of(np.asarray(ids), near)
        for other, row in zip(near[placed].tolist(), rows[placed].tolist(), strict=True):
            was = self._told[other]
            weight = 1.0 - abs(other - vertex) / (REACH + 1)
            self._told[other] = was + weight * (xy[row] - was)


def rows_of(ids: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of ``vertices`` in ``ids`` (ascending, as the graph gives a robot's), and
    which of them are there at all."""
    if not len(ids):
        return np.zeros(len(vertices), dtype=np.int64), np.zeros(len(vertices), dtype=bool)
    rows = np.minimum(np.searchsorted(ids, vertices), len(ids) - 1)
    return rows, ids[rows] == vertices
