"""Who may speak: the ACL and credentials of ``common/access.py``, and a cheating process
against the launcher's session enforcing them."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from uwmap.common.access import (
    SHAPER_USER,
    SOURCE_USER,
    acl_config,
    agent_user,
    client_config,
    dictionary_text,
    grants,
    prepare_access,
    users,
)
from uwmap.common.connection import ConnectionOptions, free_tcp_port
from uwmap.common.errors import UwmapError
from uwmap.common.keys import MissionKeys
from uwmap.common.session import open_session, zenoh_config
from uwmap.launch.run import child_connection, launcher_connection

KEYS = MissionKeys("acltest")
ROBOTS = [1, 2, 3]


# --- the configuration (pure) ---------------------------------------------------------------


def test_a_robot_puts_on_its_own_tx_and_done_keys_only() -> None:
    for robot in ROBOTS:
        grant = grants(KEYS, ROBOTS)[agent_user(robot)]
        assert grant.put == (KEYS.modem_tx(robot), KEYS.agent_done(robot))
        assert KEYS.camera(robot) in grant.subscribe and KEYS.modem_rx(robot) in grant.subscribe
        others = [r for r in ROBOTS if r != robot]
        heard = set(grant.subscribe)
        assert not heard & ({KEYS.camera(r) for r in others} | {KEYS.modem_rx(r) for r in others})
        assert not any("truth" in key for key in heard)  # agents never hear the truth
        assert grant.token == (KEYS.alive(f"agent/{robot}"), KEYS.claim(robot))


def test_every_published_key_has_one_owner() -> None:
    owners: dict[str, list[str]] = {}
    for user, grant in grants(KEYS, ROBOTS).items():
        for key in grant.put:
            owners.setdefault(key, []).append(user)
    assert all(len(who) == 1 for who in owners.values()), owners
    for robot in ROBOTS:
        assert owners[KEYS.modem_rx(robot)] == [SHAPER_USER]
        assert owners[KEYS.modem_backlog(robot)] == [SHAPER_USER]
        assert owners[KEYS.camera(robot)] == [SOURCE_USER]
        assert owners[KEYS.truth(robot)] == [SOURCE_USER]
    assert owners[KEYS.clock] == [SOURCE_USER]
    assert owners[KEYS.modem_stats] == [SHAPER_USER]


def test_a_broadcast_goes_on_its_senders_own_key_and_only_from_it() -> None:
    """A broadcast has no key of its own: it is an envelope on the sender's tx key (the
    one key a robot may put on), taken only from the key of the robot it names, and it
    reaches the others on their rx keys, which only the shaper puts on."""
    from uwmap.common.wire import BROADCAST, PRIORITY_GRAPH, Envelope
    from uwmap.link_shaper.factory import shaper_from_link_config
    from uwmap.mission.model import LinkConfig

    keys = {key for grant in grants(KEYS, ROBOTS).values() for key in grant.put}
    assert not any("broadcast" in key for key in keys)
    shaper = shaper_from_link_config(LinkConfig(topology="shared"), ROBOTS, 1.0)
    shaper.advance(0, 0.0)
    raw = Envelope(2, BROADCAST, 0, PRIORITY_GRAPH, b"b" * 20).encode()
    assert shaper.offer(1, raw) == "src_mismatch"  # robot 1's key, robot 2's name
    assert shaper.offer(None, raw) == "unknown_src"  # a key that names no robot
    assert shaper.offer(2, raw) == "queued"
    assert sorted(dst for dst, _ in shaper.advance(1, 1.0).deliveries) == [1, 3]


def test_a_team_ack_speaks_only_for_its_sender_and_only_as_a_broadcast() -> None:
    """A team ack (the acks a robot owes several peers, in one broadcast) goes on its
    sender's tx key like any broadcast; a receiver applies only the part that names it,
    to its own streams to the sender; one in an envelope to one robot, one naming its own
    sender, or one without the team's MAC, is refused."""
    from uwmap.common.errors import WireError
    from uwmap.common.wire import BROADCAST
    from uwmap.link_shaper.factory import shaper_from_link_config
    from uwmap.mission.model import LinkConfig
    from uwmap.robot_agent import reliable as R
    from uwmap.robot_agent.outbox import Outbox

    def team(key: bytes | None) -> dict[int, Outbox]:
        return {
            r: Outbox(
                r,
                [p for p in ROBOTS if p != r],
                default_capacity_bytes_per_step=100.0,
                team_key=key,
                broadcast=True,
            )
            for r in ROBOTS
        }

    boxes = team(b"t" * 16)
    boxes[1].queue_graph(b"to everyone")
    boxes[1].queue_graph(b"to 3 only", [3])
    boxes[2].queue_graph(b"from 2 to everyone")
    for sender in (1, 2):
        for sent in boxes[sender].step(0, lambda peer, n: []):
            for receiver in [sent.dst] if sent.dst != BROADCAST else [1, 2, 3]:
                if receiver != sender:
                    is_broadcast = sent.dst == BROADCAST
                    boxes[receiver].take(sender, sent.payload, 1, broadcast=is_broadcast)
    (envelope,) = boxes[3].step(1, lambda peer, n: [])  # robot 3 owes 1 and 2: one team ack
    assert envelope.dst == BROADCAST and R.decode(envelope.payload[:-4]).team_acks
    shaper = shaper_from_link_config(LinkConfig(topology="shared"), ROBOTS, 1.0)
    shaper.advance(0, 0.0)
    assert shaper.offer(2, envelope.encode()) == "src_mismatch"  # not in robot 3's name
    assert shaper.offer(3, envelope.encode()) == "queued"
    forged = envelope.payload[:-4] + b"\0" * 4
    for payload, broadcast in ((forged, True), (envelope.payload, False)):
        # forged, or taken as addressed to robot 1 alone (its MAC names every robot)
        with pytest.raises(WireError) as refused:
            boxes[1].take(3, payload, 2, broadcast=broadcast)
        assert refused.value.reason == "bad_mac"
    unsigned = team(None)[1]
    for payload, broadcast, reason in (
        (
            R.team_ack(ROBOTS, {1: (R.Ack(1), None), 2: (None, R.Ack(1))}),
            False,
            "wrong_destination",
        ),
        (R.team_ack(ROBOTS, {1: (R.Ack(1), None), 3: (None, R.Ack(1))}), True, "bad_ack"),
    ):
        with pytest.raises(WireError) as refused:
            unsigned.take(3, payload, 2, broadcast=broadcast)
        assert refused.value.reason == reason
    # robot 1 takes its part: robot 3 holds both of its messages (robot 2, owing robot 1
    # alone, acknowledged it to robot 1 alone)
    assert boxes[1].unacked(3) == 2 and boxes[1].unacked(2) == 0
    boxes[1].take(3, envelope.payload, 2, broadcast=True)
    assert boxes[1].unacked(3) == 0
    # robot 2 takes its own part of the same broadcast; it speaks for robot 3 alone, not
    # for robot 1, which has not acknowledged robot 2's broadcast yet
    assert boxes[2].unacked(3) == 1 and boxes[2].unacked(1) == 1
    boxes[2].take(3, envelope.payload, 2, broadcast=True)
    assert boxes[2].unacked(3) == 0 and boxes[2].unacked(1) == 1


