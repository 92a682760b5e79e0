"""One robot's step: frame -> edges -> loop search -> received messages -> optimize -> send.

Pure: the process feeds it a step's frame, the envelopes delivered and the shaper's backlog,
and gets back the envelopes to hand the modem. Order within a step (repeatable in lockstep):

1. received messages, sorted by (sender, sequence number): Start places a peer's first
   vertex, Update adds an edge (a Revision replaces one), Heading and Anchor a prior on a peer's
   vertex, Image is kept until its vertex is placed;
2. the own frame: incremental edge (or skip / bridge, see ``frontend``), then one iSAM2
   update so that the new vertex (and the peers' new vertices) has an estimate;
3. loop search for the new vertex and registration of the candidates;
4. received images whose vertex is placed, registered against nearby own frames;
5. one iSAM2 update (gating the loop and inter-robot edges, received and own), Updates for
   the own edges that were accepted, broadcast to every peer (and an anchor or a revision
   to a peer whose link does not keep up, ``corrections``); then the outbox: graph first,
   images after.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Iterable
from itertools import islice

import cv2
import gtsam
import numpy as np

from uwmap.common.errors import WireError
from uwmap.common.frames import wrap_angle
from uwmap.common.vertex import VertexRef
from uwmap.common.wire import BROADCAST, BacklogReport, Envelope
from uwmap.robot_agent import corrections as C
from uwmap.robot_agent import reliable as R
from uwmap.robot_agent import updates as U
from uwmap.robot_agent.codec import ANCHOR_BYTES, REVISION_BYTES, MessageCodec, encode_jpeg
from uwmap.robot_agent.conditioning import FrameConditioner
from uwmap.robot_agent.corrections import AnchorLedger
from uwmap.robot_agent.exchange_view import AgentExchangeView
from uwmap.robot_agent.frontend import Frontend, PrepareFn, Proposal, RegisterFn
from uwmap.robot_agent.graph import Edge, PoseGraph
from uwmap.robot_agent.loop_search import search_radius_px
from uwmap.robot_agent.messages import (
    AnchorMessage,
    HeadingMessage,
    ImageMessage,
    RevisionMessage,
    StartMessage,
    UpdateMessage,
)
from uwmap.robot_agent.odometry import PeerChain, backbone_parent
from uwmap.robot_agent.outbox import GRAPH_SHARE, ChannelState, Outbox
from uwmap.robot_agent.pose import camera_angle_from_heading
from uwmap.robot_agent.state import AgentState
from uwmap.robot_agent.strategy import ExchangeStrategy
from uwmap.robot_agent.ties import TieIndex

LOOP_MIN_GAP = 5  # frames this close along the own path are neighbours, not loops
LOOP_CANDIDATES = 2  # registrations per new frame against older own frames
IMAGE_CANDIDATES = 3  # registrations of a received image against own frames
PEER_IMAGE_CANDIDATES = 2  # registrations of a new own frame against held peer images
UPDATE_RATE_MEMORY = 0.05  # weight of the newest step in the mean Update bytes per step
# Each peer gets at most one compass heading in this many own vertices (10 bytes), on the
# vertices it can place (elsewhere it would wait for a vertex the peer is never told): the
# drift it bounds builds up over tens of steps, and the link's bytes go to images and edges.
COMPASS_EVERY = 5
# own compass readings pooled into one Heading at most (the rotation that carries each to
# the told vertex drifts with the distance, and the peer holds that odometry too)
COMPASS_POOL = 2 * COMPASS_EVERY
IMAGE_MAX_WAIT_STEPS = 60  # a received image whose vertex is not placed by then is dropped


class RobotAgent:
    """The robot agent's logic over an ``AgentState``."""

    def __init__(
        self,
        robot: int,
        *,
        robot_ids: Iterable[int],
        start_pose: tuple[float, float, float],
        scales: dict[int, float],
        frame_shape: tuple[int, int],
        strategy: ExchangeStrategy,
        default_capacity_bytes_per_step: float,
        frame_bytes: int = 256,
        jpeg_quality: int = 30,
        compact_updates: bool = False,
        lean_images: bool = False,
        half_images: bool = False,
        half_image_quality: int = 50,
        last_frame_step: int | None = None,
        condition_frames: bool = False,
        covariance_scale: float = 1.0,
        peer_covariance_scale: float = 1.0,
        min_ncc: float | None = None,
        compass_sigma_rad: float | None = None,
        team_key: bytes | None = None,
        broadcast: bool = False,
        corrections: bool = False,
        chain_every: int = 1,
        tie_spacing: int = 0,
        peer_rotation_search: bool = True,
        solve_every: int = 1,
        prepare: PrepareFn | None = None,
        register: RegisterFn | None = None,
    ) -> None:
        peers = sorted(set(robot_ids) - {robot})
        self.codec = MessageCodec(
            robot_ids=[robot, *peers],
            frame_shape=frame_shape,
            compact_updates=compact_updates,
            lean_images=lean_images,
            max_vertex=last_frame_step,
        )
        self.frame_shape = tuple(frame_shape)
        self.jpeg_quality = jpeg_quality
        self.half_images = half_images  # images at half their sides (slow links)
        self.half_image_quality = half_image_quality
        # what this step sent and received of images (for the live view: whole JPEGs)
        self.step_images_sent: list[tuple[VertexRef, int]] = []
        self.step_images_received: dict[VertexRef, bytes] = {}
        self.last_frame_step = last_frame_step
        self.start_pose = start_pose
        self.footprint_px = float(frame_shape[1]) * scales.get(robot, 1.0)
        # own frames flattened and masked before anything else sees them (``conditioning``)
        self.conditioner = FrameConditioner(self.frame_shape) if condition_frames else None
        self.compass_sigma_rad = compass_sigma_rad  # None: no compass, or none to trust
        self.compass_thetas: dict[int, float] = {}  # own vertex -> its compass heading
        self.corrections = corrections  # anchors and revisions to slow links' peers
        # peers are told the own trajectory at every this-many-th vertex (and where an edge
        # or an image needs it), the own loops carried in the told poses, not sent: what a
        # peer holds of each robot then grows as its keys, not as its frames (large teams)
        self.chain_every = max(1, int(chain_every))
        # the graph is solved every this many steps (and every step of the drain): between
        # solves new vertices are placed and the loop and inter-robot edges wait to be gated
        self.solve_every = max(1, int(solve_every))
        self.state = AgentState(
            robot=robot,
            peers=peers,
            graph=PoseGraph(),
            frontend=Frontend(
                robot,
                scales=dict(scales),
                prepare=prepare,
                register=register,
                covariance_scale=covariance_scale,
                peer_covariance_scale=peer_covariance_scale,
                min_ncc=min_ncc,
                peer_rotation_search=peer_rotation_search,
            ),
            strategy=strategy,
            outbox=Outbox(
                robot,
                peers,
                default_capacity_bytes_per_step=default_capacity_bytes_per_step,
                frame_bytes=frame_bytes,
                team_key=team_key,
                broadcast=broadcast,
                graph_share=strategy.graph_share,
            ),
            ties=TieIndex(robot, tie_spacing),
        )
        self.state.graph.set_prior(VertexRef(robot, 0), start_pose)
        # what the strategy sees: estimates, marginals, ties, texture, bytes per image
        self.exchange_view = AgentExchangeView(
            robot,
            self.state.graph,
            self.state.frontend.frames,
            self.footprint_px,
            encode=lambda ref, reduction: self.codec.encode(self._image_message(ref, reduction)),
            capacity=self.state.outbox.capacity_bytes_per_step,
            graph_backlog=self.state.outbox.pending_graph_bytes,
            ties=self.state.ties,
        )
        self.state.chains = {peer: PeerChain(robot, keep_segments=corrections) for peer in peers}
        self.state.deferred = {peer: deque() for peer in peers}
        self.state.anchor_ledgers = {peer: AnchorLedger(self.footprint_px) for peer in peers}

    # --- one step -----------------------------------------------------------------

    def step(
        self,
        step: int,
        *,
        frame: tuple[int, float, np.ndarray] | None,
        received: Iterable[bytes],
        backlog: BacklogReport | None,
    ) -> list[Envelope]:
        """Handle one step; ``frame`` is (own vertex, mission time, image) if there is one,
        optionally with a fourth item, the footprint scale the DVL measured, and a fifth,
        the compass heading (NaN: none)."""
        s = self.state
        t0 = time.perf_counter()
        regs0 = s.frontend.counters.registrations
        isam_ms = 0.0
        s.step = step
        s.counters.steps += 1
        self.step_images_sent, self.step_images_received = [], {}
        self.exchange_view.new_step(step)
        if not s.started:
            self._queue_start()
        if backlog is not None:
            s.outbox.set_channels(
                {
                    c.peer: ChannelState(c.queued_bytes, c.capacity_bytes_per_step)
                    for c in backlog.channels
                }
            )
        self._receive(received)

        new_vertex: VertexRef | None = None
        if frame is not None:
            vertex, _, image, *sensors = frame  # (vertex, time, image[, scale[, compass]])
            altitude = sensors[0] if sensors else None
            compass = sensors[1] if len(sensors) > 1 else None
            new_vertex = self._own_frame(vertex, image, altitude, compass)
        t = time.perf_counter()
        # the peers' loop and inter-robot edges are gated with the own ones below: one
        # update that reaches deep into the graph a step, not two
        accepted = s.graph.optimize(gate=False)
        isam_ms += (time.perf_counter() - t) * 1e3
        s.ties.note_accepted(accepted)

        t = time.perf_counter()
        own_ids, own_xy = s.graph.positions(s.robot)
        s.index.update(own_ids, own_xy)
        loop_ms = (time.perf_counter() - t) * 1e3
        if new_vertex is not None and s.graph.has_vertex(new_vertex):
            loop_ms += self._loop_closures(new_vertex)
            self._register_against_peer_images(new_vertex)
        self._register_received_images(step)

        t = time.perf_counter()
        gated = s.graph.optimize(gate=self._solve_due(step))
        isam_ms += (time.perf_counter() - t) * 1e3
        s.ties.note_accepted(gated)
        accepted += gated
        self._broadcast(accepted)
        if self.last_frame_step is not None and step > self.last_frame_step:
            s.outbox.graph_share = 1.0  # the drain: the graph first, images with what is left
        out = s.outbox.step(step, self._pick_images)
        if step == self.last_frame_step:
            s.counters.at_last_frame = self.graph_holdings()

        s.times.step_ms.append((time.perf_counter() - t0) * 1e3)
        s.times.isam2_ms.append(isam_ms)
        s.times.loop_search_ms.append(loop_ms)
        s.times.registrations.append(s.frontend.counters.registrations - regs0)
        return out

    def _solve_due(self, step: int) -> bool:
        """Whether this step solves the graph: every ``solve_every``-th, and each one from
        the last frame on (the drain's, whose edges are the last to reach the map)."""
        return self._frames_over(step) or step % self.solve_every == 0

    def _frames_over(self, step: int) -> bool:
        """Whether ``step`` is the last frame's or after it (the drain)."""
        return self.last_frame_step is not None and step >= self.last_frame_step

    def graph_holdings(self) -> dict[str, int]:
        """What the graph holds now: the edges this agent made and broadcast, the distinct
        peers' edges it received, its vertices (for the team's graph completeness)."""
        s = self.state
        return {
            "edges_created": sum(s.counters.found_edges.values()),
            "edges_confirmed_by": {str(peer): s.outbox.confirmed_facts(peer) for peer in s.peers},
            "peer_edges_received": len(s.received_edges),
            "vertices_held": len(s.graph.vertices()),
        }

    # --- sending ------------------------------------------------------------------

    def _queue_start(self) -> None:
        s = self.state
        s.started = True
        if s.strategy.sends_updates:
            scale = s.frontend.scale_of(s.robot)
            s.outbox.queue_graph(self.codec.encode(U.start_of(s.robot, self.start_pose, scale)))

    def _broadcast(self, accepted: list[Edge]) -> None:
        """Updates for the edges this agent found and its graph accepted, to every peer.
        The own backbone goes as composed odometry (``odometry``): every new vertex at once
        while a peer's link keeps up, fewer and longer compositions when it does not. An
        edge goes to a peer once it can place the edge's own vertices."""
        s = self.state
        made = 0
        for edge in accepted:
            similarity = s.found.get(edge.key)
            if similarity is None:
                continue  # a peer's edge: its sender broadcasts it
            s.counters.found_edges[edge.kind] += 1
            if edge.kind == "inter_robot":
                image_ref = edge.to_ref
                if image_ref not in s.useful_images:
                    s.useful_images.add(image_ref)
                    s.counters.images_useful += 1
            if not s.strategy.sends_updates:
                continue
            message = self.codec.encode(U.update_of(edge, similarity))
            made += len(message) + R.SEGMENT_HEADER_BYTES
            vertex = backbone_parent(edge, s.robot)
            if vertex is not None:
                s.backbone[vertex] = (edge, similarity)
                s.last_backbone_vertex = max(s.last_backbone_vertex, vertex)
                continue
            self._send_edge(edge, message)
        s.update_bytes_per_step += UPDATE_RATE_MEMORY * (made - s.update_bytes_per_step)
        if s.strategy.sends_updates:
            for peer in s.peers:
                if self._link_keeps_up(peer) and self._chain_due(peer):
                    self._tell_chain(peer, s.last_backbone_vertex)
                self._send_deferred(peer)
                self._send_correction(peer)

    def _send_edge(self, edge: Edge, message: bytes) -> None:
        """A loop or inter-robot edge to every peer, with what the peer needs to place its
        own vertices; a loop waits (``deferred``) while a peer's link does not keep up,
        an inter-robot edge (what the link bought) never does. With ``chain_every`` above
        1 a loop is not sent at all: the poses the peers are told carry it."""
        s = self.state
        if edge.kind == "loop" and self.chain_every > 1:
            s.counters.loops_in_told_poses += 1  # the told poses carry what it corrected
            return
        for peer in s.peers:
            if edge.kind == "inter_robot" or self._link_keeps_up(peer):
                self._queue_edge(peer, edge, message)
            else:
                s.deferred[peer].append((edge, message))
                s.counters.updates_deferred += 1

    def _queue_edge(self, peer: int, edge: Edge, message: bytes) -> None:
        s = self.state
        for ref in (edge.from_ref, edge.to_ref):
            if ref.robot == s.robot:
                self._tell_chain(peer, ref.vertex)
        s.outbox.queue_graph(message, [peer], facts=(edge.key,))

    def _send_deferred(self, peer: int) -> None:
        """The loops that waited for ``peer``, oldest first, in the drain and while its
        link keeps up (during the mission a slow link's airtime goes to the trajectory,
        the inter-robot edges and the images)."""
        waiting = self.state.deferred[peer]
        in_drain = self.last_frame_step is not None and self.state.step > self.last_frame_step
        while waiting and in_drain and self._link_keeps_up(peer):
            edge, message = waiting.popleft()
            self._queue_edge(peer, edge, message)

    def _send_correction(self, peer: int) -> None:
        """While ``peer``'s link does not keep up, within the link's share for it
        (``corrections``): an anchor of the vertex it holds whose estimate moved far since
        it was told, else a revision of the segment it was told that is furthest off."""
        s = self.state
        if not self.corrections or self._link_keeps_up(peer):
            return
        ledger = s.anchor_ledgers[peer]
        cost = max(ANCHOR_BYTES, REVISION_BYTES) + R.SEGMENT_HEADER_BYTES
        if not ledger.earn(s.outbox.capacity_bytes_per_step(peer), cost):
            return
        ids, poses = s.graph.poses(s.robot)
        message = self._anchor(peer, ids, poses) or self._revision(peer, ids, poses)
        if message is not None:
            s.outbox.queue_graph(message, [peer], facts=())
            ledger.spend(len(message) + R.SEGMENT_HEADER_BYTES)

    def _anchor(self, peer: int, ids: list[int], poses: np.ndarray) -> bytes | None:
        s, ledger = self.state, self.state.anchor_ledgers[peer]
        vertex = ledger.most_moved(ids, poses[:, :2])
        if vertex is None:
            return None
        ref = VertexRef(s.robot, vertex)
        pose, covariance = s.graph.estimate(ref), s.graph.covariance(ref)
        if pose is None or covariance is None:
            return None
        anchor = AnchorMessage(ref, s.step, tuple(float(v) for v in pose), covariance)
        try:
            message = self.codec.encode(anchor)
        except ValueError:  # a marginal the wire cannot carry (singular, or huge)
            s.counters.corrections_unsent += 1
            return None
        ledger.note_anchor(vertex, ids, poses[:, :2])
        s.counters.anchors_sent += 1
        return message

    def _revision(self, peer: int, ids: list[int], poses: np.ndarray) -> bytes | None:
        s, chain = self.state, self.state.chains[peer]
        vertex = chain.most_off(
            ids,
            poses,
            lever_px=C.REVISION_LEVER_FOOTPRINTS * self.footprint_px,
            min_px=C.REVISION_MIN_FOOTPRINTS * self.footprint_px,
        )
        if vertex is None:
            return None
        first = chain.segments[vertex][0]
        a = s.graph.estimate(VertexRef(s.robot, first))
        b = s.graph.estimate(VertexRef(s.robot, vertex))
        relative = gtsam.Pose2(*a).between(gtsam.Pose2(*b))
        update = chain.revise(vertex, relative, reference_scale=s.frontend.scale_of(s.robot))
        try:
            message = self.codec.encode(RevisionMessage(update, s.step))
        except ValueError:  # made at a step beyond the wire's range
            message = b""
        if not 0 < len(message) <= REVISION_BYTES:
            # Only compact revisions go: a segment too long for the compact form is passed
            # over until it moves again (sent whole, at twice the bytes, they made realistic
            # at 300 bit/s worse on five seeds of six: 9.88 px against 8.21)
            s.counters.corrections_unsent += 1
            return None
        s.counters.revisions_sent += 1
        return message

    def _tell_chain(self, peer: int, vertex: int) -> None:
        """Queue what ``peer`` needs to place own ``vertex`` (nothing if it can already)."""
        s = self.state
        scale = s.frontend.scale_of(s.robot)
        # Own loops that wait for this peer are in the estimate: a composition's mean from it
        # tells the peer what they corrected. While none wait, the peer gets them as edges,
        # and an estimate's mean would count them twice (under the chain's covariance).
        estimate = None
        if s.deferred[peer] or self.chain_every > 1:
            estimate = lambda v: s.graph.estimate(VertexRef(s.robot, v))  # noqa: E731
        update = s.chains[peer].update_to(
            vertex, s.backbone, reference_scale=scale, estimate=estimate
        )
        if update is None:
            return
        chain = s.chains[peer].last_chain
        if len(chain) > 1:
            s.counters.composed_updates += 1
        facts = tuple(edge.key for edge in chain)
        s.outbox.queue_graph(self.codec.encode(update), [peer], facts=facts)
        if self.corrections:
            told = s.graph.estimate(VertexRef(s.robot, vertex))
            s.anchor_ledgers[peer].note_told(vertex, told)
        self._tell_heading(peer, vertex)

    def _chain_due(self, peer: int) -> bool:
        """Whether ``peer`` is to be told the own newest vertex now: ``chain_every`` past
        its newest key (1: every new vertex), and from the last frame on."""
        s = self.state
        if s.last_backbone_vertex - s.chains[peer].newest_key >= self.chain_every:
            return True
        return self._frames_over(s.step)

    def _link_keeps_up(self, peer: int) -> bool:
        """Whether ``peer``'s link carries the own edges one by one: it does if its graph
        share (of a half-duplex channel's two ends) exceeds the bytes of Updates this agent
        makes per step (a burst then just waits its turn); else while no more than one step
        of capacity waits in its graph queue."""
        outbox = self.state.outbox
        capacity = outbox.capacity_bytes_per_step(peer)
        # the outbox's 2 : 1 whatever the strategy's share (with gain's half on a slow
        # link here too, it composed more and made 6.93 px at 300 bit/s against 5.72)
        if self.state.update_bytes_per_step <= GRAPH_SHARE * capacity / 2.0:
            return True
        return outbox.pending_graph_bytes(peer) <= capacity

    def _pick_images(self, peer: int, max_images: int) -> list[bytes]:
        s = self.state
        if self.last_frame_step is not None and s.step > self.last_frame_step:
            return []  # the drain: finish what was started, start nothing new
        payloads = []
        mission_reduction = 2 if self.half_images else 1
        for pick in s.strategy.choose(s.robot, peer, self.exchange_view, max_images):
            ref = VertexRef(s.robot, pick.vertex)
            if ref not in s.frontend.frames:
                continue
            # every peer must be able to place it: the edges found on it go to them all
            for other in s.peers:
                self._tell_chain(other, pick.vertex)
            payload = self._image_that_fits(pick.vertex, pick.reduction or mission_reduction)
            if payload is None:
                continue
            payloads.append(payload)
            self.step_images_sent.append((ref, peer))
            s.sent_images.add(ref)
            xy = s.graph.estimate(ref) if s.outbox.broadcast else None
            if xy is not None:  # every peer hears a broadcast: none is to be sent it again
                for other in s.peers:
                    if other != peer:
                        s.strategy.note_sent(other, pick.vertex, (float(xy[0]), float(xy[1])))
        return payloads

    def _image_that_fits(self, vertex: int, reduction: int) -> bytes | None:
        """The Image of own ``vertex`` at ``reduction``, or at half its sides where that is
        too long for a message on the link (large frames, short modem frames); None, and
        counted, if even that is."""
        s = self.state
        for r in (reduction, 2) if reduction == 1 else (reduction,):
            payload = self.exchange_view.message(vertex, r)
            if len(payload) <= s.outbox.max_message_bytes:
                return payload
        s.counters.images_too_long += 1
        return None

    def _image_message(self, ref: VertexRef, reduction: int) -> ImageMessage:
        """The Image of an own frame: whole, or at half its sides (``reduction`` 2)."""
        image = self.state.frontend.frames[ref]
        if reduction == 1:
            return ImageMessage(ref, encode_jpeg(image, self.jpeg_quality), self.jpeg_quality)
        rows, cols = self.codec.image_shape(2)
        small = cv2.resize(image, (cols, rows), interpolation=cv2.INTER_AREA)
        quality = self.half_image_quality
        return ImageMessage(ref, encode_jpeg(small, quality), quality, reduction=2)

    # --- receiving ----------------------------------------------------------------

    def _receive(self, received: Iterable[bytes]) -> None:
        s = self.state
        envelopes = []
        for data in received:
            try:
                envelope = Envelope.decode(data)
            except WireError as exc:
                s.counters.bad_messages[exc.reason] += 1
                continue
            if envelope.dst not in (s.robot, BROADCAST):
                s.counters.bad_messages["wrong_destination"] += 1
            elif envelope.src not in s.peers:
                s.counters.bad_messages["unknown_sender"] += 1
            else:
                envelopes.append(envelope)
        envelopes.sort(key=lambda e: (e.src, e.seq))
        for envelope in envelopes:
            try:
                broadcast = envelope.dst == BROADCAST
                message = s.outbox.take(envelope.src, envelope.payload, s.step, broadcast=broadcast)
                if message is not None:
                    self._handle(envelope.src, self.codec.decode(message))
            except WireError as exc:
                s.counters.bad_messages[exc.reason] += 1

    def _handle(self, sender: int, message: object) -> None:
        s = self.state
        if isinstance(message, StartMessage):
            if message.robot != sender:
                raise WireError("not_sender", f"start of robot {message.robot} from {sender}")
            ref, pose_xyt, _scale = U.start_pose(message)
            s.counters.starts_received += 1
            s.graph.set_prior(ref, pose_xyt)
        elif isinstance(message, UpdateMessage):
            if not message.is_similarity():
                raise WireError("not_similarity", "update is not a 2-D similarity")
            scale = s.frontend.scale_of(message.from_ref.robot)
            s.counters.updates_received += 1
            s.received_edges.add((message.from_ref, message.to_ref))
            s.graph.add_edge(U.edge_of(message, reference_scale=scale))
        elif isinstance(message, HeadingMessage):
            if message.ref.robot != sender:
                raise WireError("not_sender", f"heading of robot {message.ref.robot} from {sender}")
            s.counters.headings_received += 1
            s.graph.add_heading(message.ref, message.theta_rad, message.sigma_rad)
        elif isinstance(message, RevisionMessage):
            update = message.update
            if not update.from_ref.robot == update.to_ref.robot == sender:
                raise WireError("not_sender", f"revision of {update.edge_key} from {sender}")
            if not update.is_similarity():
                raise WireError("not_similarity", "revision is not a 2-D similarity")
            scale = s.frontend.scale_of(sender)
            s.counters.revisions_received += 1
            s.graph.revise_edge(U.edge_of(update, reference_scale=scale), message.made_step)
        elif isinstance(message, AnchorMessage):
            if message.ref.robot != sender:
                raise WireError("not_sender", f"anchor of robot {message.ref.robot} from {sender}")
            s.counters.anchors_received += 1
            s.graph.set_anchor(message.ref, message.pose_xyt, message.covariance, message.made_step)
        elif isinstance(message, ImageMessage):
            if message.ref.robot != sender:
                raise WireError("not_sender", f"image of robot {message.ref.robot} from {sender}")
            if message.ref in s.frontend.frames:
                return  # a repeat changes nothing
            image = self.codec.frame_of(message)
            if message.reduction == 1:  # a half image's tile shows the frame as held
                self.step_images_received[message.ref] = message.jpeg
            s.counters.images_received += 1
            s.frontend.add_frame(message.ref, image)
            s.pending_images[message.ref] = s.step

    # --- registration -------------------------------------------------------------

    def _own_frame(
        self,
        vertex: int,
        image: np.ndarray,
        altitude_scale: float | None,
        compass_rad: float | None = None,
    ) -> VertexRef:
        s = self.state
        s.counters.frames += 1
        if self.compass_sigma_rad and compass_rad is not None and math.isfinite(compass_rad):
            self._compass(VertexRef(s.robot, vertex), compass_rad)
        if self.conditioner is not None:
            image = self.conditioner.condition(image)
        self.exchange_view.note_frame(vertex, image)
        proposal, failures = s.frontend.own_frame(vertex, image, altitude_scale)
        for reason in failures:
            s.graph.counters.rejected[reason] += 1
        self._propose(proposal)
        return VertexRef(s.robot, vertex)

    def _compass(self, ref: VertexRef, compass_rad: float) -> None:
        """The own compass heading into the graph, kept for the peers (``_tell_heading``:
        their copy of this robot's chain drifts in heading as this one would)."""
        s = self.state
        theta = camera_angle_from_heading(compass_rad)
        sigma = self.compass_sigma_rad
        assert sigma is not None
        s.graph.add_heading(ref, theta, sigma)
        self.compass_thetas[ref.vertex] = theta

    def _tell_heading(self, peer: int, vertex: int) -> None:
        """The compass heading of own ``vertex``, which ``peer`` can now place, unless it
        was told one less than ``COMPASS_EVERY`` vertices before: the readings since the
        last one told, pooled (``_pooled_heading``), so that a Heading in five carries
        what all five readings know."""
        s = self.state
        chain = s.chains[peer]
        if vertex not in self.compass_thetas or self.compass_sigma_rad is None:
            return
        told = chain.heading_vertex
        if told is not None and vertex - told < COMPASS_EVERY:
            return
        chain.heading_vertex = vertex
        first = max(vertex - COMPASS_POOL, -1 if told is None else told) + 1
        theta, sigma = self._pooled_heading(first, vertex)
        message = HeadingMessage(VertexRef(s.robot, vertex), theta, sigma)
        s.outbox.queue_graph(self.codec.encode(message), [peer], facts=())
        s.counters.headings_sent += 1

    def _pooled_heading(self, first: int, last: int) -> tuple[float, float]:
        """The heading of own vertex ``last`` from the compass readings of own vertices
        ``first`` to ``last``, each carried to ``last`` by the odometry's rotation between
        them (the backbone's edges: the estimate has taken the readings in already), and
        its standard deviation: the compass's over the square root of the readings, with
        the carrying rotations' own variance."""
        sigma_c = self.compass_sigma_rad
        assert sigma_c is not None
        s = self.state
        thetas, depths = [self.compass_thetas[last]], [0]  # depth: odometry steps carried
        step_vars: list[float] = []
        carried, current = 0.0, last
        while current in s.backbone:  # back along the parent edges
            edge = s.backbone[current][0]
            current = edge.from_ref.vertex
            if current < first:
                break
            carried += float(edge.measurement[2])
            step_vars.append(float(edge.covariance[2, 2]))
            theta = self.compass_thetas.get(current)
            if theta is not None:
                thetas.append(theta + carried)
                depths.append(len(step_vars))
        n = len(thetas)
        offsets = wrap_angle(np.array(thetas) - thetas[0])
        theta = wrap_angle(thetas[0] + float(offsets.mean()))
        # the mean's share of each odometry step: the readings carried across it, over n
        shares = [sum(d > j for d in depths) / n for j in range(len(step_vars))]
        variance = sigma_c**2 / n + sum(v * w * w for v, w in zip(step_vars, shares, strict=True))
        return theta, math.sqrt(variance)

    def _propose(self, proposal: Proposal) -> None:
        s = self.state
        if proposal.edge is None:
            if proposal.reason not in ("first", ""):
                s.graph.counters.rejected[proposal.reason] += 1
            return
        if s.graph.add_edge(proposal.edge) and proposal.measurement is not None:
            s.found[proposal.edge.key] = proposal.measurement

    def _loop_closures(self, ref: VertexRef) -> float:
        """Register the new frame against older own frames that may overlap it; returns
        the time spent in the spatial search (ms)."""
        s = self.state
        t = time.perf_counter()
        xy = s.graph.estimate(ref)[:2]
        recent = range(ref.vertex - LOOP_MIN_GAP, ref.vertex + 1)
        candidates = s.index.near(
            xy,
            search_radius_px(self.footprint_px),
            exclude=recent,
            max_count=LOOP_CANDIDATES,
        )
        ms = (time.perf_counter() - t) * 1e3
        references = [VertexRef(s.robot, v) for v in candidates]
        for proposal in s.frontend.register_many(references, ref, "loop", self._rotation_guess):
            self._propose(proposal)
        return ms

    def _rotation_guess(self, reference: VertexRef, moving: VertexRef) -> float | None:
        """Moving heading minus reference heading, from the current estimates (if both)."""
        a, b = self.state.graph.estimate(reference), self.state.graph.estimate(moving)
        if a is None or b is None:
            return None
        return wrap_angle(float(b[2] - a[2]))

    def _register_against_peer_images(self, ref: VertexRef) -> None:
        """Register a new own frame against peer images received earlier that it may
        overlap: an image keeps paying off after it arrived, as the robot comes by again."""
        s = self.state
        held = [
            r
            for r in s.frontend.frames
            if r.robot != s.robot and r not in s.pending_images and s.graph.has_vertex(r)
        ]
        if not held:
            return
        xy = s.graph.estimate(ref)[:2]
        positions = np.array([s.graph.estimate(r)[:2] for r in held])
        distance = np.hypot(*(positions - xy).T)
        radius = search_radius_px(self.footprint_px)
        nearest = [held[i] for i in np.argsort(distance) if distance[i] <= radius]
        # lazily: only the images looked at before enough are found count as near a tie
        untied = (r for r in nearest if not self._near_tie(ref.vertex, r))
        for peer_ref in list(islice(untied, PEER_IMAGE_CANDIDATES)):
            self._propose(
                s.frontend.register_pair(
                    ref, peer_ref, "inter_robot", self._rotation_guess(ref, peer_ref)
                )
            )

    def _register_received_images(self, step: int) -> None:
        s = self.state
        for ref in sorted(s.pending_images):
            estimate = s.graph.estimate(ref)
            if estimate is None:
                if step - s.pending_images[ref] > IMAGE_MAX_WAIT_STEPS:
                    del s.pending_images[ref]
                    s.counters.images_expired += 1
                continue
            del s.pending_images[ref]
            candidates = s.index.near(
                estimate[:2],
                search_radius_px(self.footprint_px),
                max_count=IMAGE_CANDIDATES,
                min_separation=2,
            )
            references = [VertexRef(s.robot, v) for v in candidates if not self._near_tie(v, ref)]
            for proposal in s.frontend.register_many(
                references, ref, "inter_robot", self._rotation_guess
            ):
                self._propose(proposal)

    def _near_tie(self, own_vertex: int, peer_ref: VertexRef) -> bool:
        """Whether the pair is left unregistered: an accepted edge already ties the two
        robots closer than ``tie_spacing`` vertices to both its ends (counted)."""
        if not self.state.ties.near_tie(own_vertex, peer_ref):
            return False
        self.state.counters.pairs_near_ties += 1
        return True
