"""The agent's step with a fake registration from truth poses: exchange between two agents,
inter-robot edges, order-free Updates, ``none`` silence, bad frames and bad messages."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest

from uwmap.common.errors import WireError
from uwmap.common.vertex import VertexRef
from uwmap.common.wire import Envelope
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.messages import UpdateMessage
from uwmap.robot_agent.registration import Registration
from uwmap.robot_agent.strategy import NearestToPeer, NoExchange

FRAME = (128, 128)


class FakeWorld:
    """Frames are constant images whose grey level names a truth pose (it survives JPEG);
    registration is the exact relative pose when the footprints overlap."""

    def __init__(self) -> None:
        self.poses: list[tuple[float, float, float]] = []
        self.bad: set[tuple[int, int]] = set()  # (reference id, moving id) that fail

    def frame(self, pose: tuple[float, float, float]) -> np.ndarray:
        self.poses.append(pose)
        assert len(self.poses) < 256
        return np.full(FRAME, len(self.poses) - 1, dtype=np.uint8)

    def prepare(self, image: np.ndarray) -> int:
        return int(round(float(image.mean())))

    def register(
        self,
        ref_id: int,
        mov_id: int,
        guess: object = None,
        min_ncc: object = None,
        search: bool = True,
        every_rotation: bool = True,
    ) -> Registration:
        a, b = gtsam.Pose2(*self.poses[ref_id]), gtsam.Pose2(*self.poses[mov_id])
        rel = a.between(b)
        trusted = math.hypot(rel.x(), rel.y()) < 100.0 and (ref_id, mov_id) not in self.bad
        return Registration(
            dx_px=rel.x(),
            dy_px=rel.y(),
            rotation_rad=rel.theta(),
            scale=1.0,
            covariance=np.diag([0.1, 0.1, 1e-4, 1e-4]),
            quality=1.0 if trusted else 0.1,
            trusted=trusted,
            reason="" if trusted else "fake",
        )


def make_agent(
    world: FakeWorld,
    robot: int,
    start: tuple[float, float, float],
    strategy: object | None = None,
    **options: object,
) -> RobotAgent:
    return RobotAgent(
        robot,
        robot_ids=[1, 2, 3],
        start_pose=start,
        scales={1: 1.0, 2: 1.0, 3: 1.0},
        frame_shape=FRAME,
        strategy=strategy or NearestToPeer(128.0),
        default_capacity_bytes_per_step=600.0,
        prepare=world.prepare,
        register=world.register,
        **options,  # type: ignore[arg-type]
    )


def line(x0: float, y0: float, dx: float, dy: float, n: int) -> list[tuple[float, float, float]]:
    heading = math.atan2(dy, dx)
    return [(x0 + i * dx, y0 + i * dy, heading) for i in range(n)]


def two_robot_run(
    steps: int = 14, paths: dict | None = None, **options: object
) -> tuple[FakeWorld, RobotAgent, RobotAgent, list[Envelope]]:
    """Robot 1 flies east along y = 300, robot 2 south across it at x = 400 (or ``paths``);
    they exchange directly (no link limits); every envelope addressed to robot 3 is
    returned. ``options`` go to both agents."""
    world = FakeWorld()
    paths = paths or {1: line(100, 300, 30, 0, steps), 2: line(400, 100, 0, 30, steps)}
    agents = {r: make_agent(world, r, paths[r][0], **options) for r in (1, 2)}
    frames = {r: [world.frame(p) for p in paths[r]] for r in (1, 2)}
    inbox: dict[int, list[bytes]] = {1: [], 2: [], 3: []}
    to_three: list[Envelope] = []
    for k in range(steps):
        out = []
        for r, agent in agents.items():
            received, inbox[r] = inbox[r], []
            out += agent.step(k, frame=(k, float(k), frames[r][k]), received=received, backlog=None)
        for envelope in out:
            inbox[envelope.dst].append(envelope.encode())
            if envelope.dst == 3:
                to_three.append(envelope)
    return world, agents[1], agents[2], to_three


def test_two_agents_exchange_images_and_make_inter_robot_edges():
    _, a1, a2, _ = two_robot_run()
    for agent in (a1, a2):
        c = agent.state.counters
        assert agent.state.outbox.counters.images_sent > 0
        assert c.images_received > 0 and c.images_useful > 0
        assert c.found_edges["inter_robot"] > 0
        assert c.bad_messages == {}
        # each holds the other's trajectory, placed by its Start and Updates
        peer = 2 if agent.state.robot == 1 else 1
        assert agent.state.graph.has_vertex(VertexRef(peer, 12))
    # the edges found by one are in the other's graph
    assert any(
        e.kind == "inter_robot" and e.from_ref.robot == 2 for e in a1.state.graph.accepted.values()
    )
    # and each knows its peer has most of them (the last steps' acks are still on their
    # way); robot 3 of the mission never answers, so it confirmed none
    for agent in (a1, a2):
        held = agent.graph_holdings()
        peer = "2" if agent.state.robot == 1 else "1"
        confirmed = held["edges_confirmed_by"][peer]
        assert held["edges_created"] // 2 < confirmed < held["edges_created"]
        assert held["edges_confirmed_by"]["3"] == 0


def test_updates_are_idempotent_and_order_free():
    world, _, _, to_three = two_robot_run()
    results = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        messages = [e.encode() for e in to_three]
        messages += [messages[i] for i in rng.integers(0, len(messages), 20)]  # repeats
        order = rng.permutation(len(messages))
        agent = make_agent(world, 3, (0.0, 0.0, 0.0))
        for k, chunk in enumerate(np.array_split(order, 7)):
            agent.step(k, frame=None, received=[messages[i] for i in chunk], backlog=None)
        graph = agent.state.graph
        assert not graph.pending and graph.counters.rejected == {}
        results.append((sorted(graph.accepted), graph.final_estimate()))
    for keys, estimate in results[1:]:
        assert keys == results[0][0]
        assert sorted(estimate) == sorted(results[0][1])
        for ref in estimate:
            assert estimate[ref] == pytest.approx(results[0][1][ref], abs=1e-6)


def test_none_sends_nothing_at_all():
    world = FakeWorld()
    agent = make_agent(world, 1, (100.0, 100.0, 0.0), strategy=NoExchange())
    for k, pose in enumerate(line(100, 100, 30, 0, 8)):
        assert (
            agent.step(k, frame=(k, float(k), world.frame(pose)), received=[], backlog=None) == []
        )
    assert agent.state.outbox.counters.bytes_sent == 0
    assert agent.state.counters.found_edges["incremental"] == 7


@pytest.mark.parametrize("bad_pairs, kind", [({(4, 5)}, "skip"), ({(4, 5), (3, 5)}, "bridge")])
def test_a_bad_consecutive_registration_does_not_break_the_chain(bad_pairs, kind):
    world = FakeWorld()
    world.bad = bad_pairs  # frame ids = vertex indices here
    path = line(100, 100, 30, 0, 10)
    agent = make_agent(world, 1, path[0], strategy=NoExchange())
    for k, pose in enumerate(path):
        agent.step(k, frame=(k, float(k), world.frame(pose)), received=[], backlog=None)
    graph = agent.state.graph
    assert graph.counters.rejected["untrusted"] == len(bad_pairs)
    assert graph.counters.accepted[kind] == 1
    error = max(
        np.hypot(*(graph.estimate(VertexRef(1, v))[:2] - np.array(path[v][:2]))) for v in range(10)
    )
    assert error < 1e-3  # constant velocity bridges this straight path exactly


def _turning_path(turns: list[float]) -> list[tuple[float, float, float]]:
    pose, path = gtsam.Pose2(100, 100, 0.0), []
    for turn in turns:
        path.append((pose.x(), pose.y(), pose.theta()))
        pose = pose.compose(gtsam.Pose2(30.0, 0.0, turn))
    return path


def _fly(world: FakeWorld, path: list[tuple[float, float, float]]) -> RobotAgent:
    agent = make_agent(world, 1, path[0], strategy=NoExchange())
    for k, truth in enumerate(path):
        agent.step(k, frame=(k, float(k), world.frame(truth)), received=[], backlog=None)
    return agent


def _worst_error(agent: RobotAgent, path: list[tuple[float, float, float]]) -> float:
    """The worst position error of the robot's own chain in its own map."""
    graph = agent.state.graph
    return max(
        float(np.hypot(*(graph.estimate(VertexRef(1, v))[:2] - np.array(path[v][:2]))))
        for v in range(len(path))
    )