def test_the_acl_denies_by_default_and_allows_per_user_on_ingress() -> None:
    acl = acl_config(KEYS, ROBOTS)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert len(rules) == len(acl["rules"])
    subjects = {subject["id"]: subject for subject in acl["subjects"]}
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= set(rules) and set(policy["subjects"]) <= set(subjects)
    assert all(rule["permission"] == "allow" for rule in rules.values())
    assert [r for r in rules.values() if r["flows"] != ["ingress"]] == [rules["egress"]]
    assert rules["egress"]["key_exprs"] == [KEYS.mission_all]
    agent_2 = next(p for p in acl["policies"] if p["subjects"] == [agent_user(2)])
    puts = [rules[r] for r in agent_2["rules"] if rules[r]["messages"] == ["put"]]
    assert [rule["key_exprs"] for rule in puts] == [[KEYS.modem_tx(2), KEYS.agent_done(2)]]
    assert subjects[agent_user(2)]["usernames"] == [agent_user(2)]
    zenoh.Config().insert_json5("access_control", json.dumps(acl))  # Zenoh takes it


def test_credentials_files_are_private_and_kept_on_request(tmp_path: Path) -> None:
    folder = tmp_path / "access"
    access = prepare_access(folder, KEYS, ROBOTS)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    lines = access.dictionary.read_text().splitlines()
    assert [line.split(":")[0] for line in lines] == users(ROBOTS)
    for user in users(ROBOTS):
        path = access.credentials(user)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        stored = json.loads(path.read_text())
        password = stored["transport"]["auth"]["usrpwd"]["password"]
        assert stored == client_config(user, password) and f"{user}:{password}" in lines
        zenoh_config(ConnectionOptions(config_file=str(path)))  # Zenoh reads it
    assert stat.S_IMODE(access.dictionary.stat().st_mode) == 0o600
    again = prepare_access(folder, KEYS, ROBOTS, keep_existing=True)
    assert again.dictionary.read_text().splitlines() == lines
    fresh = prepare_access(folder, KEYS, ROBOTS)
    assert fresh.dictionary.read_text().splitlines() != lines
    fresh.remove_secrets()
    assert sorted(p.name for p in folder.iterdir()) == ["acl.json5"]
    assert dictionary_text({"a": "b"}) == "a:b\n"


