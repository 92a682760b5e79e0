"""The agent's whole state, in one place (so that it can be written to disk later).

Everything an agent knows lives in ``AgentState``: the joint graph (its inputs: priors and
edges; the iSAM2 solution is derived from them), the frames, the strategy's sent sets,
the outbox queues and sequence number, and the counters. Nothing else carries state.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.corrections import AnchorLedger
from uwmap.robot_agent.frontend import Frontend
from uwmap.robot_agent.graph import Edge, PoseGraph
from uwmap.robot_agent.loop_search import FootprintIndex
from uwmap.robot_agent.odometry import PeerChain
from uwmap.robot_agent.outbox import Outbox
from uwmap.robot_agent.strategy import ExchangeStrategy
from uwmap.robot_agent.ties import TieIndex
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
    images_too_long: int = 0  # own images picked that no stream could carry, even at half
    headings_sent: int = 0  # own compass headings queued for the peers
    headings_received: int = 0
    composed_updates: int = 0  # Updates that compose a run of own backbone edges
    updates_deferred: int = 0  # own loop edges that waited for a peer's slow link, per peer
    loops_in_told_poses: int = 0  # own loop edges not sent: the told poses carry them
    pairs_near_ties: int = 0  # inter-robot pairs not registered: an edge ties them already
    anchors_sent: int = 0  # own estimates of vertices a peer holds (``corrections``)
    revisions_sent: int = 0  # newer means of own segments a peer holds
    corrections_unsent: int = 0  # those the wire cannot carry
    anchors_received: int = 0
    revisions_received: int = 0
    bad_messages: Counter = field(default_factory=Counter)  # by reason
    found_edges: Counter = field(default_factory=Counter)  # own edges accepted, by kind
    # what the graph held when the team's last frame was taken (before any drain)
    at_last_frame: dict[str, int] | None = None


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
    ties: TieIndex  # the inter-robot edges to each peer; with a spacing, which pairs to leave
    index: FootprintIndex = field(default_factory=FootprintIndex)
    step: int = -1
    started: bool = False  # Start messages queued
    # edges this agent registered, as registered (for their Updates), by edge key
    found: dict[tuple[VertexRef, VertexRef], Similarity] = field(default_factory=dict)
    pending_images: dict[VertexRef, int] = field(default_factory=dict)  # -> step received
    useful_images: set[VertexRef] = field(default_factory=set)
    # the own backbone (each vertex's parent edge, as registered) and what each peer can
    # place of it (composed odometry)
    backbone: dict[int, tuple[Edge, Similarity]] = field(default_factory=dict)
    last_backbone_vertex: int = 0
    update_bytes_per_step: float = 0.0  # mean bytes of own Updates made per step
    chains: dict[int, PeerChain] = field(default_factory=dict)
    # own loop edges (and their Updates) waiting for each peer's link to keep up
    deferred: dict[int, deque[tuple[Edge, bytes]]] = field(default_factory=dict)
    # per peer: where it was last told the own vertices it holds are (``corrections``)
    anchor_ledgers: dict[int, AnchorLedger] = field(default_factory=dict)
    # keys of the peers' edges this agent has received (whether its graph took them or not)
    received_edges: set[tuple[VertexRef, VertexRef]] = field(default_factory=set)
    sent_images: set[VertexRef] = field(default_factory=set)
    counters: AgentCounters = field(default_factory=AgentCounters)
    times: StepTimes = field(default_factory=StepTimes)