class CornerWorld(FakeWorld):
    """Registration converges only from a rotation guess near the answer, as a polish
    started from a wrong turn may not; from elsewhere it keeps the (right) answer untrusted."""

    def register(self, ref_id, mov_id, guess=None, min_ncc=None, search=True, every_rotation=True):
        reg = super().register(ref_id, mov_id)
        if guess is None or abs(guess[0] - reg.rotation_rad) > 0.05:
            return dataclasses.replace(
                reg, trusted=False, reason="refinement did not converge", quality=0.98
            )
        return reg


def test_a_corner_the_turn_guess_misses_is_registered_not_bridged():
    world = CornerWorld()
    # the last turn is a bad guess at every change of turn
    path = _turning_path([0.0] * 5 + [0.45, 0.45, 0.0, 0.0, 0.0, -0.3, 0.0])
    agent = _fly(world, path)
    counters = agent.state.frontend.counters
    assert counters.bridge_edges == 0 and counters.skip_edges == 0
    assert counters.polished_again >= 4  # the first pair (no guess) and each change of turn
    error = _worst_error(agent, path)
    assert error < 1e-3


class SoftTextureWorld(FakeWorld):
    """On ``soft`` pairs registration succeeds only from a turn guess within 0.02 rad of
    the answer, the search finding nothing; ``false_at`` pairs register, from any guess, to
    a trusted answer well away from the truth (an alias) from a guess polished alone."""

    def __init__(self) -> None:
        super().__init__()
        self.soft: set[tuple[int, int]] = set()
        self.false_at: set[tuple[int, int]] = set()

    def register(self, ref_id, mov_id, guess=None, min_ncc=None, search=True, every_rotation=True):
        reg = super().register(ref_id, mov_id)
        if (ref_id, mov_id) in self.false_at and not search:
            return dataclasses.replace(reg, dx_px=reg.dx_px - 25.0)
        soft = (ref_id, mov_id) in self.soft or not search
        if soft and (guess is None or abs(guess[0] - reg.rotation_rad) > 0.02):
            return dataclasses.replace(reg, trusted=False, reason="ncc 0.20 < 0.73", quality=0.2)
        return reg


