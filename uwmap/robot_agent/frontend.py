"""From frames to edges: incremental, loop and inter-robot registrations.

The frontend keeps every frame it may register again (its own, and the peers' images it
received), prepares them on demand through a small cache, and turns registrations into
``graph.Edge`` proposals; the graph decides what it accepts.

A bad consecutive registration (untrusted, or its scale disagrees with the known
altitudes) must not ruin the trajectory. The frontend then registers the frame against the
one before the previous ("skip" edge k-2 -> k); if that fails too, it bridges k-1 -> k with a
weak edge (the last good motion, or the pair's fit if it correlated well but its polish did not
converge, with a large covariance), so the chain
stays connected and loop or inter-robot edges can pull the vertex into place later.
Before either, a consecutive pair that correlates well but whose polish did not converge
(started from a turn guess the corner no longer takes) is polished again from its own answer,
and in a turn a pair that failed from the last turn is polished from turns near it (on soft
sand a corner's turn rate changes by more than the polish's basin from one step to the next).

Every registration is guided: the expected scale is the ratio of the altitudes (each own
frame's as its DVL measured it; a peer's as its path plans it, the peer's altitude-hold
error unknown), and the expected rotation comes from the last motion (consecutive frames)
or from the caller's pose estimates (loop and inter-robot candidates). A guess only saves
the rotation search; a wrong one costs the search it did not save (`registration.register`).

An edge's own measurement uses the reference frame's measured altitude; the similarity kept
for its Update is rescaled to the reference robot's planned altitude, the one a peer knows.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from uwmap.common.frames import wrap_angle
from uwmap.common.vertex import VertexRef
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.frame_store import FrameStore
from uwmap.robot_agent.graph import Edge, EdgeKind
from uwmap.robot_agent.registration.calibration import MIN_NCC

MAX_LOG_SCALE_ERROR = 0.25  # |measured - expected| log footprint ratio: beyond, a false match
# The altitudes are known, so the expected scale is too: a match whose scale misses it by
# more than this many of its own sigmas is a false match that happens to correlate. On the
# default mission 99.9 % of true consecutive pairs lie within 5.2 sigma; the one false
# accept among 1577 pairs lay at 30 sigma.
SCALE_GATE_SIGMAS = 8.0
SCALE_GATE_FLOOR = 0.01  # log-scale; covers a registration bias the sigma does not model
# A peer's frame is at its planned altitude only to within its altitude-hold error, which we
# take to be like our own: this many times the largest own DVL deviation from the plan.
PEER_ALTITUDE_ALLOWANCE = 2.0
# Consecutive frames have a prior of their own, the last step's motion: a registration that
# lands near it is no chance match (one lands within MOTION_AGREEMENT_PX of a given point
# of a +-64 px search about 1% of the time, and correlates this well far less often), so it
# is trusted at a lower correlation than a pair without a prior. On dim, noisy frames
# (murky water, weak lamps) right answers correlate below the default gate.
MOTION_CHECKED_MIN_NCC = 0.5
MOTION_AGREEMENT_PX = 6.0  # plus 20% of the predicted motion
BRIDGE_SIGMAS = (10.0, 10.0, 0.15)  # px, px, rad: plus 30% of the motion in translation
UNKNOWN_MOTION_PX_PER_STEP = 64.0  # a bridge with no motion known yet: this sigma per step
# ... up to these: a weaker bridge leaves iSAM2's system indeterminate once the chain beyond
# it closes a loop (a 1,290 px, pi rad bridge did, 20 frames after a late start)
GAP_MAX_SIGMA_PX = 500.0
GAP_ROTATION_SIGMA_RAD = 1.0
BACKBONE_RETRY_KINDS = ("incremental", "skip")
# Registered without the every-rotation search after a failed guess and spectral start: an
# own loop's turn comes from the robot's own chain. On paper and realistic 8 and 29 loop
# pairs reached that search and none came out trusted; in a 16-robot soak it was three
# quarters of the loop closures' time. Inter-robot pairs keep it unless told otherwise
# (``peer_rotation_search``): on the 4-robot missions it found 11 and 13 edges.
GUESS_ENOUGH_KINDS = ("loop",)
UNCONVERGED = "refinement did not converge"  # registration.pair's reason
RETRY_MIN_ROTATION_CHANGE_RAD = 0.01  # a retry from (nearly) the guess it had would repeat it
UNCONVERGED_MAX_LOG_SCALE_ERROR = 0.05  # log; consecutive frames' altitudes are measured
# turns tried about the last one when the pair fails from it: 0.03 rad apart, +-0.15 rad
TURN_SWEEP_RAD = tuple(sign * 0.03 * k for k in range(1, 6) for sign in (-1, 1))
TURN_SWEEP_MIN_TURN_RAD = 0.03  # ... only in a turn: on a straight leg a failure is the texture's
# Prepared frames kept, 153 KB each for 128 px frames. Over a 16-robot mission 32 miss 11%
# more often than 96 (0.15 more frames prepared a step, about 0.25 ms) and hold 10 MB less.
PREPARED_CACHE = 32

PrepareFn = Callable[[np.ndarray], Any]
RegisterFn = Callable[..., Any]  # (reference, moving, *, guess=(rotation_rad, scale) | None)


def _real_registration() -> tuple[PrepareFn, RegisterFn]:
    from uwmap.robot_agent import registration

    return registration.prepare_frame, registration.register


def edge_from_registration(
    reg: Any, *, reference_scale: float
) -> tuple[tuple[float, float, float], np.ndarray, float]:
    """The one adapter from ``registration.register(reference, moving)`` to the graph.

    The registration says ``p_reference = scale R(rotation) p_moving + (dx, dy)`` in frame
    pixels from the frame centres, i.e. the moving camera's pose in the reference camera's
    pixel frame: exactly the Pose2 edge reference -> moving once the translation is in world
    pixels (see ``pose.relative_pose_from_similarity``). Returns (measurement x, y, theta),
    its 3x3 covariance, and the measured log-scale (kept only for the consistency check).
    """
    rel = P.relative_pose_from_similarity(
        reg.dx_px, reg.dy_px, reg.rotation_rad, reference_scale=reference_scale
    )
    cov = P.tangent_covariance(reg.covariance, reference_scale=reference_scale)
    return (rel.x(), rel.y(), rel.theta()), cov, math.log(max(reg.scale, 1e-9))


def lands_near(measurement: Sequence[float], motion: Sequence[float]) -> bool:
    """Whether a registration's translation lies where the predicted ``motion`` puts it."""
    off = math.hypot(measurement[0] - motion[0], measurement[1] - motion[1])
    return off <= MOTION_AGREEMENT_PX + 0.2 * math.hypot(motion[0], motion[1])


