"""Strategy ``gain``: per link and step, the own image worth most map per byte.

Algorithm 1 sends the image nearest to a peer's vertex if within ``d_max``; it does not ask
how uncertain the two maps are there, whether the frame will register at all, whether the
place is already tied, or what the image costs. This strategy scores each candidate image u
for peer j as an expected information gain per byte (after Tian, Khosoussi & How, IJRR 2021,
and Giamou et al., ICRA 2018; see docs/results.md for how it compares):

    value(u) = p_register(u) * sum over the peer vertices v it would be registered against
               of p_overlap(u, v) * log det(I + Lambda * Sigma_rel(u, v))
               * product over the ties already near u of (1 - closeness)

- ``Sigma_rel`` = Sigma_u + Sigma_v, the two vertices' marginal covariances from iSAM2 turned
  into the world frame (their correlation is left out: the ties already near u stand for it,
  below);
- ``p_overlap`` is the chance that the two footprints overlap enough to register, given the
  estimated distance and both position uncertainties (a disk of the registrable offset,
  smoothed by the Gaussian of the relative position) instead of a hard ``d_max``;
- ``p_register`` comes from the frame's own texture energy, relative to the robot's typical
  frame (a dark, flat or snowy frame rarely registers), times the share of the images sent at
  that resolution that came back as an edge (learnt as the mission goes: half images register
  far less often on some sea floors than on others);
- one image is registered by the peer against several of its nearby frames: the image is
  scored by its best ``PEER_MATCHES`` peer vertices, not pair by pair;
- diminishing returns: an inter-robot edge already between this robot and j near u, or an
  image already sent to j near u, takes off the gain by how close it is;
- ``Lambda`` is the information of one edge at the image's resolution; the value is divided
  by the image's bytes at each resolution the link offers (whole, or half its sides), and
  the best (image, resolution) goes if its value is worth the airtime.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from uwmap.robot_agent.outbox import GRAPH_SHARE
from uwmap.robot_agent.strategy import ExchangeView, ImagePick

PEER_MATCHES = 3  # the receiver registers an image against this many of its nearby frames
# Registration needs about half the footprint in common: this far apart, centre to centre
REGISTRABLE_OFFSET = 0.5  # of the footprint
TIE_REACH = 0.6  # of the footprint: how far an existing tie lessens the gain of a new one
MIN_P_OVERLAP = 0.02  # below this a peer vertex is no candidate
MIN_GAIN_NATS = 0.05  # an image worth less than this goes nowhere (airtime has a use later)
CANDIDATE_REACH_SIGMAS = 3.0  # peer vertices this many sigmas beyond the offset still count
MAX_CANDIDATES = 64  # own images scored exactly per call (nearest first)
# Information of one inter-robot edge: what registration of whole frames gives on our
# missions (bench/registration.py: ~0.3 px, ~0.005 rad) and of half frames (~1 px; notes on
# the envelope in docs/envelope.md), kept a little loose.
EDGE_SIGMA = {1: (0.5, 0.008), 2: (1.2, 0.02)}  # reduction -> (px, rad)
# What is believed of an image's chance to come back as an edge before any did: (edges,
# images without one), a weak prior that the mission's own outcomes soon outweigh
SUCCESS_PRIOR = {1: (2.0, 1.0), 2: (1.0, 1.0)}
# An image sent that has no edge this many steps later (or this many times its airtime) failed
RESOLVE_STEPS = 40
RESOLVE_AIRTIMES = 4.0
# Of a peer's bytes while graph messages and images both wait, the graph's under gain
# (Algorithm 1 keeps the outbox's 2 : 1; where gain does too, and what was measured:
# ``build.gain_graph_share``)
GAIN_GRAPH_SHARE = 0.5
TYPICAL_REGISTERS = 0.8  # register_probability of a frame of typical texture
TEXTURE_SIGMA_PX = 1.0  # band of the texture energy: what phase correlation locks onto


def texture_energy(image: np.ndarray) -> float:
    """Mean squared band-pass response of a frame (its contrast at the scales registration
    uses), per unit of mean brightness squared so that exposure does not count."""
    f = image.astype(np.float32)
    fine = cv2.GaussianBlur(f, (0, 0), TEXTURE_SIGMA_PX)
    coarse = cv2.GaussianBlur(f, (0, 0), 4 * TEXTURE_SIGMA_PX)
    band = fine - coarse
    mean = float(np.mean(np.abs(f))) + 1e-6
    return float(np.mean(band * band)) / (mean * mean)


def register_probability(energy: float, typical: float) -> float:
    """Chance that a frame registers, from its texture energy against the robot's typical
    one: about 0.8 for a typical frame, half at a quarter of it, none for a flat frame."""
    if not (math.isfinite(energy) and typical > 0):
        return 0.5
    return energy / (energy + 0.25 * typical)


def overlap_probability(distance: np.ndarray, variance: np.ndarray, offset: float) -> np.ndarray:
    """Chance that two footprints whose estimated centres are ``distance`` apart, with the
    relative position's variance per axis, are within ``offset`` of each other: the disk
    of radius ``offset`` as a Gaussian of its own second moment, convolved with the
    uncertainty (exact at the centre for a point, smooth everywhere)."""
    spread = variance + offset * offset / 4.0
    p = offset * offset / (2.0 * spread) * np.exp(-distance * distance / (2.0 * spread))
    return np.minimum(p, 1.0)


def information_gain(sigma_rel: np.ndarray, reduction: int) -> np.ndarray:
    """log det(I + Lambda Sigma_rel) of one edge at ``reduction`` (for one 3x3 relative
    covariance or a stack of them): what it would take off the relative uncertainty of its
    two vertices, in nats."""
    sigma_px, sigma_rad = EDGE_SIGMA[reduction]
    info = np.diag([1 / sigma_px**2, 1 / sigma_px**2, 1 / sigma_rad**2])
    sign, logdet = np.linalg.slogdet(np.eye(3) + info @ sigma_rel)
    return np.where(sign > 0, logdet, 0.0)


def world_covariance(cov: np.ndarray, theta: float) -> np.ndarray:
    """A Pose2 marginal (in the pose's own frame) turned into the world frame."""
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rot @ cov @ rot.T


@dataclass
class GainCounters:
    sent_whole: int = 0
    sent_half: int = 0
    came_back: dict[int, int] = field(default_factory=lambda: {1: 0, 2: 0})  # as an edge
    came_to_nothing: dict[int, int] = field(default_factory=lambda: {1: 0, 2: 0})


@dataclass
class InformationGain:
    """The ``gain`` strategy (see the module docstring)."""

    reductions: Sequence[int] = (1, 2)  # resolutions the link offers: whole, half sides
    name: str = "gain"
    sends_updates: bool = True
    graph_share: float = GRAPH_SHARE
    sent: dict[int, set[int]] = field(default_factory=dict)  # per peer: own vertices sent
    sent_xy: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    counters: GainCounters = field(default_factory=GainCounters)
    # per peer: (vertex, reduction, step sent, steps to wait for its edge)
    in_flight: dict[int, list[tuple[int, int, int, int]]] = field(default_factory=dict)

    def success(self, reduction: int) -> float:
        """The learnt chance that an image at ``reduction`` comes back as an edge."""
        a, b = SUCCESS_PRIOR[reduction]
        good = self.counters.came_back[reduction]
        bad = self.counters.came_to_nothing[reduction]
        return (good + a) / (good + bad + a + b)

    def _learn(self, peer: int, view: ExchangeView) -> None:
        """Which images sent to ``peer`` came back as an edge, and which never will."""
        flying = self.in_flight.get(peer)
        if not flying:
            return
        tied = view.tied(peer)
        still = []
        for vertex, reduction, sent_step, wait in flying:
            if vertex in tied:
                self.counters.came_back[reduction] += 1
            elif view.step - sent_step > wait:
                self.counters.came_to_nothing[reduction] += 1
            else:
                still.append((vertex, reduction, sent_step, wait))
        self.in_flight[peer] = still

    def choose(self, robot: int, peer: int, view: ExchangeView, max_images: int) -> list[ImagePick]:
        if max_images <= 0:
            return []
        self._learn(peer, view)
        pick = self._best(robot, peer, view)
        if pick is None:
            return []
        vertex, reduction, xy = pick
        self.sent.setdefault(peer, set()).add(vertex)
        self.sent_xy.setdefault(peer, []).append(xy)
        capacity = view.capacity_bytes_per_step(peer)
        airtime = (view.image_bytes(vertex, reduction) or 0) / capacity if capacity > 0 else 0.0
        wait = RESOLVE_STEPS
        if math.isfinite(airtime):
            wait = max(RESOLVE_STEPS, math.ceil(RESOLVE_AIRTIMES * airtime))
        self.in_flight.setdefault(peer, []).append((vertex, reduction, view.step, wait))
        if reduction == 1:
            self.counters.sent_whole += 1
        else:
            self.counters.sent_half += 1
        return [ImagePick(vertex, reduction)]

    def note_sent(self, peer: int, vertex: int, xy: tuple[float, float]) -> None:
        """A broadcast image chosen for another peer: ``peer`` has it, and its place is tied."""
        self.sent.setdefault(peer, set()).add(vertex)
        self.sent_xy.setdefault(peer, []).append(xy)

    def _best(
        self, robot: int, peer: int, view: ExchangeView
    ) -> tuple[int, int, tuple[float, float]] | None:
        own_ids, own_xy = view.positions(robot)
        peer_ids, peer_xy = view.positions(peer)
        if not len(own_ids) or not len(peer_ids):
            return None
        sent = self.sent.setdefault(peer, set())
        rows = np.array([i for i, v in enumerate(own_ids) if v not in sent and view.has_frame(v)])
        if not len(rows):
            return None
        reach = REGISTRABLE_OFFSET * view.footprint_px
        reach += CANDIDATE_REACH_SIGMAS * view.typical_sigma_px(peer)
        # the own images nearest to any peer vertex first; the exact score for a few of them
        peer_tree = cKDTree(peer_xy)
        d, _ = peer_tree.query(own_xy[rows], k=1)
        order = np.argsort(d, kind="stable")[:MAX_CANDIDATES]
        candidates = rows[order[d[order] <= reach]]
        return self._score(
            robot, peer, view, own_ids, own_xy, candidates, peer_tree, peer_ids, reach
        )

    def _score(
        self,
        robot: int,
        peer: int,
        view: ExchangeView,
        own_ids: Sequence[int],
        own_xy: np.ndarray,
        candidates: np.ndarray,
        peer_tree: cKDTree,
        peer_ids: Sequence[int],
        radius: float,
    ) -> tuple[int, int, tuple[float, float]] | None:
        """The best (vertex, reduction, position) by gain per byte among the candidate
        rows, if one is worth ``MIN_GAIN_NATS``; the peer vertices within ``radius`` of an
        image are the ones it may overlap."""
        offset = REGISTRABLE_OFFSET * view.footprint_px
        own_cov = {int(i): view.covariance(robot, int(own_ids[i])) for i in candidates}
        candidates = np.array([i for i in candidates if own_cov[int(i)] is not None], dtype=int)
        if not len(candidates):
            return None
        near = peer_tree.query_ball_point(own_xy[candidates], radius)
        peer_cov: dict[int, np.ndarray | None] = {}
        pair_c, pair_p = [], []
        for c, found in enumerate(near):
            for j in found:
                if j not in peer_cov:
                    peer_cov[j] = view.covariance(peer, int(peer_ids[j]))
                if peer_cov[j] is not None:
                    pair_c.append(c)
                    pair_p.append(j)
        if not pair_c:
            return None
        pc, pp = np.array(pair_c), np.array(pair_p)
        sigma_rel = np.stack([own_cov[int(candidates[c])] for c in pc]) + np.stack(
            [peer_cov[j] for j in pp]
        )
        variance = 0.5 * (sigma_rel[:, 0, 0] + sigma_rel[:, 1, 1])
        distance = np.hypot(*(own_xy[candidates[pc]] - peer_tree.data[pp]).T)
        p_overlap = overlap_probability(distance, variance, offset)
        p_overlap[p_overlap < MIN_P_OVERLAP] = 0.0
        keep = self._untied(robot, peer, view, own_xy[candidates])
        typical = view.typical_texture()
        best: tuple[float, int, int, tuple[float, float]] | None = None
        for reduction in self.reductions:
            pair_gain = p_overlap * information_gain(sigma_rel, reduction)
            for c, row in enumerate(candidates):
                vertex = int(own_ids[row])
                gains = np.sort(pair_gain[pc == c])[::-1][:PEER_MATCHES]
                if not gains.size or gains[0] <= 0:
                    continue
                cost = view.image_bytes(vertex, reduction)
                if cost is None or cost <= 0:
                    continue
                texture = register_probability(view.texture(vertex), typical) / TYPICAL_REGISTERS
                p = min(1.0, texture * self.success(reduction))
                gain = p * keep[c] * float(gains.sum())
                if gain >= MIN_GAIN_NATS and (best is None or gain / cost > best[0]):
                    xy = own_xy[row]
                    best = (gain / cost, vertex, reduction, (float(xy[0]), float(xy[1])))
        return None if best is None else best[1:]

    def _untied(self, robot: int, peer: int, view: ExchangeView, xy: np.ndarray) -> np.ndarray:
        """Per position, what the ties already near it (inter-robot edges to ``peer`` and
        images sent to it) leave of a new tie's worth: the product of (1 - closeness)."""
        ties = view.ties(robot, peer) + self.sent_xy.get(peer, [])
        keep = np.ones(len(xy))
        if not ties:
            return keep
        reach = TIE_REACH * view.footprint_px
        tree = cKDTree(np.asarray(ties))
        for c, found in enumerate(tree.query_ball_point(xy, 2 * reach)):
            if found:
                d2 = np.sum((tree.data[found] - xy[c]) ** 2, axis=1)
                keep[c] = float(np.prod(1.0 - np.exp(-d2 / (2 * reach * reach))))
        return keep
