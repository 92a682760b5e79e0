"""Which channels exist and which hops a message takes: mesh, hub or shared.

- ``mesh``: one channel per robot pair; a message takes one hop.
- ``hub``: one channel between the hub robot and each spoke; a spoke-to-spoke message
  goes spoke -> hub, then hub -> spoke, costing airtime on both channels.
- ``shared``: one channel for all robots; everybody's traffic shares one budget, and a
  message addressed to ``BROADCAST`` is one transmission every other robot receives.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Literal

from uwmap.common.wire import BROADCAST

TopologyKind = Literal["mesh", "hub", "shared"]
ChannelKey = tuple[int, ...]  # the sorted robot ids a channel joins


@dataclass(frozen=True)
class Hop:
    """One transmission of a message: from ``sender`` to ``receiver`` on ``channel``."""

    channel: ChannelKey
    sender: int
    receiver: int


def channel_label(key: ChannelKey, kind: TopologyKind) -> str:
    """A short stable name: ``1-2`` for a pair, ``shared`` for the one shared channel."""
    return "shared" if kind == "shared" else "-".join(map(str, key))


@dataclass(frozen=True)
class Topology:
    """The channels among ``robots`` and the route of every (src, dst) pair."""

    kind: TopologyKind
    robots: tuple[int, ...]
    hub: int | None = None

    def __post_init__(self) -> None:
        if len(set(self.robots)) != len(self.robots) or not self.robots:
            raise ValueError(f"robot ids must be unique and non-empty, got {self.robots}")
        if self.kind == "hub" and self.hub not in self.robots:
            raise ValueError(f"hub robot {self.hub} is not one of {self.robots}")
        if self.kind not in ("mesh", "hub", "shared"):
            raise ValueError(f"unknown topology {self.kind!r}")

    @property
    def channels(self) -> tuple[ChannelKey, ...]:
        """Every channel, in a stable order."""
        ordered = tuple(sorted(self.robots))
        if self.kind == "mesh":
            return tuple(combinations(ordered, 2))
        if self.kind == "hub":
            assert self.hub is not None
            return tuple(tuple(sorted((spoke, self.hub))) for spoke in ordered if spoke != self.hub)
        return (ordered,) if len(ordered) > 1 else ()

    def route(self, src: int, dst: int) -> tuple[Hop, ...]:
        """The hops from ``src`` to ``dst``; both must be distinct robots of the topology."""
        if src == dst or src not in self.robots or dst not in self.robots:
            raise ValueError(f"no route from {src} to {dst} among {self.robots}")
        if self.kind == "shared":
            return (Hop(tuple(sorted(self.robots)), src, dst),)
        if self.kind == "mesh" or self.hub in (src, dst):
            return (Hop(tuple(sorted((src, dst))), src, dst),)
        assert self.hub is not None
        return (
            Hop(tuple(sorted((src, self.hub))), src, self.hub),
            Hop(tuple(sorted((self.hub, dst))), self.hub, dst),
        )

    @property
    def broadcasts(self) -> bool:
        """Whether one transmission reaches every robot (the shared channel)."""
        return self.kind == "shared"

    def broadcast_hop(self, src: int) -> Hop:
        """The one hop of a broadcast from ``src``: the shared channel, to ``BROADCAST``."""
        if not self.broadcasts or src not in self.robots:
            raise ValueError(f"no broadcast from {src} on a {self.kind} topology")
        return Hop(tuple(sorted(self.robots)), src, BROADCAST)

    def first_hop(self, src: int, dst: int) -> Hop:
        return self.route(src, dst)[0]

    def peers(self, robot: int) -> tuple[int, ...]:
        return tuple(sorted(r for r in self.robots if r != robot))
