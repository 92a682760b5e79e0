"""The joint pose graph G+: own and peers' vertices, edges by key, optimized by iSAM2.

Vertices are ``VertexRef`` (robot, index) with ``pose_world_from_frame`` estimates (see
``pose``). Every insertion is idempotent (an edge is keyed by its two vertices, a prior by
its vertex; a repeat changes nothing) and arrival order does not matter: an edge waits in
``pending`` until it can be placed. Rules, applied by ``optimize``:

- A vertex gets its first estimate from a prior (a robot's known start pose) or from a
  same-robot edge whose other end is already estimated (a "tree" edge, not gated).
  Inter-robot edges never place a vertex: they wait until both ends are estimated.
- An edge between two estimated vertices is a backbone edge (kinds incremental, skip and
  bridge, made by the robot's frontend: accepted as is) or a loop / inter-robot edge (a
  received same-robot edge that is not consecutive counts as a loop): gated by the Mahalanobis
  distance between its measurement and the current estimate, and given a robust (Cauchy)
  kernel in the optimizer, so that a wrong edge that passes the gate cannot bend the map.

A peer's anchor (the owner's own estimate of one of its vertices, with its marginal) is a
prior on that vertex, replaced by the owner's next anchor of the vertex: iSAM2 removes the
old factor as it adds the new. It joins the graph once the vertex is placed.

Optimization is incremental: each solve hands iSAM2 only the new factors. A new vertex is
placed where the edge that reaches it puts it, with the marginal that edge carries from its
parent (what a solve would give a vertex held by that one edge), so an agent can place a
step's vertices, search and register against them, and then gate and solve once. If iSAM2
fails on an ill-conditioned system, the graph is re-solved in batch (Levenberg-Marquardt)
and iSAM2 restarted from that solution.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.estimates import EstimateTable

EdgeKind = Literal["incremental", "skip", "bridge", "loop", "inter_robot"]
CHI2_3DOF_999 = 16.27  # 99.9% quantile of chi-square with 3 degrees of freedom
PRIOR_SIGMAS = (0.5, 0.5, 0.005)  # known start pose: px, px, rad
MIN_SIGMAS = (0.25, 0.25, 0.002)  # floor on edge noise: keeps long chains well-conditioned
HEADING_ONLY_PX = 1e4  # a compass prior's position sigma: it says nothing of the position
ROBUST_K = 3.0  # Cauchy kernel width in sigmas, for loop and inter-robot edges
# An owner's marginal counts again the chain its peer already holds: an anchor's covariance
# is doubled, what that chain alone would be counted twice by
ANCHOR_INFLATION = 2.0


def classify(from_ref: VertexRef, to_ref: VertexRef) -> EdgeKind:
    """The kind of an edge from its two vertices (a received edge carries no kind)."""
    if from_ref.robot != to_ref.robot:
        return "inter_robot"
    return "incremental" if to_ref.vertex == from_ref.vertex + 1 else "loop"


@dataclass(frozen=True, eq=False, slots=True)
class Edge:
    """``to_ref`` seen from ``from_ref``: Pose2 (x_px, y_px, theta_rad) of
    ``pose_from^-1 * pose_to`` with its 3x3 covariance over Pose2's tangent."""

    from_ref: VertexRef
    to_ref: VertexRef
    kind: EdgeKind
    measurement: tuple[float, float, float]
    covariance: np.ndarray

    @property
    def key(self) -> tuple[VertexRef, VertexRef]:
        return (self.from_ref, self.to_ref)

    @property
    def gated(self) -> bool:
        """Loop and inter-robot edges are checked against the estimate; the backbone not."""
        return self.kind in ("loop", "inter_robot")

    def same_as(self, other: Edge) -> bool:
        return (
            self.key == other.key
            and np.allclose(self.measurement, other.measurement, rtol=0, atol=1e-9)
            and np.allclose(self.covariance, other.covariance, rtol=0, atol=1e-12)
        )


@dataclass
class GraphCounters:
    accepted: Counter = field(default_factory=Counter)  # by edge kind
    rejected: Counter = field(default_factory=Counter)  # by reason
    duplicates: int = 0
    conflicts: int = 0  # same key, other values: the first one is kept
    optimizer_restarts: int = 0
    headings: int = 0  # compass headings in the graph
    revisions: int = 0  # peers' newer means of edges in the graph, put in their place
    anchors: int = 0  # peers' anchors put in the graph (each replacing any older one)
    updates: int = 0  # iSAM2 updates
    reeliminated: int = 0  # variables those updates re-eliminated (what they cost)


