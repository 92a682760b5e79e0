"""The agent of one robot as a mission describes it: its start, its encodings, its
strategy (pure: no Zenoh; the process and the in-process team both build agents here)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

from uwmap.common.errors import MissionError
from uwmap.mission.model import Mission, StrategyConfig
from uwmap.mission.paths import RobotPath, mission_paths, mission_steps
from uwmap.robot_agent import pose as P
from uwmap.robot_agent.agent import RobotAgent
from uwmap.robot_agent.gain import GAIN_GRAPH_SHARE, InformationGain
from uwmap.robot_agent.outbox import GRAPH_SHARE
from uwmap.robot_agent.strategy import (
    ExchangeStrategy,
    FullExchange,
    NearestToPeer,
    NoExchange,
)


def own_start_pose(path: RobotPath) -> tuple[float, float, float]:
    """The robot's known start pose (x_px, y_px, camera angle) from its mission path: the one
    place that knows where a path begins."""
    first = path.pose(0)
    return (first.x_px, first.y_px, P.camera_angle_from_heading(first.heading_rad))


def make_strategy(
    config: StrategyConfig, reductions: Sequence[int] = (1,), *, graph_share: float = GRAPH_SHARE
) -> ExchangeStrategy:
    """The strategy a mission asks for; ``reductions``: the image resolutions its link
    offers (1 whole, 2 half sides), for a strategy that chooses among them;
    ``graph_share``: the graph messages' share of a busy link, for one that sets it."""
    if config.name == "none":
        return NoExchange()
    if config.name == "full":
        return FullExchange()
    if config.name == "multi":
        return NearestToPeer(config.d_max_px)
    if config.name == "gain":
        return InformationGain(reductions=reductions, graph_share=graph_share)
    raise ValueError(f"unknown strategy {config.name!r}")


REFERENCE_RATE_BPS = 4800.0  # the seed paper's link: below it, the lean Updates
# slower links get images at half their sides: a whole lean frame would take over 20 steps
# of the image share of a channel there
HALF_IMAGE_BELOW_BPS = 1200.0
# Beyond this many robots an agent holding every vertex of every peer outgrows its memory
# (16 robots over 1,000 steps: 500-590 MB an agent, docs/results.md): peers are told the
# trajectory at every LARGE_TEAM_CHAIN-th vertex
LARGE_TEAM = 8
LARGE_TEAM_CHAIN = 4
# ... and an own frame and a peer image are not registered closer than this many vertices to an
# inter-robot edge between the two robots (the soak's team made one almost every frame; at
# 12 rather than 4 its map was better and its agents 45 MB smaller, docs/results.md)
LARGE_TEAM_TIE_SPACING = 12
# ... and the graph is solved every this many steps: each update re-eliminated some 500
# variables a step by step 500, and one update for four steps' edges re-eliminates about
# half of what four would (docs/results.md, "A solve every fourth step")
LARGE_TEAM_SOLVE_EVERY = 4


def _lean_on_slow_link(mission: Mission, choice: str, lean: str, below_bps: float) -> bool:
    """Whether a lean encoding is used: asked for (``lean``), or ``auto`` on a limited link
    slower than ``below_bps``."""
    if choice == "auto":
        return not mission.link.unlimited and mission.link.rate_bps < below_bps
    return choice == lean


def compact_updates(mission: Mission) -> bool:
    """Whether the agents send compact Updates: asked for, or ``auto`` below 4800 bit/s."""
    encoding = mission.strategy.update_encoding
    return _lean_on_slow_link(mission, encoding, "compact", REFERENCE_RATE_BPS)


def sends_corrections(mission: Mission) -> bool:
    """Whether the agents correct their slow links' peers' copies of their trajectories
    (``strategy.corrections``; auto: no. Once images no longer went twice on a lossless
    link, ``gain`` on ``realistic`` made 3.03 px at 600 bit/s without them against 3.71
    with, and the same at 300 and 1200 bit/s: docs/results.md)."""
    return mission.strategy.corrections == "on"


def chain_every(mission: Mission) -> int:
    """Every how many own vertices a peer is told the trajectory (``strategy.chain_every``;
    auto: every vertex in a team of up to ``LARGE_TEAM`` robots, else ``LARGE_TEAM_CHAIN``)."""
    return _by_team_size(mission, mission.strategy.chain_every, 1, LARGE_TEAM_CHAIN)


def tie_spacing(mission: Mission) -> int:
    """Within how many vertices of an inter-robot edge's ends a pair of the same two robots
    is not registered (``registration.tie_spacing``; auto: none is left out in a team of up
    to ``LARGE_TEAM`` robots, else ``LARGE_TEAM_TIE_SPACING``)."""
    return _by_team_size(mission, mission.registration.tie_spacing, 0, LARGE_TEAM_TIE_SPACING)


def solve_every(mission: Mission) -> int:
    """Every how many steps an agent solves its graph (``registration.solve_every``; auto:
    every step in a team of up to ``LARGE_TEAM`` robots, else ``LARGE_TEAM_SOLVE_EVERY``)."""
    return _by_team_size(mission, mission.registration.solve_every, 1, LARGE_TEAM_SOLVE_EVERY)


def peer_rotation_search(mission: Mission) -> bool:
    """Whether an inter-robot pair whose guess and spectral start both failed is searched
    at every rotation (``registration.peer_rotation_search``; auto: in a team of up to
    ``LARGE_TEAM`` robots, where it finds edges; beyond, a fifth of an agent's step went to
    it for the same map)."""
    return bool(_by_team_size(mission, mission.registration.peer_rotation_search, True, False))


