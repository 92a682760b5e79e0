"""What an agent shows its exchange strategy (``strategy.ExchangeView``): the estimates,
the marginal covariances, where the robot is tied to each peer, its frames' texture and
what each image costs in bytes.

A vertex's marginal comes from iSAM2 at most once in ``COVARIANCE_REFRESH_STEPS`` (a
strategy asks for the same vertices for every peer: 0.06 ms a marginal). Kept for 10 steps,
the paper mission at 4800 bit/s ended at 0.356 px against 0.327 with fresh ones each step,
for 7% less wall time: the marginals that matter are the ones a loop or an inter-robot edge
has just changed. An image's message is encoded once per resolution and kept, so that the
one chosen costs nothing more to send.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Set

import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.gain import texture_energy, world_covariance
from uwmap.robot_agent.graph import PoseGraph
from uwmap.robot_agent.ties import TieIndex

TEXTURE_MEMORY = 201  # own frames whose texture sets the typical one (the latest)
COVARIANCE_REFRESH_STEPS = 1


class AgentExchangeView:
    """The ``ExchangeView`` of one agent over its graph and frames."""

    def __init__(
        self,
        robot: int,
        graph: PoseGraph,
        frames: Mapping[VertexRef, np.ndarray],
        footprint_px: float,
        encode: Callable[[VertexRef, int], bytes],
        capacity: Callable[[int], float],
        graph_backlog: Callable[[int], int],
        ties: TieIndex,
    ) -> None:
        self.robot = robot
        self.graph = graph
        self.frames = frames
        self.footprint_px = footprint_px
        self._encode = encode
        self._capacity = capacity
        self._graph_backlog = graph_backlog
        self.step = 0
        self._textures: dict[int, float] = {}
        self._recent_textures: list[float] = []
        self._ties = ties  # the inter-robot edges to each peer (the agent feeds it)
        self._covariances: dict[VertexRef, tuple[int, np.ndarray | None]] = {}  # (step, cov)
        self._messages: dict[tuple[int, int], bytes] = {}

    # --- fed by the agent -----------------------------------------------------------

    def new_step(self, step: int) -> None:
        self.step = step

    def note_frame(self, vertex: int, image: np.ndarray) -> None:
        energy = texture_energy(image)
        self._textures[vertex] = energy
        self._recent_textures.append(energy)
        del self._recent_textures[:-TEXTURE_MEMORY]

    def message(self, vertex: int, reduction: int) -> bytes:
        """The encoded Image message of an own vertex (kept once made)."""
        key = (vertex, reduction)
        message = self._messages.get(key)
        if message is None:
            message = self._encode(VertexRef(self.robot, vertex), reduction)
            self._messages[key] = message
        return message

    # --- what the strategy reads ------------------------------------------------------

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]:
        return self.graph.positions(robot)

    def has_frame(self, vertex: int) -> bool:
        return VertexRef(self.robot, vertex) in self.frames

    def covariance(self, robot: int, vertex: int) -> np.ndarray | None:
        ref = VertexRef(robot, vertex)
        kept = self._covariances.get(ref)
        if kept is not None and self.step - kept[0] < COVARIANCE_REFRESH_STEPS:
            return kept[1]
        cov = self.graph.covariance(ref)
        estimate = self.graph.estimate(ref)
        if cov is not None and estimate is not None:
            cov = world_covariance(cov, float(estimate[2]))
        if cov is not None:  # an unplaced vertex is asked again next time
            self._covariances[ref] = (self.step, cov)
        return cov

    def typical_sigma_px(self, robot: int) -> float:
        ids, _ = self.graph.positions(robot)
        if not ids:
            return 0.0
        cov = self.covariance(robot, ids[-1])
        if cov is None:
            return 0.0
        return float(np.sqrt(max(0.5 * (cov[0, 0] + cov[1, 1]), 0.0)))

    def ties(self, robot: int, peer: int) -> list[tuple[float, float]]:
        out = []
        for vertex in self._ties.own_ends(peer):
            estimate = self.graph.estimate(VertexRef(self.robot, vertex))
            if estimate is not None:
                out.append((float(estimate[0]), float(estimate[1])))
        return out

    def tied(self, peer: int) -> Set[int]:
        return self._ties.tied(peer)

    def capacity_bytes_per_step(self, peer: int) -> float:
        return self._capacity(peer)

    def graph_backlog_bytes(self, peer: int) -> int:
        return self._graph_backlog(peer)

    def texture(self, vertex: int) -> float:
        return self._textures.get(vertex, float("nan"))

    def typical_texture(self) -> float:
        if not self._recent_textures:
            return float("nan")
        return float(np.median(self._recent_textures))

    def image_bytes(self, vertex: int, reduction: int) -> int | None:
        if not self.has_frame(vertex):
            return None
        return len(self.message(vertex, reduction))
