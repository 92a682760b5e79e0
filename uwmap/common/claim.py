"""``uwmap agent --robot auto``: an agent takes the first robot of the mission that no
other agent runs or claims, so that identical containers (``docker compose`` with
``scale``) become the team's robots one each.

A claim is a pair of Zenoh liveliness tokens, ``claim/<robot>/try/<nonce>`` then
``claim/<robot>/held/<nonce>``. A claimant skips a robot whose agent is alive or that
anyone claims; else it declares its try, waits for racing tries to arrive, and goes on
only if nobody holds the robot and its nonce is the lowest try. It then declares its hold,
waits again, and keeps the robot if its hold is the only one (the lowest, if holds raced);
else it withdraws both and tries the next robot. The waits cover a claimant whose try was
still on its way when another looked: whoever looks later sees the earlier hold. The
tokens live as long as the agent's session, so later claimants see them.
"""

from __future__ import annotations

import logging
import secrets
import threading
from collections.abc import Sequence

import zenoh

from uwmap.common.errors import UwmapError
from uwmap.common.keys import MissionKeys, agent_process

CLAIM_SETTLE_S = 1.0  # how long a token takes to reach everyone (a router hop or two)
QUERY_TIMEOUT_S = 2.0

log = logging.getLogger("uwmap.claim")


def claim_robot(
    session: zenoh.Session,
    keys: MissionKeys,
    robots: Sequence[int],
    stop: threading.Event,
    *,
    settle_s: float = CLAIM_SETTLE_S,
) -> tuple[int, list[zenoh.LivelinessToken]]:
    """The robot this process runs, and the claim tokens to keep while it does."""
    nonce = secrets.token_hex(8)
    liveliness = session.liveliness()
    for robot in robots:
        if stop.is_set():
            break
        if _tokens(session, keys.alive(agent_process(robot))) or _stages(session, keys, robot):
            continue
        tokens = [liveliness.declare_token(keys.claim(robot, "try", nonce))]
        if _wins(session, keys, robot, nonce, stop, settle_s, stage="try"):
            tokens.append(liveliness.declare_token(keys.claim(robot, "held", nonce)))
            if _wins(session, keys, robot, nonce, stop, settle_s, stage="held"):
                return robot, tokens
        for token in reversed(tokens):
            token.undeclare()
    if stop.is_set():
        raise UwmapError("stopped before a robot was claimed")
    listed = ", ".join(map(str, robots))
    raise UwmapError(f"every robot of the mission ({listed}) already has an agent")


def _wins(
    session: zenoh.Session,
    keys: MissionKeys,
    robot: int,
    nonce: str,
    stop: threading.Event,
    settle_s: float,
    *,
    stage: str,
) -> bool:
    """After ``settle_s``: whether our ``stage`` token is the lowest of its stage, with no
    one else holding the robot."""
    stop.wait(settle_s)
    stages = _stages(session, keys, robot)
    held = stages.get("held", set())
    if held - {nonce} and (stage == "try" or min(held) != nonce):
        return False
    return stage == "held" or min(stages.get("try", {nonce})) == nonce


def _stages(session: zenoh.Session, keys: MissionKeys, robot: int) -> dict[str, set[str]]:
    """The nonces of the live claims of ``robot``, by stage."""
    prefix = keys.claim(robot, "", "").rstrip("/")
    stages: dict[str, set[str]] = {}
    for key in _tokens(session, keys.claim(robot)):
        stage, _, nonce = key.removeprefix(prefix).strip("/").partition("/")
        stages.setdefault(stage, set()).add(nonce)
    return stages


def _tokens(session: zenoh.Session, key: str) -> list[str]:
    replies = session.liveliness().get(key, timeout=QUERY_TIMEOUT_S)
    return [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]
