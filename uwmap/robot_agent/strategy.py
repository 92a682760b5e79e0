"""Exchange strategies: which own images a robot sends to each peer, step by step.

All share the small ``ExchangeStrategy`` protocol, so a better one plugs in by name:

- ``none``: nothing at all, not even graph Updates (single-robot maps).
- ``full``: every own image to every peer (the link is expected to be unlimited).
- ``multi``: the seed paper's Algorithm 1, exactly: per peer j and per step, among the own
  vertices not yet sent to j (the set S_j), the one whose estimated position is nearest to
  any of j's vertex estimates, if that distance is below ``d_max_px``; it joins S_j.
- ``gain``: the image, and its resolution, worth most expected information per byte
  (``gain``).

A strategy is asked once per peer per step, and only when the outbox has room for an image
to that peer, so that a chosen image is handed to the modem in the same step.
"""

from __future__ import annotations

from collections.abc import Sequence, Set
from typing import NamedTuple, Protocol

import numpy as np
from scipy.spatial import cKDTree

from uwmap.robot_agent.outbox import GRAPH_SHARE


class GraphView(Protocol):
    """What a strategy may look at: the current estimates of the joint graph."""

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]: ...


class ExchangeView(GraphView, Protocol):
    """What the agent shows a strategy that weighs images (``gain``) besides estimates."""

    footprint_px: float
    step: int

    def has_frame(self, vertex: int) -> bool:
        """Whether the own frame of ``vertex`` is held (it can be sent)."""
        ...

    def covariance(self, robot: int, vertex: int) -> np.ndarray | None:
        """The vertex's current marginal covariance (x_px, y_px, theta) in the world
        frame, or None if it is not placed."""
        ...

    def typical_sigma_px(self, robot: int) -> float:
        """Position standard deviation of the robot's newest vertex (its largest)."""
        ...

    def ties(self, robot: int, peer: int) -> list[tuple[float, float]]:
        """Where inter-robot edges between the two robots hold: the own end's position."""
        ...

    def tied(self, peer: int) -> Set[int]:
        """Own vertices with an inter-robot edge to ``peer``."""
        ...

    def capacity_bytes_per_step(self, peer: int) -> float:
        """What the link to ``peer`` carries per step, as the shaper last said."""
        ...

    def graph_backlog_bytes(self, peer: int) -> int:
        """Graph messages to ``peer`` waiting for airtime."""
        ...

    def texture(self, vertex: int) -> float:
        """The own frame's texture energy (``gain.texture_energy``)."""
        ...

    def typical_texture(self) -> float:
        """The median texture energy of the own frames so far."""
        ...

    def image_bytes(self, vertex: int, reduction: int) -> int | None:
        """Bytes of the own image as a message at ``reduction`` (1 whole, 2 half sides)."""
        ...


class ImagePick(NamedTuple):
    """An own image to send: its vertex, and its reduction (None: the mission's)."""

    vertex: int
    reduction: int | None = None


class ExchangeStrategy(Protocol):
    """Decides, per peer and step, which own vertices' images to send."""

    name: str
    sends_updates: bool
    # of a peer's bytes, graph messages' share when they and images both wait
    graph_share: float

    def choose(self, robot: int, peer: int, view: ExchangeView, max_images: int) -> list[ImagePick]:
        """Own images to send to ``peer`` now (at most ``max_images``); the strategy
        records them as sent."""
        ...

    def note_sent(self, peer: int, vertex: int, xy: tuple[float, float]) -> None:
        """An own image chosen for another peer went on a broadcast, at ``xy``: ``peer``
        gets it too, so it is not to be sent to ``peer`` again."""
        ...


class NoExchange:
    """Sends nothing: no images and no Updates."""

    name = "none"
    sends_updates = False
    graph_share = GRAPH_SHARE

    def choose(self, robot: int, peer: int, view: GraphView, max_images: int) -> list[ImagePick]:
        return []

    def note_sent(self, peer: int, vertex: int, xy: tuple[float, float]) -> None:
        pass


class FullExchange:
    """Every own image to every peer, oldest first."""

    name = "full"
    sends_updates = True
    graph_share = GRAPH_SHARE

    def __init__(self) -> None:
        self.sent: dict[int, set[int]] = {}

    def choose(self, robot: int, peer: int, view: GraphView, max_images: int) -> list[ImagePick]:
        sent = self.sent.setdefault(peer, set())
        own_ids, _ = view.positions(robot)
        chosen = [v for v in own_ids if v not in sent][: max(max_images, 0)]
        sent.update(chosen)
        return [ImagePick(v) for v in chosen]

    def note_sent(self, peer: int, vertex: int, xy: tuple[float, float]) -> None:
        self.sent.setdefault(peer, set()).add(vertex)


class NearestToPeer:
    """Algorithm 1 of the seed paper (see the module docstring)."""

    name = "multi"
    sends_updates = True
    graph_share = GRAPH_SHARE

    def __init__(self, d_max_px: float) -> None:
        self.d_max_px = d_max_px
        self.sent: dict[int, set[int]] = {}  # S_j per peer j

    def choose(self, robot: int, peer: int, view: GraphView, max_images: int) -> list[ImagePick]:
        if max_images <= 0:
            return []
        sent = self.sent.setdefault(peer, set())
        best = select_nearest(view.positions(robot), view.positions(peer), sent, self.d_max_px)
        if best is None:
            return []
        sent.add(best)
        return [ImagePick(best)]

    def note_sent(self, peer: int, vertex: int, xy: tuple[float, float]) -> None:
        self.sent.setdefault(peer, set()).add(vertex)


def select_nearest(
    own: tuple[Sequence[int], np.ndarray],
    peer: tuple[Sequence[int], np.ndarray],
    sent: set[int],
    d_max_px: float,
) -> int | None:
    """v* of Algorithm 1: the own vertex not in ``sent`` whose position is nearest to any of
    the peer's, if nearer than ``d_max_px``; ties go to the first in own order (strict <)."""
    own_ids, own_xy = own
    _, peer_xy = peer
    if len(peer_xy) == 0:
        return None
    rows = [i for i, v in enumerate(own_ids) if v not in sent]
    if not rows:
        return None
    # d(v_i) = min over v_j of dist(pose(v_i), pose(v_j)), for every unsent v_i at once
    d, _ = cKDTree(np.asarray(peer_xy)).query(np.asarray(own_xy)[rows], k=1)
    best = int(np.argmin(d))  # first minimum, as the strict "<" of the loop keeps it
    if not d[best] < d_max_px:
        return None
    return int(own_ids[rows[best]])
