"""The skeleton every process shares: its Zenoh session, its inbox, its declarations.

``process_link`` opens the session, installs the SIGINT/SIGTERM handler (unless the caller
brings its own stop event) and, however the process ends, undeclares what it declared, in
reverse order, before the session closes. Subscriber callbacks only put samples on the
inbox; the process's main thread takes them from there, so all its state lives in one
thread (``on_sample`` is for the few thread-safe trackers that need no more).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager

import zenoh

from uwmap.common.connection import ConnectionOptions
from uwmap.common.keys import MissionKeys
from uwmap.common.liveliness import SourceWatch
from uwmap.common.presence import Presence
from uwmap.common.session import declare_lossless_publisher, open_session, stop_on_signals

Sample = tuple[str, str, bytes]  # (kind given at subscription, key expression, payload)


class ProcessLink:
    """One process's place on a mission's Zenoh network."""

    def __init__(self, session: zenoh.Session, keys: MissionKeys, stop: threading.Event) -> None:
        self.session = session
        self.keys = keys
        self.stop = stop
        self.inbox: queue.SimpleQueue[Sample] = queue.SimpleQueue()
        self._declared: list[object] = []  # anything with undeclare(), in declaration order

    def subscribe(self, key: str, kind: str) -> None:
        """Put every sample on ``key`` in the inbox as (kind, key, payload)."""

        def enqueue(sample: zenoh.Sample) -> None:
            self.inbox.put((kind, str(sample.key_expr), sample.payload.to_bytes()))

        self._declared.append(self.session.declare_subscriber(key, enqueue))

    def on_sample(
        self, key: str, callback: Callable[[zenoh.Sample], None], *, liveliness: bool = False
    ) -> None:
        """Call ``callback`` on Zenoh's thread for every sample on ``key`` (liveliness:
        every token's appearance and drop, those alive already included)."""
        if liveliness:
            subscriber = self.session.liveliness().declare_subscriber(key, callback, history=True)
        else:
            subscriber = self.session.declare_subscriber(key, callback)
        self._declared.append(subscriber)

    def queryable(self, key: str, answer: Callable[[zenoh.Query], None]) -> None:
        """Call ``answer`` on Zenoh's thread for every query on ``key``."""
        self._declared.append(self.session.declare_queryable(key, answer))

    def publisher(self, key: str) -> zenoh.Publisher:
        """A lossless publisher on ``key`` (see ``declare_lossless_publisher``)."""
        publisher = declare_lossless_publisher(self.session, key)
        self._declared.append(publisher)
        return publisher

    def announce(self, process: str) -> None:
        """Declare this process's liveliness token ``alive/<process>``: the others wait for
        it, so declare it once the subscriptions are in place."""
        self._declared.append(self.session.liveliness().declare_token(self.keys.alive(process)))

    def keep(self, declared: object) -> None:
        """Undeclare ``declared`` (a token, a subscriber) with the rest when the link closes."""
        self._declared.append(declared)

    def presence(self, expected: Iterable[str] = ()) -> Presence:
        """A ``Presence`` of ``expected`` (``agent/2``, ``shaper``), kept up to date from
        every liveliness token of the mission, those alive already included."""
        presence = Presence(expected)

        def follow(sample: zenoh.Sample) -> None:
            name = self.keys.process_of(str(sample.key_expr))
            if name is not None:
                presence.update(name, sample.kind == zenoh.SampleKind.PUT)

        self.on_sample(self.keys.alive_all, follow, liveliness=True)
        return presence

    def watch_source(self) -> SourceWatch:
        """Follow the mission source's token (an agent or the shaper ends when it drops)."""
        watch = SourceWatch(self.session, self.keys)
        self._declared.append(watch)
        return watch

    def next_sample(self, timeout_s: float) -> Sample | None:
        """The next sample in the inbox, waiting up to ``timeout_s``; None if none came."""
        try:
            return self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return None

    def close(self) -> None:
        """Undeclare everything, the last declared first (the token before the subscribers)."""
        while self._declared:
            self._declared.pop().undeclare()  # type: ignore[attr-defined]


@contextmanager
def process_link(
    connection: ConnectionOptions, mission: str, *, stop: threading.Event | None = None
) -> Iterator[ProcessLink]:
    """The Zenoh side of a process of ``mission``; see the module docstring."""
    stop = stop if stop is not None else stop_on_signals()
    with open_session(connection) as session:
        link = ProcessLink(session, MissionKeys(mission), stop)
        try:
            yield link
        finally:
            link.close()