def _worth_polishing_again(reg: Any, guess: tuple[float, float] | None, gate: float | None) -> bool:
    """Whether an untrusted registration failed only for not converging, at a correlation
    the gate trusts, from a start other than its own answer."""
    if reg.trusted or reg.reason != UNCONVERGED or reg.quality < (gate or MIN_NCC):
        return False
    if guess is None:
        return True
    return abs(wrap_angle(reg.rotation_rad - guess[0])) > RETRY_MIN_ROTATION_CHANGE_RAD


@dataclass
class FrontendCounters:
    registrations: int = 0
    guided: int = 0  # registrations given a rotation and scale guess
    # edges proposed, by the registration stage that found them: guess/spectral/exhaustive
    trusted_by_search: Counter[str] = field(default_factory=Counter)
    untrusted: int = 0
    scale_inconsistent: int = 0
    motion_checked: int = 0  # trusted below the default gate, being where the motion said
    motion_disagrees: int = 0  # ... or not, and so refused
    turn_sweep_edges: int = 0  # consecutive pairs trusted from a turn near the last one
    polished_again: int = 0  # consecutive pairs registered again from their unconverged fit
    skip_edges: int = 0
    bridge_edges: int = 0
    unconverged_bridges: int = 0  # ... of which carry an unconverged fit, not the last motion
    gap_bridges: int = 0  # own frames that came after a gap (frames missed, a late start)
    no_frame: int = 0  # candidates without a frame yet (a vertex placed before its frame)


@dataclass
class Proposal:
    """What one registration attempt gave: an edge, or the reason there is none."""

    edge: Edge | None
    reason: str = ""
    measurement: tuple[float, float, float, float, np.ndarray] | None = field(
        default=None, repr=False
    )  # (dx, dy, rotation, log_scale, 4x4 covariance) as registered, for the Update
    # a well correlated answer whose polish did not converge: no edge, but a better mean
    # for a bridge than the last motion (its x, y, theta as an edge's measurement)
    unconverged: tuple[float, float, float] | None = None