class PoseGraph:
    """The joint graph of one agent (pure: no I/O)."""

    def __init__(
        self,
        *,
        gate_chi2: float = CHI2_3DOF_999,
        robust_k: float = ROBUST_K,
        prior_sigmas: tuple[float, float, float] = PRIOR_SIGMAS,
        min_sigmas: tuple[float, float, float] = MIN_SIGMAS,
    ) -> None:
        self.gate_chi2 = gate_chi2
        self.robust_k = robust_k
        self.prior_sigmas = prior_sigmas
        self.min_variances = np.square(min_sigmas)
        self.priors: dict[VertexRef, tuple[float, float, float]] = {}
        self.accepted: dict[tuple[VertexRef, VertexRef], Edge] = {}
        self.rejected: dict[tuple[VertexRef, VertexRef], str] = {}
        self.pending: dict[tuple[VertexRef, VertexRef], Edge] = {}
        self.counters = GraphCounters()
        self._new_priors: list[VertexRef] = []
        # a vertex's newest heading (theta, sigma), waiting for the vertex to be placed
        self._headings: dict[VertexRef, tuple[float, float]] = {}
        # the newest anchor of each vertex: waiting for the next update, and in the graph
        self._anchors_waiting: dict[VertexRef, gtsam.NonlinearFactor] = {}
        self._anchors: dict[VertexRef, gtsam.NonlinearFactor] = {}
        self._revisions_waiting: dict[tuple[VertexRef, VertexRef], Edge] = {}
        # the sender's step of the newest anchor (by vertex) or revision (by edge key)
        self._newest: dict[VertexRef | tuple[VertexRef, VertexRef], int] = {}
        # a same-robot edge's factor by its key: its index in ``_factors``, for a revision
        # (a peer's newer mean of an edge it told, ``revise_edge``) to replace it; and the
        # index among iSAM2's factors of such an edge's factor or an anchor's
        self._factor_index: dict[tuple[VertexRef, VertexRef], int] = {}
        self._isam_index: dict[VertexRef | tuple[VertexRef, VertexRef], int] = {}
        self._isam = gtsam.ISAM2()
        self._factors = gtsam.NonlinearFactorGraph()  # every factor given to iSAM2
        self._initial: dict[VertexRef, gtsam.Pose2] = {}  # first estimate of every vertex
        self._marginals: dict[VertexRef, np.ndarray] = {}  # at insertion (conservative)
        self._estimate = EstimateTable()
        # placed since the last solve: their factors, first poses, edges and vertices
        self._staged_factors = gtsam.NonlinearFactorGraph()
        self._staged_values = gtsam.Values()
        self._staged_edges: list[Edge] = []
        self._staged_refs: list[VertexRef] = []
        self._staged_keys: list[tuple[VertexRef, VertexRef] | None] = []  # per staged factor

    # --- insertion ------------------------------------------------------------------

    def set_prior(self, ref: VertexRef, pose_xyt: tuple[float, float, float]) -> bool:
        """Place ``ref`` at a known pose (a robot's start); False if it was already set."""
        if ref in self.priors:
            self.counters.duplicates += 1
            return False
        self.priors[ref] = tuple(float(v) for v in pose_xyt)  # type: ignore[assignment]
        self._new_priors.append(ref)
        return True

    def add_heading(self, ref: VertexRef, theta_rad: float, sigma_rad: float) -> None:
        """A measured heading of ``ref`` (a compass), with its standard deviation; it
        joins the graph once ``ref`` is placed."""
        self._headings[ref] = (float(theta_rad), float(sigma_rad))

    def set_anchor(
        self,
        ref: VertexRef,
        pose_xyt: tuple[float, float, float],
        covariance: np.ndarray,
        made_step: int,
    ) -> bool:
        """The owner's estimate of ``ref`` as of its step ``made_step``, in place of any
        older anchor of ``ref`` from the next update on; False (nothing changes) if one as
        new or newer is held."""
        if not self._newer(ref, made_step):
            return False
        noise_cov = self.noise_covariance(np.asarray(covariance, dtype=np.float64))
        noise = gtsam.noiseModel.Gaussian.Covariance(ANCHOR_INFLATION * noise_cov)
        self._anchors_waiting[ref] = gtsam.PriorFactorPose2(ref.key, gtsam.Pose2(*pose_xyt), noise)
        return True

    def revise_edge(self, edge: Edge, made_step: int) -> bool:
        """A newer mean of an edge its sender told before (as of the sender's step
        ``made_step``): it takes the place of the edge held, from the next update on (an
        edge not held yet is added as it is). False if a revision as new or newer came."""
        key = edge.key
        if not self._newer(key, made_step):
            return False
        if key in self.rejected:
            return False
        if key in self.pending:
            self.pending[key] = edge
        elif key in self.accepted or any(e.key == key for e in self._staged_edges):
            self._revisions_waiting[key] = edge
        else:
            self.pending[key] = edge
        return True

    def _newer(self, key: VertexRef | tuple[VertexRef, VertexRef], made_step: int) -> bool:
        """Whether ``made_step`` is newer than the anchor or revision of ``key`` held (it
        is noted if so; a repeat counts as a duplicate)."""
        if made_step <= self._newest.get(key, -1):
            self.counters.duplicates += 1
            return False
        self._newest[key] = int(made_step)
        return True

    def add_edge(self, edge: Edge) -> bool:
        """Queue ``edge`` for the next ``optimize``; False if its key is already known."""
        known = self.accepted.get(edge.key) or self.pending.get(edge.key)
        if known is not None or edge.key in self.rejected:
            if known is not None and not known.same_as(edge):
                self.counters.conflicts += 1
            else:
                self.counters.duplicates += 1
            return False
        self.pending[edge.key] = edge
        return True

    def reject(self, edge: Edge, reason: str) -> None:
        """Record an edge refused before it reached the graph (e.g. an untrusted match)."""
        self.rejected.setdefault(edge.key, reason)
        self.counters.rejected[reason] += 1

    # --- queries --------------------------------------------------------------------

    def has_vertex(self, ref: VertexRef) -> bool:
        return ref in self._estimate

    def estimate(self, ref: VertexRef) -> np.ndarray | None:
        """(x_px, y_px, theta_rad) of ``ref``, or None if it is not placed yet."""
        return self._estimate.get(ref)

    def vertices(self) -> list[VertexRef]:
        return self._estimate.refs()

    def positions(self, robot: int) -> tuple[list[int], np.ndarray]:
        """Indices and (n, 2) estimated positions of ``robot``'s placed vertices."""
        return self._estimate.positions(robot)

    def poses(self, robot: int) -> tuple[list[int], np.ndarray]:
        """Indices and (n, 3) estimated poses of ``robot``'s placed vertices."""
        return self._estimate.poses(robot)

    # --- optimization ---------------------------------------------------------------

    def optimize(self, *, gate: bool = True) -> list[Edge]:
        """Place what can be placed, gate, and solve. Returns the edges accepted in this
        call. ``gate`` False: the new vertices are placed but nothing is solved, and loop
        and inter-robot edges wait for the next call, which gates them against those
        vertices and solves once for both (one iSAM2 update a step, where a solve to place
        the vertices and another to gate cost two). The edges placed then are returned
        then; should that solve fail they are counted unsolvable with the rest."""
        factors, values, placed, to_gate, keys = self._place()
        self._staged_keys += keys
        self._staged_factors.push_back(factors)
        self._staged_values.insert(values)
        self._staged_edges += placed
        if not gate:
            for edge in to_gate:
                self.pending[edge.key] = edge
            return placed
        gated_factors = gtsam.NonlinearFactorGraph()
        gated: list[Edge] = []
        for edge in to_gate:
            noise_cov = self.noise_covariance(edge.covariance)  # once for the gate and factor
            reason = self._gate(edge, noise_cov)
            if reason:
                self.rejected[edge.key] = reason
                self.counters.rejected[reason] += 1
            else:
                gated_factors.add(self._factor(edge, noise_cov=noise_cov))
                gated.append(edge)
        solved = self._solve(gated_factors, gated)
        for edge in solved:
            self.accepted[edge.key] = edge
            self.counters.accepted[edge.kind] += 1
        return [edge for edge in placed + gated if edge in solved]

    def _solve(self, gated_factors: gtsam.NonlinearFactorGraph, gated: list[Edge]) -> list[Edge]:
        """One update with what was placed since the last and the gated edges; the edges
        it took (if the gated edges leave the system unsolvable, without them)."""
        factors, values = self._staged_factors, self._staged_values
        edges, refs, keys = self._staged_edges, self._staged_refs, self._staged_keys
        self._staged_factors, self._staged_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self._staged_edges, self._staged_refs, self._staged_keys = [], [], []
        everything = gtsam.NonlinearFactorGraph(factors)
        everything.push_back(gated_factors)
        every_key = keys + [_revisable_key(edge) for edge in gated]
        anything = everything.size() or self._anchors_placed() or self._revisions_placed()
        if not anything or self._update(everything, values, every_key):
            self._solved_marginals(refs)
            return edges + gated
        if gated_factors.size() and factors.size():
            # placed again, for a solve without the gated
            self._estimate.add(refs, [self._initial_xyt(ref) for ref in refs])
            if self._update(factors, values, keys):
                self._solved_marginals(refs)
                self._unsolvable(gated)
                return edges
        self._unsolvable(edges + gated)
        for ref in refs:  # unplaced again
            self._initial.pop(ref, None)
            self._marginals.pop(ref, None)
        return []

    def _unsolvable(self, edges: list[Edge]) -> None:
        """``edges`` left the system unsolvable even by a batch solve: they are rejected
        (and their new vertices stay unplaced) rather than ending the agent."""
        for edge in edges:
            self.rejected[edge.key] = "unsolvable"
            self.counters.rejected["unsolvable"] += 1

    def _place(
        self,
    ) -> tuple[
        gtsam.NonlinearFactorGraph,
        gtsam.Values,
        list[Edge],
        list[Edge],
        list[tuple[VertexRef, VertexRef] | None],
    ]:
        """Priors, tree edges and consecutive edges into factors (and the edge key of each
        factor a revision may replace, else None); gated edges set aside."""
        factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        keys: list[tuple[VertexRef, VertexRef] | None] = []
        placed: set[VertexRef] = set()  # in this call, not yet in the estimate
        first_new = len(self._staged_refs)  # this call's vertices follow

        def known(ref: VertexRef) -> bool:
            return ref in self._estimate or ref in placed

        def place(ref: VertexRef, pose: gtsam.Pose2, marginal: np.ndarray) -> None:
            placed.add(ref)
            self._initial[ref] = pose
            self._marginals[ref] = marginal
            self._staged_refs.append(ref)
            values.insert(ref.key, pose)

        for ref in self._new_priors:
            pose = gtsam.Pose2(*self.priors[ref])
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(self.prior_sigmas))
            factors.add(gtsam.PriorFactorPose2(ref.key, pose, noise))
            keys.append(None)
            if not known(ref):
                place(ref, pose, np.diag(np.square(self.prior_sigmas)))
        self._new_priors.clear()

        accepted: list[Edge] = []
        to_gate: list[Edge] = []
        progress = True
        while progress:  # a placed vertex may release edges that waited for it
            progress = False
            for key in sorted(self.pending):
                edge = self.pending[key]
                a, b = edge.from_ref, edge.to_ref
                a_known, b_known = known(a), known(b)
                noise_cov = None
                if a_known and b_known:
                    if edge.gated:
                        to_gate.append(edge)
                        del self.pending[key]
                        continue
                elif a.robot == b.robot and (a_known or b_known):
                    noise_cov = self.noise_covariance(edge.covariance)
                    rel = gtsam.Pose2(*edge.measurement)
                    if a_known:
                        parent, child, step, step_cov = a, b, rel, noise_cov
                    else:  # placed backwards: the inverse edge, its covariance carried over
                        forward = rel.AdjointMap()
                        parent, child, step = b, a, rel.inverse()
                        step_cov = forward @ noise_cov @ forward.T
                    pose = self._pose_of(parent).compose(step)
                    place(child, pose, self._carried(parent, step, step_cov))
                else:
                    continue
                factors.add(self._factor(edge, noise_cov=noise_cov))
                keys.append(_revisable_key(edge))
                accepted.append(edge)
                del self.pending[key]
                progress = True
        waiting = {}
        for ref, (theta, sigma) in self._headings.items():
            if not known(ref):
                waiting[ref] = (theta, sigma)
                continue
            noise = gtsam.noiseModel.Diagonal.Sigmas(
                np.array([HEADING_ONLY_PX, HEADING_ONLY_PX, sigma])
            )
            pose = self._pose_of(ref)
            factors.add(
                gtsam.PriorFactorPose2(ref.key, gtsam.Pose2(pose.x(), pose.y(), theta), noise)
            )
            keys.append(None)
            self.counters.headings += 1
        self._headings = waiting
        new = self._staged_refs[first_new:]
        self._estimate.add(new, [self._initial_xyt(ref) for ref in new])
        return factors, values, accepted, to_gate, keys

    def _solved_marginals(self, refs: list[VertexRef]) -> None:
        """The marginals of the vertices a solve placed, from iSAM2 right after it, in place
        of those carried: in one joint read, as the update ordered them all last (the top of
        its tree, ``_new_on_top``); read one at a time each re-eliminated that top clique."""
        if len(refs) > 1:
            try:
                joint = self._isam.jointMarginalCovariance([ref.key for ref in refs])
            except RuntimeError:
                pass  # one at a time, each with its own fallback
            else:
                for ref in refs:
                    self._marginals[ref] = np.asarray(joint.at(ref.key, ref.key))
                return
        for ref in refs:
            self._marginals[ref] = self._marginal(ref)

    def _carried(self, parent: VertexRef, step: gtsam.Pose2, step_cov: np.ndarray) -> np.ndarray:
        """The marginal of ``parent`` composed with ``step`` (of covariance ``step_cov``),
        from the parent's as stored after the solve that placed it: for each robot's last
        vertex (what a step places from) that is the last solve, so the marginal now.
        iSAM2 is not asked: the parents are no longer at the top of its tree, and asking
        cost a quarter of a 16-robot agent's step."""
        adj = step.inverse().AdjointMap()
        carried = adj @ self._marginals[parent] @ adj.T + step_cov
        return 0.5 * (carried + carried.T)

    def _pose_of(self, ref: VertexRef) -> gtsam.Pose2:
        if ref in self._estimate:
            return gtsam.Pose2(*self._estimate.get(ref))
        return self._initial[ref]

    def noise_covariance(self, covariance: np.ndarray) -> np.ndarray:
        """The covariance the optimizer uses for an edge: symmetric, with the noise floor."""
        cov = 0.5 * (covariance + covariance.T)
        w, vec = np.linalg.eigh(cov)
        # floor the spread: numerical safety for iSAM2, and no edge is better than this
        w = np.maximum(w, self.min_variances.min())
        cov = (vec * w) @ vec.T
        cov[np.diag_indices(3)] = np.maximum(np.diag(cov), self.min_variances)
        return cov

    def _factor(
        self, edge: Edge, robust: bool | None = None, noise_cov: np.ndarray | None = None
    ) -> gtsam.NonlinearFactor:
        if noise_cov is None:
            noise_cov = self.noise_covariance(edge.covariance)
        noise = gtsam.noiseModel.Gaussian.Covariance(noise_cov)
        if edge.gated if robust is None else robust:
            kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(self.robust_k)
            noise = gtsam.noiseModel.Robust.Create(kernel, noise)
        return gtsam.BetweenFactorPose2(
            edge.from_ref.key,
            edge.to_ref.key,
            gtsam.Pose2(*edge.measurement),
            noise,
        )

    def _gate(self, edge: Edge, noise_cov: np.ndarray) -> str:
        """'' if ``edge`` (of optimizer covariance ``noise_cov``) agrees with the current
        estimate, else the reason to reject it."""
        pose_a, pose_b = self._pose_of(edge.from_ref), self._pose_of(edge.to_ref)
        predicted = pose_a.between(pose_b)
        error = gtsam.Pose2.Logmap(gtsam.Pose2(*edge.measurement).between(predicted))
        # Spread of the predicted relative pose from the vertices' marginals (taken when each
        # was placed, so no smaller than now; their correlation is ignored: a looser gate).
        adj = predicted.inverse().AdjointMap()
        spread = adj @ self._marginals[edge.from_ref] @ adj.T + self._marginals[edge.to_ref]
        innovation = noise_cov + spread
        d2 = float(error @ np.linalg.solve(innovation, error))
        return "" if d2 <= self.gate_chi2 else "mahalanobis"

    def _anchors_placed(self) -> list[VertexRef]:
        """The waiting anchors whose vertices are placed (the next update takes them)."""
        return [ref for ref in self._anchors_waiting if ref in self._estimate]

    def _revisions_placed(self) -> list[tuple[VertexRef, VertexRef]]:
        """The waiting revisions whose edges have a factor in iSAM2 (to replace)."""
        return [key for key in self._revisions_waiting if key in self._isam_index]

    def _update(
        self,
        factors: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        keys: list[tuple[VertexRef, VertexRef] | None],
    ) -> bool:
        """Add ``factors`` (the edge key of each in ``keys``, None where no revision can
        replace it; and the new vertices' ``values``), the anchors that can be placed and
        the revisions in place of the factors they revise, and solve; False if even a batch
        solve fails, the factors then taken out again (anchors and revisions stay: they
        cannot make the system unsolvable)."""
        before = self._factors.size()
        for i in range(factors.size()):
            self._factors.add(factors.at(i))
        for i, key in enumerate(keys):
            if key is not None:
                self._factor_index[key] = before + i
        params = _new_on_top(values)
        anchored, revised = self._anchors_placed(), self._revisions_placed()
        replaced = [*anchored, *revised]  # in this order after ``factors``
        if replaced:
            factors = gtsam.NonlinearFactorGraph(factors)
            for ref in anchored:
                self._anchors[ref] = self._anchors_waiting.pop(ref)
                factors.add(self._anchors[ref])
            for key in revised:
                edge = self._revisions_waiting.pop(key)
                factor = self._factor(edge)
                self._factors.replace(self._factor_index[key], factor)
                self.accepted[key] = edge
                factors.add(factor)
            self.counters.anchors += len(anchored)
            self.counters.revisions += len(revised)
            held = [k for k in replaced if k in self._isam_index]
            params.removeFactorIndices = [self._isam_index.pop(k) for k in held]
        try:
            result = self._isam.update(factors, values, params)
            self.counters.updates += 1
            self.counters.reeliminated += result.getVariablesReeliminated()
            new = list(result.getNewFactorsIndices())
            for key, slot in zip([*keys, *replaced], new, strict=True):
                if key is not None:
                    self._isam_index[key] = slot
        except RuntimeError:
            try:
                self._restart()
            except RuntimeError:
                self._estimate.drop_unsolved()
                self._keep_factors(before)
                return False
        # poses are read from iSAM2 when asked for, not all of them after every update
        self._estimate.stale(self._read_pose, self._isam.calculateEstimate, "solve")
        return True

    def _keep_factors(self, count: int) -> None:
        """Back to the first ``count`` factors, with a fresh iSAM2 from the estimate."""
        kept = gtsam.NonlinearFactorGraph()
        for i in range(count):
            kept.add(self._factors.at(i))
        self._factors = kept
        self._factor_index = {k: i for k, i in self._factor_index.items() if i < count}
        self._isam = _robust_isam2()
        self._isam.update(self._with_anchors(renumber=True), self._estimate_values(held=True))
        self._estimate.stale(self._read_pose, self._isam.calculateEstimate)

    def _with_anchors(self, *, renumber: bool = False) -> gtsam.NonlinearFactorGraph:
        """Every factor and then every anchor in the graph, for a batch solve or (with
        ``renumber``) a fresh iSAM2, whose factor indices the anchors' slots then are."""
        everything = gtsam.NonlinearFactorGraph(self._factors)
        if renumber:
            self._isam_index = dict(self._factor_index)
        for slot, (ref, factor) in enumerate(self._anchors.items(), self._factors.size()):
            everything.add(factor)
            if renumber:
                self._isam_index[ref] = slot
        return everything

    def _marginal(self, ref: VertexRef) -> np.ndarray:
        try:
            return np.asarray(self._isam.marginalCovariance(ref.key))
        except RuntimeError:
            return np.diag([1e6, 1e6, 10.0])  # unknown: accept anything the kernel can take

    def _restart(self) -> None:
        """Batch solve of every factor so far, then a fresh iSAM2 from the solution."""
        self.counters.optimizer_restarts += 1
        held = self._estimate.held()  # the failed iSAM2 cannot be read any more
        initial = gtsam.Values()
        for ref, pose in self._initial.items():
            initial.insert(ref.key, gtsam.Pose2(*held[ref]) if ref in held else pose)
        everything = self._with_anchors(renumber=True)
        params = gtsam.LevenbergMarquardtParams()
        solution = gtsam.LevenbergMarquardtOptimizer(everything, initial, params).optimize()
        self._isam = _robust_isam2()
        self._isam.update(everything, solution)

    def _initial_xyt(self, ref: VertexRef) -> tuple[float, float, float]:
        pose = self._initial[ref]
        return (pose.x(), pose.y(), pose.theta())

    def _read_pose(self, key: int) -> tuple[float, float, float]:
        pose = self._isam.calculateEstimatePose2(key)
        return (pose.x(), pose.y(), pose.theta())

    def _estimate_values(self, *, held: bool = False) -> gtsam.Values:
        """The current estimate as gtsam Values (``held``: as the table holds it, without
        reading iSAM2)."""
        values = gtsam.Values()
        poses = self._estimate.held() if held else self._estimate.as_dict()
        for ref, xyt in poses.items():
            values.insert(ref.key, gtsam.Pose2(*xyt))
        return values

    def _store(self, estimate: gtsam.Values) -> None:
        self._estimate.set_from_values(estimate)

    def covariance(self, ref: VertexRef) -> np.ndarray | None:
        """The current marginal covariance of ``ref`` (x, y, theta in its own frame, as
        gtsam gives it), or None if it is not placed (for the exchange strategy)."""
        if ref not in self._estimate:
            return None
        if not self._estimate.solved(ref) or self._isam is None:
            return self._marginals.get(ref)
        try:
            return np.asarray(self._isam.marginalCovariance(ref.key))
        except RuntimeError:
            return self._marginals.get(ref)

    def final_estimate(self, *, release_solver: bool = False) -> dict[VertexRef, np.ndarray]:
        """A batch Levenberg-Marquardt solve from the current estimate (for the outputs:
        a converged answer that does not depend on the order the edges came in).
        ``release_solver``: iSAM2 goes before the solve, whose scratch memory then takes its
        place instead of adding to it; the graph is for reading only after that (its
        estimate, and each vertex's marginal as stored)."""
        if not len(self._estimate):
            return {}
        if self._staged_refs or self.pending:
            self.optimize()  # what waits to be solved or gated (``solve_every``)
        initial = self._estimate_values()
        if release_solver:
            self._estimate.detach()
            self._isam = None
        params = gtsam.LevenbergMarquardtParams()
        params.setRelativeErrorTol(1e-10)
        params.setAbsoluteErrorTol(1e-10)
        try:
            everything = self._with_anchors()
            solution = gtsam.LevenbergMarquardtOptimizer(everything, initial, params).optimize()
        except RuntimeError:
            return self._estimate.as_dict()
        self._store(solution)
        return self._estimate.as_dict()


