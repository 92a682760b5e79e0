"""The name of a vertex of the joint graph, shared by the agent, the viewer and the outputs."""

from __future__ import annotations

from dataclasses import dataclass

_INDEX_BITS = 32


@dataclass(frozen=True, order=True, slots=True)  # slots: an agent holds tens of thousands
class VertexRef:
    """A vertex of the joint graph: the robot that made it and its index on that robot."""

    robot: int
    vertex: int

    @property
    def key(self) -> int:
        """The vertex as one integer (gtsam's key, numpy lookups): robot in the high 32
        bits, index in the low 32."""
        return (self.robot << _INDEX_BITS) | self.vertex

    @classmethod
    def from_key(cls, key: int) -> VertexRef:
        """Inverse of ``key``."""
        return cls(int(key) >> _INDEX_BITS, int(key) & ((1 << _INDEX_BITS) - 1))