class Frontend:
    """Frames of one agent and the registrations between them (pure: no I/O)."""

    def __init__(
        self,
        robot: int,
        *,
        scales: dict[int, float] | None = None,
        prepare: PrepareFn | None = None,
        register: RegisterFn | None = None,
        covariance_scale: float = 1.0,
        peer_covariance_scale: float = 1.0,
        min_ncc: float | None = None,
        peer_rotation_search: bool = True,
    ) -> None:
        self.robot = robot
        # the kinds of pair registered without the every-rotation search
        peer_kinds: tuple[EdgeKind, ...] = () if peer_rotation_search else ("inter_robot",)
        self.guess_enough_kinds = GUESS_ENOUGH_KINDS + peer_kinds
        # the trust gate for pairs without a motion prior (None: the registration's own)
        self.min_ncc = min_ncc
        # the camera's calibration: registration covariances are this many times larger
        self.covariance_scale = float(covariance_scale)
        # ... and those of registrations against another robot's image this many more
        self.peer_covariance_scale = float(peer_covariance_scale)
        self.scales = scales if scales is not None else {}  # robot -> planned footprint scale
        self.measured_scales: dict[VertexRef, float] = {}  # own frames: the DVL's altitude
        self._own_altitude_error = 0.0  # largest |log(measured / planned)| of own frames
        if prepare is None or register is None:
            prepare, register = _real_registration()
        self._prepare, self._register = prepare, register
        self.frames = FrameStore()  # raw uint8, own and received (the older compressed)
        self._prepared: OrderedDict[VertexRef, Any] = OrderedDict()
        self._last_motion: tuple[float, float, float] | None = None
        self._last_own_vertex: int | None = None  # the newest own frame
        self.counters = FrontendCounters()

    def scale_of(self, robot: int) -> float:
        """The footprint scale ``robot``'s path plans (the mission's altitude)."""
        return self.scales.get(robot, 1.0)

    def scale_at(self, ref: VertexRef) -> float:
        """The footprint scale of one frame: measured for own frames, else planned."""
        return self.measured_scales.get(ref, self.scale_of(ref.robot))

    def _scale_allowance(self, ref: VertexRef) -> float:
        """How far the true scale of ``ref`` may be from ``scale_at`` (log)."""
        if ref in self.measured_scales or ref.robot == self.robot:
            return 0.0
        return PEER_ALTITUDE_ALLOWANCE * self._own_altitude_error

    def add_frame(self, ref: VertexRef, image: np.ndarray) -> None:
        """Keep a frame (own, or a received image) for later registrations."""
        self.frames[ref] = image

    def prepared(self, ref: VertexRef) -> Any:
        """The prepared frame of ``ref``, from the cache or computed now."""
        if ref in self._prepared:
            self._prepared.move_to_end(ref)
            return self._prepared[ref]
        prepared = self._prepare(self.frames[ref])
        self._prepared[ref] = prepared
        if len(self._prepared) > PREPARED_CACHE:
            self._prepared.popitem(last=False)
        return prepared

    def drop_prepared(self) -> None:
        """Empty the prepared-frame cache (``PREPARED_CACHE`` frames), e.g. once no more
        registrations are to come; a later registration prepares its frames again."""
        self._prepared.clear()

    def register_pair(
        self,
        reference: VertexRef,
        moving: VertexRef,
        kind: EdgeKind,
        rotation_guess: float | None = None,
        expected_motion: tuple[float, float, float] | None = None,
        search: bool = True,
    ) -> Proposal:
        """Register ``moving`` onto ``reference``: an edge reference -> moving, or why not.
        ``rotation_guess`` (moving heading minus reference heading) guides the registration,
        with the scale the altitudes give. ``expected_motion`` (the edge's predicted
        measurement) lets a lower correlation be trusted where the answer agrees with it.
        ``search=False`` polishes the guess only, with no rotation search after it.
        A vertex without a frame here yet (a robot's first vertex is placed by its start
        pose before its first frame) is no edge."""
        if reference not in self.frames or moving not in self.frames:
            self.counters.no_frame += 1
            return Proposal(None, "no_frame")
        self.counters.registrations += 1
        s_ref, s_mov = self.scale_at(reference), self.scale_at(moving)
        guess = None if rotation_guess is None else (rotation_guess, s_mov / s_ref)
        prepared = self.prepared(reference), self.prepared(moving)
        gate = self.min_ncc if expected_motion is None else MOTION_CHECKED_MIN_NCC
        options: dict[str, bool] = {} if search else {"search": False}
        if kind in self.guess_enough_kinds:
            options["every_rotation"] = False
        reg = self._register(*prepared, guess=guess, min_ncc=gate, **options)  # None: default
        self.counters.guided += guess is not None
        if search and kind in BACKBONE_RETRY_KINDS and _worth_polishing_again(reg, guess, gate):
            # A wrong turn guess (a lane's corner ends sooner than the constant turn rate
            # says) can leave a well correlated answer unconverged; polished again from it,
            # the right one converges, where a bridge would carry the corner's turn on.
            reg = self._register(*prepared, guess=(reg.rotation_rad, reg.scale), min_ncc=gate)
            self.counters.polished_again += 1
        if not reg.trusted:
            self.counters.untrusted += 1
            return Proposal(None, "untrusted", unconverged=self._unconverged(reg, s_ref, s_mov))
        scale = self.covariance_scale
        if kind == "inter_robot":
            scale *= self.peer_covariance_scale
        if scale != 1.0:
            reg = dataclasses.replace(reg, covariance=np.asarray(reg.covariance) * scale)
        measurement, cov, log_scale = edge_from_registration(reg, reference_scale=s_ref)
        if expected_motion is not None and reg.quality < (self.min_ncc or MIN_NCC):
            if not lands_near(measurement, expected_motion):
                self.counters.motion_disagrees += 1
                return Proposal(None, "motion_disagrees")
            self.counters.motion_checked += 1
        scale_error = abs(log_scale - math.log(s_mov / s_ref))
        scale_sigma = math.sqrt(max(float(reg.covariance[3][3]), 0.0))
        allowance = self._scale_allowance(reference) + self._scale_allowance(moving)
        if scale_error > min(
            MAX_LOG_SCALE_ERROR, SCALE_GATE_SIGMAS * scale_sigma + SCALE_GATE_FLOOR + allowance
        ):
            self.counters.scale_inconsistent += 1
            return Proposal(None, "scale_inconsistent")
        self.counters.trusted_by_search[reg.search] += 1
        # An Update's translation is in frame pixels at the reference robot's planned
        # altitude, which is all a peer knows of it: so a measured altitude goes in here.
        to_planned = s_ref / self.scale_of(reference.robot)
        raw_cov = np.array(reg.covariance, dtype=np.float64)
        raw_cov[:2, :] *= to_planned
        raw_cov[:, :2] *= to_planned
        raw = (reg.dx_px * to_planned, reg.dy_px * to_planned, reg.rotation_rad, log_scale, raw_cov)
        return Proposal(Edge(reference, moving, kind, measurement, cov), "", raw)

    def _unconverged(
        self, reg: Any, s_ref: float, s_mov: float
    ) -> tuple[float, float, float] | None:
        """The measurement of an untrusted registration whose only fault is a polish that
        did not converge, at the default gate's correlation and the altitudes' scale."""
        if reg.reason != UNCONVERGED or reg.quality < (self.min_ncc or MIN_NCC):
            return None
        measurement, _, log_scale = edge_from_registration(reg, reference_scale=s_ref)
        if abs(log_scale - math.log(s_mov / s_ref)) > UNCONVERGED_MAX_LOG_SCALE_ERROR:
            return None
        if self._last_motion is not None:  # as far as the last step, within a bridge's sigma
            travel = math.hypot(*self._last_motion[:2])
            if abs(math.hypot(*measurement[:2]) - travel) > BRIDGE_SIGMAS[0] + 0.3 * travel:
                return None
        return measurement

    def own_frame(
        self, vertex: int, image: np.ndarray, altitude_scale: float | None = None
    ) -> tuple[Proposal, list[str]]:
        """Store own frame ``vertex`` and link it to the chain: incremental, else skip,
        else bridge. ``altitude_scale`` is the footprint scale the DVL measured (None: as
        planned). Returns the edge proposal (none for vertex 0) and the reasons of the
        registrations that failed on the way."""
        ref = VertexRef(self.robot, vertex)
        if altitude_scale is not None and math.isfinite(altitude_scale) and altitude_scale > 0:
            self.measured_scales[ref] = float(altitude_scale)
            error = abs(math.log(altitude_scale / self.scale_of(self.robot)))
            self._own_altitude_error = max(self._own_altitude_error, min(error, 1.0))
        last, self._last_own_vertex = self._last_own_vertex, vertex
        self.add_frame(ref, image)
        failures: list[str] = []
        if vertex == 0:
            return Proposal(None, "first"), failures
        prev = VertexRef(self.robot, vertex - 1)
        if prev not in self.frames:
            return self._across_gap(last, ref), failures
        # Constant turn rate: this step turns as much as the last good one did.
        turn = None if self._last_motion is None else self._last_motion[2]
        proposal = self.register_pair(prev, ref, "incremental", turn, self._last_motion)
        if proposal.edge is not None:
            self._last_motion = proposal.edge.measurement
            return proposal, failures
        failures.append(proposal.reason)
        unconverged = proposal.unconverged
        if turn is not None:
            swept = self._turn_sweep(prev, ref, turn)
            if swept is not None:
                self._last_motion = swept.edge.measurement
                return swept, failures
        before = VertexRef(self.robot, vertex - 2)
        if before in self.frames:
            twice = None
            if self._last_motion is not None:
                step = gtsam.Pose2(*self._last_motion)
                twice = tuple(P.pose_array(step.compose(step)))
            proposal = self.register_pair(
                before, ref, "skip", None if turn is None else 2 * turn, twice
            )
            if proposal.edge is not None:
                self.counters.skip_edges += 1
                return proposal, failures
            failures.append(proposal.reason)
        self.counters.bridge_edges += 1
        self.counters.unconverged_bridges += unconverged is not None
        return self._bridge(prev, ref, motion=unconverged), failures

    def _turn_sweep(self, prev: VertexRef, ref: VertexRef, turn: float) -> Proposal | None:
        """The pair polished from turns near the last one, nearest first, until one is
        trusted: on soft texture the polish's basin is a few hundredths of a radian wide,
        narrower than a corner's change of turn rate from one step to the next."""
        motion = self._last_motion
        if motion is None or abs(turn) < TURN_SWEEP_MIN_TURN_RAD:
            return None
        for offset in TURN_SWEEP_RAD:
            # many tries, so each must pass the default gate and land where the motion says
            proposal = self.register_pair(prev, ref, "incremental", turn + offset, search=False)
            edge = proposal.edge
            if edge is None:
                continue
            turned = abs(wrap_angle(edge.measurement[2] - turn)) <= 2 * max(TURN_SWEEP_RAD)
            if turned and lands_near(edge.measurement, motion):
                self.counters.turn_sweep_edges += 1
                return proposal
            self.counters.motion_disagrees += 1
        return None

    def _across_gap(self, last: int | None, ref: VertexRef) -> Proposal:
        """The edge to own frame ``ref`` when the frames before it are missing (the process
        was cut off, or started late): a registration to the newest own frame if they
        still overlap, else a weak constant-velocity bridge from it, or from the start
        pose (vertex 0, placed by its prior) when there is no own frame yet."""
        self.counters.gap_bridges += 1
        origin = VertexRef(self.robot, last if last is not None and last < ref.vertex else 0)
        if origin in self.frames:
            proposal = self.register_pair(origin, ref, "skip", None)
            if proposal.edge is not None:
                self.counters.skip_edges += 1
                return proposal
        self.counters.bridge_edges += 1
        return self._bridge(origin, ref, steps=ref.vertex - origin.vertex)

    def _bridge(
        self,
        prev: VertexRef,
        ref: VertexRef,
        steps: int = 1,
        motion: tuple[float, float, float] | None = None,
    ) -> Proposal:
        """A weak edge prev -> ref, ``steps`` frames apart: ``motion`` if given (one step's),
        else constant velocity (the last good motion; across a gap with none known,
        uncertain by half a frame per step, up to ``GAP_MAX_SIGMA_PX``)."""
        known = self._last_motion is not None or steps == 1
        if motion is None:
            step_motion = self._last_motion or (0.0, 0.0, 0.0)
            motion = tuple(steps * value for value in step_motion)
        travel = math.hypot(motion[0], motion[1])
        sx, sy, st = BRIDGE_SIGMAS
        unknown = 0.0 if known else min(GAP_MAX_SIGMA_PX, steps * UNKNOWN_MOTION_PX_PER_STEP)
        st = st * math.sqrt(steps) if known else GAP_ROTATION_SIGMA_RAD
        cov = np.diag(
            [(sx + 0.3 * travel + unknown) ** 2, (sy + 0.3 * travel + unknown) ** 2, st**2]
        )
        edge = Edge(prev, ref, "bridge", motion, cov)
        s_ref = self.scale_of(prev.robot)  # an Update's pixels are at the planned altitude
        cov4 = np.zeros((4, 4))
        cov4[:3, :3] = np.diag([cov[0, 0] / s_ref**2, cov[1, 1] / s_ref**2, cov[2, 2]])
        cov4[3, 3] = 1.0  # scale unobserved
        raw = (motion[0] / s_ref, motion[1] / s_ref, motion[2], 0.0, cov4)
        return Proposal(edge, "", raw)

    def register_many(
        self,
        references: Iterable[VertexRef],
        moving: VertexRef,
        kind: EdgeKind,
        rotation_guess: Callable[[VertexRef, VertexRef], float | None] | None = None,
    ) -> list[Proposal]:
        """Register ``moving`` onto each reference (loop or inter-robot candidates);
        ``rotation_guess(reference, moving)`` guides each registration if given."""
        return [
            self.register_pair(
                reference,
                moving,
                kind,
                None if rotation_guess is None else rotation_guess(reference, moving),
            )
            for reference in references
        ]