def test_a_turn_whose_rate_changes_is_found_near_the_last_turn():
    world = SoftTextureWorld()
    path = _turning_path([0.0, 0.2, 0.2, 0.32, 0.32, 0.0])
    world.soft = {(3, 4), (2, 4)}  # from 0.2 to 0.32 rad a step on soft sand
    agent = _fly(world, path)
    counters = agent.state.frontend.counters
    assert counters.turn_sweep_edges == 1 and counters.bridge_edges == 0
    error = _worst_error(agent, path)
    assert error < 1e-3


def test_a_sweep_answer_away_from_the_motion_is_refused():
    world = SoftTextureWorld()
    path = _turning_path([0.0, 0.2, 0.2, 0.32, 0.32])
    world.soft = {(3, 4), (2, 4)}
    world.false_at = {(3, 4)}  # the sweep would find one, 25 px off where the motion says
    counters = _fly(world, path).state.frontend.counters
    assert counters.turn_sweep_edges == 0 and counters.bridge_edges == 1


class NeverConvergesWorld(FakeWorld):
    """One consecutive pair keeps its (right) answer unconverged whatever the start."""

    def register(self, ref_id, mov_id, guess=None, min_ncc=None, search=True, every_rotation=True):
        reg = super().register(ref_id, mov_id)
        if (ref_id, mov_id) == (4, 5):
            return dataclasses.replace(
                reg, trusted=False, reason="refinement did not converge", quality=0.98
            )
        return reg


