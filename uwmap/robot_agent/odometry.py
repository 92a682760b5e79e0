"""Composed odometry: when a link cannot carry every consecutive edge, a peer is told the
composition of a run of them, with its covariance propagated to first order.

Pure (gtsam's Pose2 for the algebra). Each robot's backbone (its incremental, skip and
bridge edges) is a tree: every vertex but the first has one parent edge, from the vertex
before it or the one before that. ``PeerChain`` keeps, for one peer, the own vertices that
peer can place (its "keys", vertex 0 by the Start) and turns the edges from the nearest key
ancestor of a vertex into one Update, so that the vertex becomes a key too. On a fast link
every new vertex becomes a key at once and the Update is the edge itself, as registered; on
a slow one the keys thin out to what the link can carry, and to the vertices the peer needs
(those whose images it gets, those in an edge it is told).

Composition, in gtsam's convention (a perturbation on the right): for T = A o B,
Sigma_T = Ad(B^-1) Sigma_A Ad(B^-1)^T + Sigma_B.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gtsam
import numpy as np

from uwmap.common.frames import wrap_angle
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.corrections import rows_of
from uwmap.robot_agent.graph import Edge
from uwmap.robot_agent.messages import UpdateMessage, similarity_update
from uwmap.robot_agent.updates import Similarity, update_between, update_of

BACKBONE_KINDS = ("incremental", "skip", "bridge")


def compose(edges: Sequence[Edge]) -> tuple[tuple[float, float, float], np.ndarray]:
    """The Pose2 (x, y, theta) and 3x3 covariance of a chain of edges, first to last."""
    pose = gtsam.Pose2()
    covariance = np.zeros((3, 3))
    for edge in edges:
        step = gtsam.Pose2(*edge.measurement)
        adjoint = step.inverse().AdjointMap()
        covariance = adjoint @ covariance @ adjoint.T + np.asarray(edge.covariance)
        pose = pose.compose(step)
    return (pose.x(), pose.y(), pose.theta()), 0.5 * (covariance + covariance.T)


def composed_update(
    chain: Sequence[tuple[Edge, Similarity]],
    *,
    reference_scale: float,
    estimated: gtsam.Pose2 | None = None,
) -> UpdateMessage:
    """One Update for a chain of own backbone edges (first to last): the registration as
    registered when the chain is one edge, else the composition in the first vertex's
    pixels, its log-scale variance the sum of the chain's. ``estimated``, the sender's
    estimate of the last vertex relative to the first, replaces the composition's mean:
    the own loops have corrected it, and a peer told only the chain would carry its drift
    (a 0.02 rad error over 25 steps turned the rest of a peer's map by as much). The
    covariance stays the chain's, which does not count those loops."""
    if len(chain) == 1:
        edge, similarity = chain[0]
        return update_of(edge, similarity)
    edges = [edge for edge, _ in chain]
    (x, y, theta), covariance = compose(edges)
    if estimated is not None:
        x, y, theta = estimated.x(), estimated.y(), estimated.theta()
    dx, dy, rotation = P.similarity_from_relative_pose(
        gtsam.Pose2(x, y, theta), reference_scale=reference_scale
    )
    cov4 = np.zeros((4, 4))
    to_pixels = np.diag([1.0 / reference_scale, 1.0 / reference_scale, 1.0])
    cov4[:3, :3] = to_pixels @ covariance @ to_pixels.T
    cov4[3, 3] = sum(float(similarity[4][3, 3]) for _, similarity in chain)
    log_scale = sum(float(similarity[3]) for _, similarity in chain)
    return similarity_update(
        edges[0].from_ref,
        edges[-1].to_ref,
        dx_px=dx,
        dy_px=dy,
        rotation_rad=rotation,
        log_scale=log_scale,
        covariance=cov4,
    )


class PeerChain:
    """What one peer can follow of the own trajectory: the vertices it can place."""

    def __init__(self, robot: int, *, keep_segments: bool = True) -> None:
        self.robot = robot
        self.keep_segments = keep_segments  # for revisions (``corrections``)
        self.keys: set[int] = {0}  # placed by the Start
        self.newest_key = 0
        self.heading_vertex: int | None = None  # the last key whose compass heading it got
        self.last_chain: list[Edge] = []  # the backbone edges of the last Update made
        # what it was told of each key's parent segment: key -> (key before, the Update's
        # relative pose x, y, theta in world px, the Update)
        self.segments: dict[int, tuple[int, tuple[float, float, float], UpdateMessage]] = {}

    def knows(self, vertex: int) -> bool:
        return vertex in self.keys

    def update_to(
        self,
        vertex: int,
        parents: dict[int, tuple[Edge, Similarity]],
        *,
        reference_scale: float,
        estimate: Callable[[int], np.ndarray | None] | None = None,
    ) -> UpdateMessage | None:
        """The Update that lets the peer place ``vertex`` (from its nearest key ancestor),
        or None if it already can, or the backbone does not reach it yet. ``estimate``
        gives the sender's pose of an own vertex (x, y, theta), for a composed Update's
        mean (``composed_update``)."""
        if vertex in self.keys:
            return None
        chain: list[tuple[Edge, Similarity]] = []
        current = vertex
        while current not in self.keys:
            link = parents.get(current)
            if link is None:
                return None  # not on the backbone (yet): nothing to tell
            chain.append(link)
            current = link[0].from_ref.vertex
        chain.reverse()
        self.keys.add(vertex)
        self.newest_key = max(self.newest_key, vertex)
        self.last_chain = [edge for edge, _ in chain]
        estimated = None
        if estimate is not None and len(chain) > 1:
            first, last = estimate(current), estimate(vertex)
            if first is not None and last is not None:
                estimated = gtsam.Pose2(*first).between(gtsam.Pose2(*last))
        update = composed_update(chain, reference_scale=reference_scale, estimated=estimated)
        if self.keep_segments:
            self._note_segment(current, vertex, update, reference_scale)
        return update

    def _note_segment(
        self, first: int, last: int, update: UpdateMessage, reference_scale: float
    ) -> None:
        dx, dy, rotation, _, _ = update.similarity()
        told = P.relative_pose_from_similarity(dx, dy, rotation, reference_scale=reference_scale)
        self.segments[last] = (first, (told.x(), told.y(), told.theta()), update)

    def most_off(
        self, ids: list[int], poses: np.ndarray, *, lever_px: float, min_px: float
    ) -> int | None:
        """The key whose segment, as the peer was told it, is furthest off the own
        estimate now (``ids`` ascending with their ``poses``, as the graph gives them): by
        its translation plus its turn times ``lever_px`` (a turn moves what follows), if by
        ``min_px``."""
        if not self.segments or not ids:
            return None
        lasts = np.fromiter(self.segments, dtype=np.int64, count=len(self.segments))
        firsts = np.array([self.segments[int(v)][0] for v in lasts])
        told = np.array([self.segments[int(v)][1] for v in lasts])
        ids_array = np.asarray(ids)
        rows_a, placed_a = rows_of(ids_array, firsts)
        rows_b, placed_b = rows_of(ids_array, lasts)
        placed = placed_a & placed_b
        if not placed.any():
            return None
        lasts, told = lasts[placed], told[placed]
        a, b = poses[rows_a[placed]], poses[rows_b[placed]]
        rel = _between(a, b)
        off = _between(told, rel)
        misfit = np.hypot(off[:, 0], off[:, 1]) + np.abs(off[:, 2]) * lever_px
        best = int(np.argmax(misfit))
        return int(lasts[best]) if misfit[best] >= min_px else None

    def revise(
        self, vertex: int, relative: gtsam.Pose2, *, reference_scale: float
    ) -> UpdateMessage:
        """The Update of key ``vertex``'s segment with ``relative`` (the own estimate now)
        for its mean, its covariance and log-scale as told; noted as told."""
        first, _, update = self.segments[vertex]
        _, _, _, log_scale, covariance = update.similarity()
        scale = reference_scale
        dx, dy, rotation = P.similarity_from_relative_pose(relative, reference_scale=scale)
        similarity = (dx, dy, rotation, log_scale, covariance)
        revised = update_between(update.from_ref, update.to_ref, similarity)
        self._note_segment(first, vertex, revised, reference_scale)
        return revised


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row by row, the Pose2 ``a^-1 * b`` of (n, 3) poses (x, y, theta)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    turn = wrap_angle(b[:, 2] - a[:, 2])
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, turn])


def backbone_parent(edge: Edge, robot: int) -> int | None:
    """The vertex whose parent edge ``edge`` is, if it is an own backbone edge."""
    ref: VertexRef = edge.to_ref
    if edge.kind in BACKBONE_KINDS and ref.robot == robot and edge.from_ref.robot == robot:
        return ref.vertex
    return None