def _by_team_size(mission: Mission, setting: int | str, small: int, large: int) -> int:
    """A count setting as given, or on ``auto`` ``small`` for a team of up to ``LARGE_TEAM``
    robots and ``large`` beyond."""
    if setting == "auto":
        return small if len(mission.robots) <= LARGE_TEAM else large
    return int(setting)


def half_images(mission: Mission) -> bool:
    """Whether the agents send images at half their sides: asked for, or ``auto`` below
    1200 bit/s."""
    return _lean_on_slow_link(mission, mission.strategy.image_size, "half", HALF_IMAGE_BELOW_BPS)


def gain_graph_share(mission: Mission) -> float:
    """The graph messages' share of a busy link under ``gain``: half, but two thirds on
    links from ``HALF_IMAGE_BELOW_BPS`` up to twice that, where whole images meet graph
    messages that need some two thirds of the link (realistic at 1200 bit/s: 294 of 421 kB
    a run), and images at half drained the trajectories' Updates (2.89 against 2.62 px).
    Elsewhere the images' half made the maps better or no worse (realistic, seeds 0-2:
    2.86 against 3.10 px at 600 bit/s, 5.72 against 7.21 at 300, 2.63 either way at 2400;
    paper at 4800: 0.311 against 0.351 px; docs/results.md)."""
    rate = mission.link.rate_bps
    band = HALF_IMAGE_BELOW_BPS <= rate < 2 * HALF_IMAGE_BELOW_BPS
    if band and not mission.link.unlimited and not half_images(mission):
        return GRAPH_SHARE
    return GAIN_GRAPH_SHARE


def image_reductions(mission: Mission) -> tuple[int, ...]:
    """The image resolutions a strategy that weighs bytes may choose from: the one the
    link's rate gives (``half_images``). Choosing per image between whole and half ones
    by the information model was measured worse on both ends (docs/results.md, "Choosing
    what to send"): on the paper mission at 4800 bit/s half images' coarser edges cost
    more accuracy than their bytes bought (0.41 px against 0.33 with whole ones only); on
    the realistic mission at 600 bit/s whole images took the airtime of three half ones
    (6.10 px against Algorithm 1's 5.85 with half ones)."""
    return (2,) if half_images(mission) else (1,)


def compass_sigma_rad(mission: Mission) -> float | None:
    """The compass accuracy the agent trusts: its vehicle's stated noise (None: no compass),
    at least half a degree."""
    std = mission.vehicle.compass_std_deg
    return None if std is None else math.radians(max(std, 0.5))


MIN_TEAM_KEY_BYTES = 16


def team_key(mission: Mission) -> bytes | None:
    """The team key the acoustic link is authenticated with, or None when it is not."""
    if not mission.link.authenticate:
        return None
    if not mission.link.team_key_file:
        raise MissionError("link.authenticate needs link.team_key_file (the team key)")
    path = Path(mission.link.team_key_file).expanduser()
    try:
        key = path.read_bytes()
    except OSError as exc:
        raise MissionError(f"link.team_key_file: cannot read {path}: {exc.strerror}") from None
    if len(key) < MIN_TEAM_KEY_BYTES:
        raise MissionError(
            f"link.team_key_file: {path} holds {len(key)} bytes, a key needs at least "
            f"{MIN_TEAM_KEY_BYTES}"
        )
    return key


def build_agent(mission: Mission, robot: int, **registration: object) -> RobotAgent:
    """The agent of ``robot`` as the mission describes it (``registration`` may replace the
    prepare / register functions, for tests)."""
    mission.robot(robot)  # raises MissionError naming the robots if it is not one of them
    frame_px = mission.camera.frame_px
    paths = mission_paths(mission)
    return RobotAgent(
        robot,
        robot_ids=mission.robot_ids,
        start_pose=own_start_pose(paths[robot]),
        scales={r.id: r.path.altitude for r in mission.robots},
        frame_shape=(frame_px, frame_px),
        strategy=make_strategy(
            mission.strategy, image_reductions(mission), graph_share=gain_graph_share(mission)
        ),
        default_capacity_bytes_per_step=mission.link.rate_bps / 8.0 * mission.clock.step_s,
        frame_bytes=mission.link.frame_bytes,  # one segment per modem frame
        jpeg_quality=mission.strategy.jpeg_quality,
        compact_updates=compact_updates(mission),
        last_frame_step=mission_steps(list(paths.values()), mission.clock.max_steps) - 1,
        lean_images=mission.strategy.image_encoding == "lean",
        half_images=half_images(mission),
        half_image_quality=mission.strategy.half_image_quality,
        condition_frames=mission.registration.condition_frames,
        covariance_scale=mission.registration.covariance_scale,
        peer_covariance_scale=mission.registration.peer_covariance_scale,
        min_ncc=mission.registration.min_ncc,
        compass_sigma_rad=compass_sigma_rad(mission),
        team_key=team_key(mission),
        broadcast=mission.link.topology == "shared",  # one transmission reaches every peer
        corrections=sends_corrections(mission),
        chain_every=chain_every(mission),
        tie_spacing=tie_spacing(mission),
        peer_rotation_search=peer_rotation_search(mission),
        solve_every=solve_every(mission),
        **registration,  # type: ignore[arg-type]
    )


def frame_vertex(path: RobotPath, last_frame_step: int | None) -> Callable[[int], int | None]:
    """The own vertex whose frame comes at a step, or None: before the path starts, after
    it ends, and after the team's last frame (``clock.max_steps``; the drain has none)."""
    if last_frame_step is None:
        return path.vertex_at
    return lambda step: path.vertex_at(step) if step <= last_frame_step else None