def _revisable_key(edge: Edge) -> tuple[VertexRef, VertexRef] | None:
    """The key of an edge a revision may replace (one robot's: its sender's), else None."""
    return edge.key if edge.from_ref.robot == edge.to_ref.robot else None


def _new_on_top(values: gtsam.Values) -> gtsam.ISAM2UpdateParams:
    """An update's parameters that order only its new vertices last (the top of the tree),
    not every vertex its factors touch, as iSAM2 does by default: with a step's loop and
    inter-robot edges the old vertices they reach made the top clique several times larger,
    and reading each new vertex's marginal from it cost a sixth of a 16-robot agent's step.
    The solution is the same; only the elimination order changes."""
    params = gtsam.ISAM2UpdateParams()
    if values.size():
        constrained = gtsam.KeyGroupMap()
        for key in values.keys():  # noqa: SIM118 (gtsam Values: no iteration)
            constrained.insert2(key, 1)
        params.constrainedKeys = constrained
    return params


def _robust_isam2() -> gtsam.ISAM2:
    """An iSAM2 that factorizes by QR: slower than Cholesky, but it solves the poorly
    conditioned systems (a weak bridge across a gap, then loops beyond it) that Cholesky
    calls indeterminate; the fallback once the default iSAM2 has failed."""
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    return gtsam.ISAM2(params)
