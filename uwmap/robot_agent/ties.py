"""Where the own robot is already tied to each peer, to leave redundant pairs unregistered.

In a large team almost every own frame finds a peer image it may overlap, and a peer image
that a robot passes over registers against each of its frames in turn: in the 16-robot soak
the team made 8,385 inter-robot edges in 500 steps, most of them a frame or two along from
an edge between the same two places. The odometry between neighbouring frames is as tight
as one such edge, so the next edge there adds little, while it costs a registration, a
message to every peer and an iSAM2 update across both robots' chains in every agent.

``TieIndex`` holds, per peer, the own and peer vertices of every inter-robot edge the graph
accepted (found here or by a peer): what the exchange strategy reads of where the robots are
tied, and, with a ``spacing``, which pairs are ``near_tie``: an edge joins vertices closer
than ``spacing`` to both their ends (so the edges left are ``spacing`` apart at least). Pure.
"""

from __future__ import annotations

from collections.abc import Iterable, Set

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.graph import Edge


class TieIndex:
    """The inter-robot edges between the own robot and each peer, by their own end."""

    def __init__(self, robot: int, spacing: int = 0) -> None:
        if spacing < 0:
            raise ValueError(f"tie spacing {spacing}: a count of vertices, 0 or more")
        self.robot = robot
        self.spacing = spacing  # 0: no pair counts as near a tie
        self._ties: dict[int, dict[int, list[int]]] = {}  # peer -> own vertex -> peer vertices
        self._own_ends: dict[int, list[int]] = {}  # peer -> own end of each edge, as accepted

    def note_accepted(self, edges: Iterable[Edge]) -> None:
        for edge in edges:
            if edge.kind != "inter_robot":
                continue
            own, other = edge.from_ref, edge.to_ref
            if other.robot == self.robot:
                own, other = other, own
            if own.robot == self.robot:
                by_own = self._ties.setdefault(other.robot, {})
                by_own.setdefault(own.vertex, []).append(other.vertex)
                self._own_ends.setdefault(other.robot, []).append(own.vertex)

    def own_ends(self, peer: int) -> list[int]:
        """The own vertex of each edge to ``peer``, in the order the graph accepted them."""
        return self._own_ends.get(peer, [])

    def tied(self, peer: int) -> Set[int]:
        """The own vertices with an edge to ``peer`` (a live view, not a copy)."""
        return self._ties.get(peer, {}).keys()

    def near_tie(self, own_vertex: int, peer_ref: VertexRef) -> bool:
        """Whether an accepted edge joins the own robot and ``peer_ref``'s closer than
        ``spacing`` vertices to ``own_vertex`` and to ``peer_ref`` alike."""
        by_own = self._ties.get(peer_ref.robot)
        if not self.spacing or not by_own:
            return False
        reach = self.spacing - 1
        for vertex in range(own_vertex - reach, own_vertex + reach + 1):
            for other in by_own.get(vertex, ()):
                if abs(other - peer_ref.vertex) <= reach:
                    return True
        return False
