"""What the processes share: key expressions and their parsing, vertex keys, the Zenoh
connection flags, the watch on the source's token."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from uwmap.common import liveliness
from uwmap.common.connection import (
    ConnectionOptions,
    add_connection_args,
    connection_from_args,
)
from uwmap.common.errors import UsageError
from uwmap.common.keys import MissionKeys
from uwmap.common.vertex import VertexRef

KEYS = MissionKeys("alpha")


@pytest.mark.parametrize("robot", [1, 2, 17])
def test_robot_of_reads_back_every_per_robot_key(robot: int) -> None:
    for key in (
        KEYS.camera(robot),
        KEYS.truth(robot),
        KEYS.modem_tx(robot),
        KEYS.modem_rx(robot),
        KEYS.modem_backlog(robot),
        KEYS.agent_done(robot),
    ):
        assert KEYS.robot_of(key) == robot, key
        assert MissionKeys("alphabet").robot_of(key) is None, key  # another mission's
        assert MissionKeys("alph").robot_of(key) is None, key


def test_robot_of_is_none_for_keys_without_a_robot() -> None:
    for key in (KEYS.clock, KEYS.modem_stats, KEYS.modem_tx_all, KEYS.agent_done_all):
        assert KEYS.robot_of(key) is None, key
    assert KEYS.robot_of(KEYS.alive("agent/2")) is None
    assert KEYS.robot_of("elsewhere/alpha/camera/1") is None


@pytest.mark.parametrize("process", ["source", "shaper", "agent/1", "agent/12"])
def test_process_of_reads_back_a_liveliness_key(process: str) -> None:
    assert KEYS.process_of(KEYS.alive(process)) == process
    assert MissionKeys("beta").process_of(KEYS.alive(process)) is None
    assert MissionKeys("alphabet").process_of(KEYS.alive(process)) is None


def test_process_of_is_none_for_other_keys() -> None:
    for key in (KEYS.clock, KEYS.camera(1), KEYS.agent_done(2), KEYS.modem_stats):
        assert KEYS.process_of(key) is None, key


@given(robot=st.integers(0, 2**31 - 1), vertex=st.integers(0, 2**32 - 1))
def test_vertex_key_round_trips(robot: int, vertex: int) -> None:
    ref = VertexRef(robot, vertex)
    assert VertexRef.from_key(ref.key) == ref
    assert isinstance(ref.key, int)


def test_vertex_keys_are_distinct_across_robots() -> None:
    refs = [VertexRef(r, v) for r in (1, 2, 3) for v in (0, 1, 2**32 - 1)]
    assert len({ref.key for ref in refs}) == len(refs)


def _parse(argv: list[str]) -> ConnectionOptions:
    parser = argparse.ArgumentParser()
    add_connection_args(parser)
    return connection_from_args(parser.parse_args(argv))


@pytest.mark.parametrize(
    "options",
    [
        ConnectionOptions(),
        ConnectionOptions(
            mode="client",
            connect=("tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"),
            listen=("tcp/127.0.0.1:0",),
            multicast_scouting=False,
            config=(("transport/unicast/max_links", "2"), ("scouting/gossip/enabled", "false")),
        ),
        ConnectionOptions(mode="router", config=(("metadata", '{name: "a:b"}'),)),
    ],
)
def test_connection_options_round_trip_through_the_flags(options: ConnectionOptions) -> None:
    assert _parse(options.to_args()) == options


def test_cfg_takes_the_value_after_the_first_colon() -> None:
    options = _parse(["--cfg", "connect/endpoints:['tcp/127.0.0.1:7447']"])
    assert options.config == (("connect/endpoints", "['tcp/127.0.0.1:7447']"),)
    for bad in ("nonsense", ":1", "key:"):
        with pytest.raises(UsageError, match="expected KEY:VALUE"):
            _parse(["--cfg", bad])


def test_cfg_reaches_zenohs_configuration_or_is_refused_in_one_line() -> None:
    from uwmap.common.session import zenoh_config

    config = zenoh_config(_parse(["--cfg", "transport/unicast/max_links:2"]))
    assert config.get_json("transport/unicast/max_links") == "2"
    with pytest.raises(UsageError, match=r"^--cfg no/such/key:1: Zenoh refused it: [^\n]+$"):
        zenoh_config(_parse(["--cfg", "no/such/key:1"]))


class _FakeSession:
    """A session as ``SourceWatch`` sees it: one liveliness subscriber, the routers."""

    def __init__(self) -> None:
        self.routers: list[str] = ["router"]
        self.info = SimpleNamespace(routers_zid=lambda: self.routers, peers_zid=lambda: [])
        self.on_sample = None

    def liveliness(self) -> SimpleNamespace:
        def declare_subscriber(key, callback, history):
            self.on_sample = callback
            return SimpleNamespace(undeclare=lambda: None)

        return SimpleNamespace(declare_subscriber=declare_subscriber)

    def token(self, up: bool) -> None:
        kind = zenoh.SampleKind.PUT if up else zenoh.SampleKind.DELETE
        self.on_sample(SimpleNamespace(kind=kind))


def test_a_rejoined_process_waits_for_the_source_token_to_follow_its_link(monkeypatch) -> None:
    """Cut off, a process loses every token at once and waits for the network. When its
    link is back, the tokens come a moment later: the source is not taken for gone in
    that moment, only if its token stays away ``REJOIN_GRACE_S``; and one that drops its
    token while the process hears the network is gone as before."""
    now = [0.0]
    monkeypatch.setattr(liveliness, "time", SimpleNamespace(monotonic=lambda: now[0]))
    session = _FakeSession()
    watch = liveliness.SourceWatch(session, KEYS)  # type: ignore[arg-type]
    session.token(True)
    assert not watch.went_away()
    session.routers, now[0] = [], 10.0  # the link is cut: every token drops
    session.token(False)
    now[0] = 20.0
    assert not watch.went_away()  # cut off: waits for the network
    session.routers = ["router"]  # the link is back, the source's token not yet
    assert not watch.went_away()
    now[0] += liveliness.REJOIN_GRACE_S - 0.1
    assert not watch.went_away()
    session.token(True)  # ... and there it is
    assert not watch.went_away()
    now[0] = 40.0
    session.token(False)  # the source goes, heard: gone after the final tick's grace
    now[0] += liveliness.SOURCE_GONE_GRACE_S
    assert watch.went_away()
    # cut off again; back, but the source's token does not come back: gone after the grace
    watch = liveliness.SourceWatch(session, KEYS)  # type: ignore[arg-type]
    session.token(True)
    session.routers = []
    session.token(False)
    now[0] += 10.0
    assert not watch.went_away()
    session.routers = ["router"]
    assert not watch.went_away()
    now[0] += liveliness.REJOIN_GRACE_S + 0.1
    assert watch.went_away()