# --- a cheating process against the launcher's session ----------------------------------------

CHEAT = """
import json, sys, time
import zenoh
from uwmap.common.connection import ConnectionOptions
from uwmap.common.keys import MissionKeys
from uwmap.common.session import open_session
endpoint, credentials = sys.argv[1:3]
keys = MissionKeys("acltest")
heard, queried = [], []
def hear(sample):
    heard.append([str(sample.key_expr), sample.payload.to_bytes().decode()])
def answer(query):  # posing as the source or the shaper
    queried.append(str(query.key_expr))
    query.reply(query.key_expr, b"cheat")
def ask(key):
    replies = session.get(key, target=zenoh.QueryTarget.ALL, timeout=2.0)
    return [r.ok.payload.to_bytes().decode() for r in replies if r.ok is not None]
options = ConnectionOptions(
    mode="client", connect=(endpoint,), multicast_scouting=False, config_file=credentials
)
with open_session(options) as session:
    subs = [
        session.declare_subscriber(key, hear)
        for key in (keys.truth(1), keys.camera(1), keys.modem_rx(1), keys.modem_rx(2))
    ]
    tokens = [
        session.liveliness().declare_token(keys.alive("agent/1")),
        session.liveliness().declare_token(keys.alive("agent/2")),
    ]
    served = [
        session.declare_queryable(key, answer)
        for key in (keys.camera_missed(1), keys.modem_missed(1), keys.camera_missed(3),
                    keys.modem_missed(3))
    ]
    time.sleep(1.0)
    print("subscribed", flush=True)
    sys.stdin.readline()  # the launcher has published, robots 1 and 3 have asked
    for key in (
        keys.modem_tx(1), keys.modem_rx(1), keys.modem_rx(2), keys.modem_backlog(1),
        keys.clock, keys.truth(1), keys.camera(1), keys.agent_done(1), keys.modem_stats,
    ):
        session.put(key, b"cheat")
    session.put(keys.modem_tx(2), b"honest")
    # its own robot's missed steps first: the source and the shaper answer through the ACL
    replies = {key: ask(key) for key in (keys.camera_missed(2), keys.modem_missed(2))}
    replies.update({key: ask(key) for key in (keys.camera_missed(1), keys.modem_missed(1))})
    time.sleep(1.0)
    print(json.dumps({"heard": sorted(heard), "replies": replies, "queried": queried}), flush=True)
"""


