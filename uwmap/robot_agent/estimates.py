"""The current pose estimates of the graph's placed vertices, kept in arrays.

Poses stay one (n, 3) array, per-robot queries are array masks. After an iSAM2 update the
table is only marked stale: a row is re-read from the solver when it is asked for (one
key at a time while few are asked for, all at once from gtsam's key-sorted order once a
quarter of them are). An agent reads a few poses between its updates and the whole map
once a step, and copying the whole estimate after every update cost more than the update
itself once there were a few thousand vertices. A row read later holds exactly what the
whole estimate would have held: both read the solver's current linearization point and
delta.

Rows added since the last update are not in the solver yet: they hold the pose they were
added with (the graph places a new vertex where the edge that reaches it puts it, and
solves once a step) until the next update makes them solver rows like the others.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

from uwmap.common.vertex import VertexRef

# Past this share of the rows read one by one since the last update, the rest are read
# at once (one key costs about three times its share of a whole read).
READ_ALL_SHARE = 0.25

ReadOne = Callable[[int], tuple[float, float, float]]  # gtsam key -> (x_px, y_px, theta_rad)
ReadAll = Callable[[], gtsam.Values]


class EstimateTable:
    """(x_px, y_px, theta_rad) of every placed vertex, in placement order."""

    def __init__(self) -> None:
        self._row: dict[VertexRef, int] = {}
        self._robots = np.zeros(0, dtype=np.int64)
        self._vertices = np.zeros(0, dtype=np.int64)
        self._keys = np.zeros(0, dtype=np.uint64)
        self._poses = np.zeros((0, 3))
        self._fresh = np.zeros(0, dtype=bool)  # rows that hold the solver's current pose
        self._solved = 0  # rows below this are in the solver; the rest were added since
        self._read_since = 0  # rows read one by one since the table went stale
        self._sorted_rows = np.zeros(0, dtype=np.int64)  # rows in gtsam's key order
        self._sorted_keys = np.zeros(0, dtype=np.uint64)
        self._buffers = (self._robots, self._vertices, self._keys, self._poses, self._fresh)
        self._source: tuple[ReadOne, ReadAll] | None = None
        # each robot's rows in vertex order: an agent asks for every robot's positions a
        # step (the strategy, per peer), and a mask over all rows each time grew with the map
        self._robot_rows: dict[int, np.ndarray] = {}
        # whether the last stale spell after each kind of update ended in a whole read: an
        # agent reads every row after its gating update (the strategy looks at every robot)
        # and few after its placing one, so a whole read comes first where it came last time
        self._whole_after: dict[str, bool] = {}
        self._kind: str | None = None
        self._read_whole = False
        self._at_once = False

    def __contains__(self, ref: object) -> bool:
        return ref in self._row

    def __len__(self) -> int:
        return len(self._row)

    def get(self, ref: VertexRef) -> np.ndarray | None:
        row = self._row.get(ref)
        if row is None:
            return None
        if not self._fresh[row]:
            self._read_rows(np.array([row]))
        return self._poses[row].copy()

    def solved(self, ref: VertexRef) -> bool:
        """Whether ``ref``'s row is in the solver (not added since the last update)."""
        return self._row[ref] < self._solved

    def add(self, refs: list[VertexRef], poses: list[tuple[float, float, float]]) -> None:
        """New vertices with their poses, held until the solver changes (``stale``)."""
        new = [(r, p) for r, p in zip(refs, poses, strict=True) if r not in self._row]
        if not new:
            return
        start = len(self._row)
        for ref, _ in new:
            self._row[ref] = len(self._row)
        self._grow(len(self._row))
        rows = slice(start, len(self._row))
        self._robots[rows] = [r.robot for r, _ in new]
        self._vertices[rows] = [r.vertex for r, _ in new]
        keys = np.array([r.key for r, _ in new], dtype=np.uint64)
        self._keys[rows] = keys
        self._poses[rows] = [p for _, p in new]
        self._fresh[rows] = True
        # the new rows merged into gtsam's key order (keys are unique: as a full sort)
        order = np.argsort(keys, kind="stable")
        at = np.searchsorted(self._sorted_keys, keys[order])
        self._sorted_rows = np.insert(
            self._sorted_rows, at, np.arange(start, len(self._row))[order]
        )
        self._sorted_keys = np.insert(self._sorted_keys, at, keys[order])
        for robot in {r.robot for r, _ in new}:
            self._robot_rows.pop(robot, None)

    def _grow(self, size: int) -> None:
        """The row arrays as views of ``size`` rows into buffers that double when full (a
        copy of every row for each update's few new ones cost more than the update)."""
        if size > len(self._buffers[0]):
            capacity = max(size, 2 * len(self._buffers[0]), 64)
            grown = []
            for buffer in self._buffers:
                bigger = np.zeros((capacity, *buffer.shape[1:]), dtype=buffer.dtype)
                bigger[: len(buffer)] = buffer
                grown.append(bigger)
            self._buffers = tuple(grown)
        robots, vertices, keys, poses, fresh = self._buffers
        self._robots, self._vertices, self._keys = robots[:size], vertices[:size], keys[:size]
        self._poses, self._fresh = poses[:size], fresh[:size]

    def stale(self, read_one: ReadOne, read_all: ReadAll, kind: str | None = None) -> None:
        """The solver changed: every row is re-read from it when next asked for. ``kind``
        names the update: if every row was read after the last update of that kind, the
        first row asked for now brings every row at once."""
        if self._kind is not None:
            self._whole_after[self._kind] = self._read_whole
        self._kind, self._read_whole = kind, False
        self._at_once = kind is not None and self._whole_after.get(kind, False)
        self._source = (read_one, read_all)
        self._fresh[:] = False
        self._read_since = 0
        self._solved = len(self._row)

    def detach(self) -> None:
        """Every row read from the solver, which is not asked again (it may go)."""
        self._read_rows(np.arange(len(self._row)))
        self._source = None

    def drop_unsolved(self) -> None:
        """Forget the rows added since the last update (the update that was to place
        them failed)."""
        solved = self._solved
        if len(self._row) == solved:
            return
        for ref in [ref for ref, row in self._row.items() if row >= solved]:
            del self._row[ref]
        kept = self._sorted_rows < solved
        self._sorted_rows, self._sorted_keys = self._sorted_rows[kept], self._sorted_keys[kept]
        self._robot_rows.clear()
        self._grow(solved)

    def set_from_values(self, values: gtsam.Values) -> None:
        """Every pose from a gtsam solution holding exactly these vertices, or exactly
        the solver's (the rows added since keep theirs)."""
        poses = gtsam.utilities.extractPose2(values)
        if len(poses) == len(self._row):
            self._poses[self._sorted_rows] = poses
            self._solved = len(self._row)
        elif len(poses) == self._solved:
            self._poses[self._sorted_rows[self._sorted_rows < self._solved]] = poses
        else:
            raise ValueError(f"{len(poses)} poses for {len(self._row)} vertices")
        self._fresh[:] = True

    def _read_rows(self, rows: np.ndarray) -> None:
        stale_rows = rows[~self._fresh[rows]]
        if not stale_rows.size:
            return
        assert self._source is not None, "a stale row without a solver to read it from"
        read_one, read_all = self._source
        if self._at_once or self._read_since + stale_rows.size > READ_ALL_SHARE * len(self._row):
            self.set_from_values(read_all())
            self._read_whole = True
            return
        for row in stale_rows.tolist():
            self._poses[row] = read_one(int(self._keys[row]))
        self._fresh[stale_rows] = True
        self._read_since += stale_rows.size

    def held(self) -> dict[VertexRef, np.ndarray]:
        """Every row as it is held now, without reading the solver (stale rows hold the
        pose last read, or the first guess): a start for a re-solve after a failure."""
        return {ref: self._poses[row].copy() for ref, row in self._row.items()}

    def refs(self) -> list[VertexRef]:
        return sorted(self._row)

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]:
        """Indices (ascending) and (n, 2) positions of ``robot``'s vertices."""
        ids, poses = self.poses(robot)  # a copy already
        return ids, poses[:, :2]

    def poses(self, robot: int) -> tuple[list[int], np.ndarray]:
        """Indices (ascending) and (n, 3) poses of ``robot``'s vertices."""
        rows = self._robot_rows.get(robot)
        if rows is None:
            rows = np.flatnonzero(self._robots == robot)
            rows = rows[np.argsort(self._vertices[rows], kind="stable")]
            self._robot_rows[robot] = rows
        self._read_rows(rows)
        return self._vertices[rows].tolist(), self._poses[rows]

    def as_dict(self) -> dict[VertexRef, np.ndarray]:
        self._read_rows(np.arange(len(self._row)))
        return self.held()