def test_a_bridge_carries_a_well_correlated_unconverged_fit_not_the_last_motion():
    world = NeverConvergesWorld()
    world.bad = {(3, 5)}  # no skip either
    path = _turning_path([0.0] * 4 + [0.4, 0.0, 0.0, 0.0])  # 4 -> 5 turns, 3 -> 4 did not
    agent = _fly(world, path)
    counters = agent.state.frontend.counters
    assert counters.bridge_edges == 1 and counters.unconverged_bridges == 1
    error = _worst_error(agent, path)
    assert error < 1e-3  # the last motion, carried on, misses the turn and all after it


def _robot_1_of_two(
    world: FakeWorld, path: list[tuple[float, float, float]], capacity: float, **options: object
) -> RobotAgent:
    """Robot 1 of a team of two, flying ``path``, on a link of ``capacity`` bytes a step."""
    return RobotAgent(
        1,
        robot_ids=[1, 2],
        start_pose=path[0],
        scales={1: 1.0, 2: 1.0},
        frame_shape=FRAME,
        strategy=NearestToPeer(128.0),
        default_capacity_bytes_per_step=capacity,
        prepare=world.prepare,
        register=world.register,
        **options,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("capacity", [600.0, 3.0])  # every vertex told, or a few
def test_a_peer_is_told_compass_headings_only_of_vertices_it_can_place(capacity):
    from uwmap.robot_agent.agent import COMPASS_EVERY
    from uwmap.robot_agent.messages import HeadingMessage

    world = FakeWorld()
    path = line(100, 100, 30, 0, 40)
    agent = _robot_1_of_two(world, path, capacity, compass_sigma_rad=0.035)
    told: list[int] = []
    queue_graph = agent.state.outbox.queue_graph

    def spy(message, peers=None, facts=()):
        decoded = agent.codec.decode(message)
        if isinstance(decoded, HeadingMessage):
            assert list(peers) == [2]  # one peer's own keys
            told.append(decoded.ref.vertex)
        return queue_graph(message, peers, facts=facts)

    agent.state.outbox.queue_graph = spy
    for k, pose in enumerate(path):
        frame = (k, float(k), world.frame(pose), 1.0, 0.1)
        agent.step(k, frame=frame, received=[], backlog=None)
    keys = agent.state.chains[2].keys
    assert told and set(told) <= keys  # none waits for a vertex the peer is never told
    assert all(b - a >= COMPASS_EVERY for a, b in zip(told, told[1:], strict=False))
    if capacity < 10:
        assert len(keys) < len(path) // 2  # the slow link's keys thin out


def test_bad_messages_are_counted_and_dropped():
    world = FakeWorld()
    agent = make_agent(world, 1, (100.0, 100.0, 0.0))
    good = Envelope(2, 1, 0, 0, b"\x02garbage").encode()
    received = [
        b"",
        b"\x09" * 20,
        Envelope(2, 3, 1, 0, b"\x01").encode(),
        good,
        Envelope(9, 1, 2, 0, b"\x01").encode(),
    ]
    agent.step(0, frame=(0, 0.0, world.frame((100.0, 100.0, 0.0))), received=received, backlog=None)
    bad = agent.state.counters.bad_messages
    assert sum(bad.values()) == 5
    assert bad["wrong_destination"] == 1 and bad["unknown_sender"] == 1


class MovesRecorder:
    """A Viewer that does nothing but record the tile moves it is asked for."""

    def __init__(self) -> None:
        self.moves: list[dict] = []

    def move_tiles(self, robot: int, poses: dict) -> None:
        self.moves.append(dict(poses))

    def __getattr__(self, name: str):  # every other Viewer call: ignored
        return lambda *args, **kwargs: None


def test_the_view_moves_exactly_the_tiles_whose_estimate_moved() -> None:
    from uwmap.robot_agent import view as V

    _, a1, _, _ = two_robot_run(steps=6)
    viewer = MovesRecorder()
    view = V.AgentView(viewer, a1, refresh_every=1000)  # refresh only when told
    view.after_step(0, 0.0)  # places a tile per vertex with an estimate
    assert len(view.tiles) >= 3
    view.refresh()
    assert viewer.moves == []  # nothing moved since the tiles were placed
    # As if the last logged poses were off: one by more than the tolerance, one by less.
    far, near = view.tiles[1], view.tiles[2]
    view._tile_poses[1, 0] += 2 * V.MOVE_TOLERANCE_PX
    view._tile_poses[2, 1] += 0.5 * V.MOVE_TOLERANCE_PX
    view.refresh()
    assert len(viewer.moves) == 1 and set(viewer.moves[0]) == {far}
    assert near not in viewer.moves[0]
    estimate = a1.state.graph.estimate(far)
    assert viewer.moves[0][far][:2] == pytest.approx(tuple(estimate[:2]), abs=1e-6)
    view.refresh()
    assert len(viewer.moves) == 1  # once moved, it is where its estimate is


def test_a_peer_image_near_a_start_before_the_first_frame_is_no_crash():
    # robot 2 starts late, at robot 1's path; robot 1's images of that place arrive
    # while robot 2's first vertex is placed (by its start pose) but has no frame yet
    world = FakeWorld()
    path1 = line(100, 300, 30, 0, 12)
    start2 = (190.0, 300.0, 0.0)  # on robot 1's path
    agents = {1: make_agent(world, 1, path1[0]), 2: make_agent(world, 2, start2)}
    frames1 = [world.frame(p) for p in path1]
    frames2 = [world.frame((190.0 + 30 * i, 300.0, 0.0)) for i in range(4)]
    inbox: dict[int, list[bytes]] = {1: [], 2: [], 3: []}
    for k in range(16):
        out = []
        for robot, agent in agents.items():
            received, inbox[robot] = inbox[robot], []
            if robot == 1:
                frame = (k, float(k), frames1[k]) if k < 12 else None
            else:
                frame = (k - 12, float(k), frames2[k - 12]) if k >= 12 else None
            out += agent.step(k, frame=frame, received=received, backlog=None)
        for envelope in out:
            inbox[envelope.dst].append(envelope.encode())
    late = agents[2]
    assert late.state.counters.images_received > 0
    assert late.state.frontend.counters.no_frame > 0  # the condition came, and was counted
    assert late.state.counters.found_edges["inter_robot"] > 0  # and edges formed later


@pytest.mark.parametrize("missed", [range(4, 10), range(0, 5)], ids=["cut_off", "late_start"])
def test_frames_after_a_gap_go_on_placing_the_robots_own_chain(missed):
    # the frames of ``missed`` never arrive: a process cut off from the network, or one
    # started after its robot set off; every frame that does arrive is still placed
    world = FakeWorld()
    path = line(100, 300, 20, 0, 16)
    agent = make_agent(world, 1, path[0])
    taken = [k for k in range(16) if k not in missed]
    for k in range(16):
        frame = (k, float(k), world.frame(path[k])) if k in taken else None
        agent.step(k, frame=frame, received=[], backlog=None)
    graph = agent.state.graph
    assert all(graph.has_vertex(VertexRef(1, k)) for k in taken)
    assert agent.state.frontend.counters.gap_bridges == 1
    if missed.start > 0:  # the motion before the gap carries the chain across it
        errors = [np.hypot(*(graph.estimate(VertexRef(1, k))[:2] - path[k][:2])) for k in taken]
        assert max(errors) < 20.0


def _late_start_with_a_weak_bridge(monkeypatch) -> RobotAgent:
    # a bridge far weaker than the frontend makes (1,290 px and pi rad across a late start)
    # leaves iSAM2's Cholesky system indeterminate once the chain beyond it closes a loop
    import uwmap.robot_agent.frontend as F

    monkeypatch.setattr(F, "GAP_MAX_SIGMA_PX", 1e4)
    monkeypatch.setattr(F, "GAP_ROTATION_SIGMA_RAD", math.pi)
    world = FakeWorld()
    path = line(100, 300, 3, 0, 30)
    agent = make_agent(world, 1, path[0])
    for k in range(30):
        frame = (k, float(k), world.frame(path[k])) if k >= 20 else None
        agent.step(k, frame=frame, received=[], backlog=None)  # no exception
    return agent


def test_a_system_cholesky_cannot_solve_is_solved_again_by_qr(monkeypatch):
    graph = _late_start_with_a_weak_bridge(monkeypatch).state.graph
    assert graph.counters.optimizer_restarts > 0
    assert graph.has_vertex(VertexRef(1, 29)) and not graph.counters.rejected["unsolvable"]


def test_edges_no_solver_can_take_are_rejected_not_fatal(monkeypatch):
    import uwmap.robot_agent.graph as G

    def batch_fails_too(self: G.PoseGraph) -> None:
        self.counters.optimizer_restarts += 1
        raise RuntimeError("indeterminate")

    monkeypatch.setattr(G.PoseGraph, "_restart", batch_fails_too)
    agent = _late_start_with_a_weak_bridge(monkeypatch)
    graph = agent.state.graph
    assert graph.counters.rejected["unsolvable"] > 0  # taken out again, and counted
    assert graph.has_vertex(VertexRef(1, 25))  # what came before stays


class DriftingWorld(FakeWorld):
    """Consecutive frames register with a small turn too many (odometry drifts); every
    other pair, a loop, registers exactly and corrects it."""

    def register(self, ref_id, mov_id, guess=None, min_ncc=None, search=True, every_rotation=True):
        reg = super().register(ref_id, mov_id)
        if mov_id == ref_id + 1:
            return dataclasses.replace(reg, rotation_rad=reg.rotation_rad + 0.004)
        return reg


def _two_lanes(n: int) -> list[tuple[float, float, float]]:
    """East along y = 100, then back west along y = 160: the second lane closes loops."""
    return line(100, 100, 30, 0, n) + line(100 + 30 * (n - 1), 160, -30, 0, n)


def test_a_slow_link_gets_corrections_of_what_it_holds_that_loops_moved():
    from uwmap.robot_agent.messages import AnchorMessage, RevisionMessage

    world = DriftingWorld()
    path = _two_lanes(20)
    # a few Updates a step: compositions and corrections
    agent = _robot_1_of_two(world, path, 20.0, corrections=True)
    sent: list[tuple[int, AnchorMessage | RevisionMessage]] = []
    queue_graph = agent.state.outbox.queue_graph
    chain = agent.state.chains[2]

    def spy(message, peers=None, facts=()):
        decoded = agent.codec.decode(message)
        graph = agent.state.graph
        if isinstance(decoded, AnchorMessage):  # the estimate and marginal as they are
            sent.append((agent.state.step, decoded))
            assert np.allclose(decoded.pose_xyt, graph.estimate(decoded.ref), atol=1e-3)
            assert np.allclose(decoded.covariance, graph.covariance(decoded.ref), rtol=1e-2)
        if isinstance(decoded, RevisionMessage):  # the estimate between the segment's ends
            sent.append((agent.state.step, decoded))
            update = decoded.update
            a, b = (gtsam.Pose2(*graph.estimate(r)) for r in (update.from_ref, update.to_ref))
            dx, dy, rotation, _, covariance = update.similarity()
            assert np.allclose((dx, dy, rotation), P.pose_array(a.between(b)), atol=1e-2)
            told = chain.segments[update.to_ref.vertex][2]
            assert np.allclose(covariance, told.similarity()[4], rtol=1e-2, atol=1e-9)
        return queue_graph(message, peers, facts=facts)

    agent.state.outbox.queue_graph = spy
    for k, pose in enumerate(path):
        agent.step(k, frame=(k, float(k), world.frame(pose)), received=[], backlog=None)
    assert agent.state.counters.found_edges["loop"] > 0
    counters = agent.state.counters
    assert sent and counters.anchors_sent + counters.revisions_sent == len(sent)
    for step, message in sent:
        ref = message.ref if isinstance(message, AnchorMessage) else message.update.to_ref
        assert ref.robot == 1 and ref.vertex in chain.keys and message.made_step == step
    assert all(step > 20 for step, _ in sent)  # once the second lane's loops move the first


def test_an_anchor_of_another_robots_vertex_is_refused():
    from uwmap.robot_agent.messages import AnchorMessage

    world = FakeWorld()
    agent = make_agent(world, 1, (100.0, 100.0, 0.0))
    forged = AnchorMessage(VertexRef(3, 4), 1, (0.0, 0.0, 0.0), np.eye(3))
    with pytest.raises(WireError, match="anchor of robot 3 from 2"):
        agent._handle(2, forged)
    agent._handle(3, forged)
    assert agent.state.counters.anchors_received == 1


def test_a_heading_told_pools_the_compass_readings_since_the_last_one_told():
    """One Heading in ``COMPASS_EVERY`` carries every reading since the one before: their
    mean, carried along the own chain, at the compass's deviation over root n."""
    from uwmap.robot_agent.agent import COMPASS_EVERY
    from uwmap.robot_agent.messages import HeadingMessage

    world = FakeWorld()
    path = line(100, 100, 30, 0, 31)
    sigma = 0.035
    agent = _robot_1_of_two(world, path, 600.0, compass_sigma_rad=sigma)
    told = _spy_on_messages(agent, HeadingMessage)
    for k, pose in enumerate(path):
        compass = 0.1 + (0.02 if k % 2 else -0.02)  # the truth is the same at every vertex
        frame = (k, float(k), world.frame(pose), 1.0, compass)
        agent.step(k, frame=frame, received=[], backlog=None)
    thetas = agent.compass_thetas
    vertices = [m.ref.vertex for m in told]
    assert len(told) >= 5 and np.all(np.diff(vertices) == COMPASS_EVERY)
    previous = -1
    for message in told:
        window = range(previous + 1, message.ref.vertex + 1)
        previous = message.ref.vertex
        assert message.theta_rad == pytest.approx(np.mean([thetas[v] for v in window]), abs=2e-3)
        # the odometry's rotations carry them: 1e-4 rad^2 a step, times its share squared
        n = len(window)
        carried = sum(1e-4 * ((n - 1 - j) / n) ** 2 for j in range(n - 1))
        expected = math.sqrt(sigma**2 / n + carried)
        assert message.sigma_rad == pytest.approx(expected, abs=math.radians(0.06))
    assert told[-1].sigma_rad < 0.6 * sigma


def test_an_image_too_long_for_the_link_goes_at_half_its_sides_or_not_at_all():
    """A message has at most 255 segments: an image longer than that (large frames, short
    modem frames) goes at half its sides, or is counted and left, never raised."""
    world = FakeWorld()
    path = line(100, 100, 30, 0, 3)
    agent = _robot_1_of_two(world, path, 600.0)
    rng = np.random.default_rng(0)
    for k, pose in enumerate(path):
        agent.step(k, frame=(k, float(k), world.frame(pose)), received=[], backlog=None)
    agent.state.frontend.frames[VertexRef(1, 2)] = rng.integers(0, 256, FRAME, dtype=np.uint8)
    whole = agent.exchange_view.message(2, 1)
    half = agent.exchange_view.message(2, 2)
    assert len(half) < len(whole)
    outbox = agent.state.outbox
    assert agent._image_that_fits(2, 1) == whole
    outbox.max_message_bytes = len(whole) - 1
    assert agent._image_that_fits(2, 1) == half
    outbox.max_message_bytes = len(half) - 1
    assert agent._image_that_fits(2, 1) is None and agent._image_that_fits(2, 2) is None
    assert agent.state.counters.images_too_long == 2


def _spy_on_messages(agent: RobotAgent, kind: type, check=None) -> list:
    """The messages of ``kind`` the agent queues from now on, each passed to ``check``
    (if given) as it is queued."""
    seen: list = []
    queue_graph = agent.state.outbox.queue_graph

    def spy(message, peers=None, facts=()):
        decoded = agent.codec.decode(message)
        if isinstance(decoded, kind):
            seen.append(decoded)
            if check is not None:
                check(decoded)
        return queue_graph(message, peers, facts=facts)

    agent.state.outbox.queue_graph = spy
    return seen


def test_a_large_teams_peer_is_told_every_fourth_vertex_with_the_loops_in_the_poses():
    world = DriftingWorld()
    path = _two_lanes(20)
    agent = _robot_1_of_two(world, path, 600.0, chain_every=4)

    def is_the_estimate(update: UpdateMessage) -> None:
        graph = agent.state.graph
        a, b = (gtsam.Pose2(*graph.estimate(r)) for r in (update.from_ref, update.to_ref))
        dx, dy, rotation, _, _ = update.similarity()  # the estimate, loops and all
        assert np.allclose((dx, dy, rotation), P.pose_array(a.between(b)), atol=1e-2)

    told = _spy_on_messages(agent, UpdateMessage, is_the_estimate)
    for k, pose in enumerate(path):
        agent.step(k, frame=(k, float(k), world.frame(pose)), received=[], backlog=None)
    counters = agent.state.counters
    assert counters.found_edges["loop"] > 0
    assert counters.loops_in_told_poses == counters.found_edges["loop"]  # none went as edges
    keys = sorted(agent.state.chains[2].keys)
    assert keys == list(range(0, len(path), 4))
    segments = list(zip(keys[:-1], keys[1:], strict=True))
    assert [(u.from_ref.vertex, u.to_ref.vertex) for u in told] == segments


def test_a_small_teams_peer_is_told_every_vertex_and_every_loop():
    world = DriftingWorld()
    path = _two_lanes(20)
    agent = _robot_1_of_two(world, path, 600.0)
    for k, pose in enumerate(path):
        agent.step(k, frame=(k, float(k), world.frame(pose)), received=[], backlog=None)
    assert agent.state.counters.found_edges["loop"] > 0
    assert agent.state.counters.loops_in_told_poses == 0
    assert sorted(agent.state.chains[2].keys) == list(range(len(path)))


SIDE_BY_SIDE = {1: line(100, 300, 20, 0, 16), 2: line(100, 340, 20, 0, 16)}  # lanes 40 px apart


def test_pairs_near_an_inter_robot_edge_are_left_unregistered():
    _, *every = two_robot_run(16, SIDE_BY_SIDE, tie_spacing=0)[:3]
    _, *spaced = two_robot_run(16, SIDE_BY_SIDE, tie_spacing=4)[:3]
    for all_pairs, fewer in zip(every, spaced, strict=True):
        assert all_pairs.state.counters.pairs_near_ties == 0
        assert fewer.state.counters.pairs_near_ties > 0
        found = fewer.state.counters.found_edges["inter_robot"]
        assert 0 < found < all_pairs.state.counters.found_edges["inter_robot"]
        # the ties left hold along the whole lane: every fourth vertex or so has one
        peer = 3 - fewer.state.robot
        tied = sorted(fewer.exchange_view.tied(peer))
        assert tied[0] <= 4 and tied[-1] >= 11 and max(np.diff(tied)) <= 6
        # what the strategy is shown: one tie per inter-robot edge the graph accepted
        accepted = [e for e in fewer.state.graph.accepted.values() if e.kind == "inter_robot"]
        assert len(fewer.exchange_view.ties(fewer.state.robot, peer)) == len(accepted)


def test_a_graph_solved_every_fourth_step_places_between_and_finds_the_same_ties():
    every_step = two_robot_run(16, SIDE_BY_SIDE)[1:3]
    _, *fourth = two_robot_run(16, SIDE_BY_SIDE, solve_every=4)[:3]
    for each, sparse in zip(every_step, fourth, strict=True):
        # steps 0, 4, 8 and 12 solve: one iSAM2 update each, where every step had one
        assert sparse.state.graph.counters.updates == 4 < each.state.graph.counters.updates
        assert sparse.state.counters.found_edges["inter_robot"] > 0
        # the vertices of the steps since the last solve are placed, not waiting
        robot = sparse.state.robot
        ids, _ = sparse.state.graph.positions(robot)
        assert ids == list(range(16))
        # the edges of the steps since (13-15) wait to be gated; the outputs' solve takes them
        graph = sparse.state.graph
        waiting = [edge for edge in graph.pending.values() if edge.kind == "inter_robot"]
        accepted = len(graph.accepted)
        final = graph.final_estimate()
        assert waiting and not graph.pending and len(graph.accepted) > accepted
        for vertex in range(16):
            truth = np.array(SIDE_BY_SIDE[robot][vertex])
            got = final[VertexRef(robot, vertex)]
            assert np.hypot(*(got[:2] - truth[:2])) < 1.0