def _serve(session: zenoh.Session, keys: list[str], who: str) -> list:
    """Queryables on ``keys`` answering ``<who> <key>``, as the source or the shaper does."""

    def answer(query: zenoh.Query) -> None:
        query.reply(query.key_expr, f"{who} {query.key_expr}".encode())

    return [session.declare_queryable(key, answer) for key in keys]


def _ask(session: zenoh.Session, key: str) -> list[str]:
    """Every reply to a query on ``key`` (from all the queryables it reaches)."""
    replies = session.get(key, target=zenoh.QueryTarget.ALL, timeout=2.0)
    return [r.ok.payload.to_bytes().decode() for r in replies if r.ok is not None]


class Heard:
    """Samples of one subscriber, thread-safe."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def keys(self) -> list[str]:
        with self.lock:
            return sorted(key for key, _ in self.samples)


def test_a_cheat_is_refused_and_its_own_key_works(tmp_path: Path) -> None:
    access = prepare_access(tmp_path / "access", KEYS, ROBOTS)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    everything, shaper_heard, tokens = Heard(), Heard(), Heard()
    with (
        open_session(launcher_connection(endpoint, access)) as launcher,
        open_session(child_connection(endpoint, access, SHAPER_USER)) as shaper,
        open_session(child_connection(endpoint, access, SOURCE_USER)) as source,
        open_session(child_connection(endpoint, access, agent_user(1))) as robot_1,
        open_session(child_connection(endpoint, access, agent_user(3))) as robot_3,
    ):
        # the launcher's own session is the router: it hears whatever got in
        keep = [
            launcher.declare_subscriber(KEYS.mission_all, everything),
            launcher.liveliness().declare_subscriber(KEYS.alive_all, tokens, history=True),
            shaper.declare_subscriber(KEYS.modem_tx_all, shaper_heard),
            *_serve(source, [KEYS.camera_missed(r) for r in (1, 2)], "source"),
            *_serve(shaper, [KEYS.modem_missed(r) for r in (1, 2)], "shaper"),
        ]
        cheat = subprocess.Popen(
            [sys.executable, "-c", CHEAT, endpoint, str(access.credentials(agent_user(2)))],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert cheat.stdout.readline().strip() == "subscribed"
            for key in (KEYS.truth(1), KEYS.camera(1), KEYS.modem_rx(1), KEYS.modem_rx(2)):
                launcher.put(key, b"from the launcher")
            # robots 1 and 3 ask for their missed steps where the cheat serves them too
            missed_1 = {k: _ask(robot_1, k) for k in (KEYS.camera_missed(1), KEYS.modem_missed(1))}
            missed_3 = {k: _ask(robot_3, k) for k in (KEYS.camera_missed(3), KEYS.modem_missed(3))}
            cheat.stdin.write("\n")
            cheat.stdin.flush()
            told = json.loads(cheat.stdout.readline())
            cheat_heard = told["heard"]
            assert cheat.wait(timeout=30) == 0
        finally:
            if cheat.poll() is None:
                cheat.kill()
        time.sleep(0.5)
        # robot 2's own tx got through, to the shaper too; nothing else it put did
        assert everything.keys() == sorted(
            [KEYS.truth(1), KEYS.camera(1), KEYS.modem_rx(1), KEYS.modem_rx(2), KEYS.modem_tx(2)]
        )
        assert shaper_heard.samples == [(KEYS.modem_tx(2), b"honest")]
        # from the launcher it heard its own rx only: the other robot's rx, its camera and
        # the truth were refused (what it put itself, its own session hands it back locally)
        assert [key for key, payload in cheat_heard if payload != "cheat"] == [KEYS.modem_rx(2)]
        # its own robot's missed steps are answered by the source and the shaper; asking
        # for robot 1's reaches neither (only its own queryable answers it, locally)
        replies = told["replies"]
        assert replies[KEYS.camera_missed(2)] == [f"source {KEYS.camera_missed(2)}"]
        assert replies[KEYS.modem_missed(2)] == [f"shaper {KEYS.modem_missed(2)}"]
        assert replies[KEYS.camera_missed(1)] == ["cheat"] == replies[KEYS.modem_missed(1)]
        # posing as the source and the shaper: no query reached its queryables, robot 1
        # heard only the real ones and robot 3 (served by nobody else) nothing
        assert told["queried"] == [KEYS.camera_missed(1), KEYS.modem_missed(1)]  # its own
        assert missed_1 == {
            KEYS.camera_missed(1): [f"source {KEYS.camera_missed(1)}"],
            KEYS.modem_missed(1): [f"shaper {KEYS.modem_missed(1)}"],
        }
        assert missed_3 == {KEYS.camera_missed(3): [], KEYS.modem_missed(3): []}
        # its own token was seen, the one in robot 1's name was not
        alive = [key for key, _ in tokens.samples]
        assert KEYS.alive("agent/2") in alive and KEYS.alive("agent/1") not in alive

        # no credentials, a wrong password, an unknown user: a client cannot open a session
        base = {"mode": "client", "connect": (endpoint,), "multicast_scouting": False}
        wrong = tmp_path / "wrong.json5"
        wrong.write_text(json.dumps(client_config(agent_user(1), "guessed")))
        unknown = tmp_path / "unknown.json5"
        unknown.write_text(json.dumps(client_config("agent-9", "guessed")))
        for config_file in (None, str(wrong), str(unknown)):
            with pytest.raises(UwmapError, match="Unable to connect"):
                open_session(ConnectionOptions(**base, config_file=config_file))
        # ... and a peer without credentials opens, but never joins: its put arrives nowhere
        before = len(everything.keys())
        with open_session(ConnectionOptions(**{**base, "mode": "peer"})) as stranger:
            time.sleep(1.0)
            assert not list(stranger.info.routers_zid()) and not list(stranger.info.peers_zid())
            stranger.put(KEYS.modem_tx(1), b"stranger")
            time.sleep(0.5)
        assert len(everything.keys()) == before
        for declared in keep:
            declared.undeclare()


def test_uwmap_router_with_access_enforces_the_missions_acl(tmp_path: Path) -> None:
    """``uwmap router --access DIR``: credentials made in DIR, the same refusals."""
    folder, port = tmp_path / "access", free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        [sys.executable, "-m", "uwmap.cli", "router", "--listen", endpoint]
        + ["--no-multicast-scouting", "--access", str(folder), "--set", "name=acltest"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert "access control of mission acltest" in router.stdout.readline()
        assert "listening on" in router.stdout.readline()
        assert stat.S_IMODE((folder / f"{agent_user(2)}.json5").stat().st_mode) == 0o600

        def client(user: str | None) -> ConnectionOptions:
            credentials = None if user is None else str(folder / f"{user}.json5")
            return ConnectionOptions(
                mode="client",
                connect=(endpoint,),
                multicast_scouting=False,
                config_file=credentials,
            )

        heard = Heard()
        with open_session(client(SHAPER_USER)) as shaper, open_session(client("agent-2")) as cheat:
            subscriber = shaper.declare_subscriber(KEYS.modem_tx_all, heard)
            time.sleep(0.5)
            cheat.put(KEYS.modem_tx(1), b"cheat")
            cheat.put(KEYS.modem_tx(2), b"honest")
            time.sleep(0.5)
            subscriber.undeclare()
        assert heard.samples == [(KEYS.modem_tx(2), b"honest")]
        with pytest.raises(UwmapError, match="Unable to connect"):
            open_session(client(None))
    finally:
        router.terminate()
        assert router.wait(timeout=30) == 0
