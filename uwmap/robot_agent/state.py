"""The agent's whole state, in one place (so that it can be written to disk later).

Everything an agent knows lives in ``AgentState``: the joint graph (its inputs: priors and
edges; the iSAM2 solution is derived from them), the frames, the strategy's sent sets,
the outbox queues and sequence number, and the counters. Nothing else carries state.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.frontend import Frontend
from uwmap.robot_agent.graph import PoseGraph
from uwmap.robot_agent.loop_search import FootprintIndex
from uwmap.robot_agent.outbox import Outbox
from uwmap.robot_agent.strategy import ExchangeStrategy
from uwmap.robot_agent.updates import Similarity


@dataclass
class AgentCounters:
    """What the agent counts besides the graph, the frontend and the outbox."""

    frames: int = 0
    steps: int = 0
    starts_received: int = 0
    updates_received: int = 0
    images_received: int = 0
    images_useful: int = 0  # received images that produced an accepted inter-robot edge
    images_expired: int = 0  # received images whose vertex never got placed
    bad_messages: Counter = field(default_factory=Counter)  # by reason
    found_edges: Counter = field(default_factory=Counter)  # own edges accepted, by kind


@dataclass
class StepTimes:
    """Wall time of the parts of each step, in ms (for the benchmark and the stats)."""

    step_ms: list[float] = field(default_factory=list)
    isam2_ms: list[float] = field(default_factory=list)
    loop_search_ms: list[float] = field(default_factory=list)
    registrations: list[int] = field(default_factory=list)


@dataclass
class AgentState:
    """Everything one agent knows."""

    robot: int
    peers: list[int]
    graph: PoseGraph
    frontend: Frontend
    strategy: ExchangeStrategy
    outbox: Outbox
    index: FootprintIndex = field(default_factory=FootprintIndex)
    step: int = -1
    started: bool = False  # Start messages queued
    # edges this agent registered, as registered (for their Updates), by edge key
    found: dict[tuple[VertexRef, VertexRef], Similarity] = field(default_factory=dict)
    pending_images: dict[VertexRef, int] = field(default_factory=dict)  # -> step received
    useful_images: set[VertexRef] = field(default_factory=set)
    sent_images: set[VertexRef] = field(default_factory=set)
    counters: AgentCounters = field(default_factory=AgentCounters)
    times: StepTimes = field(default_factory=StepTimes)
