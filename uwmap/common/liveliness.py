"""Watching another process through its Zenoh liveliness token (``keys.alive``).

Every process declares ``alive/<name>`` while it runs. When it ends, is killed or its host
vanishes, Zenoh drops the token (at once when its links close, at lease expiry when the host
is gone) and every liveliness subscriber gets a DELETE sample. ``TokenWatch`` turns that into
an event: ``gone`` is set when a token that was seen drops. A token never seen cannot drop,
so a process started before the one it watches keeps waiting for it.

The agents and the shaper watch ``alive/source``: the source ends a mission with a final
``ClockTick``, and when its token drops without one they finish with what they have and exit
with ``EXIT_SOURCE_GONE``. The tick and the drop travel on different Zenoh priorities,
so a normal end may show the drop first: a process gives up only once the drop is
``SOURCE_GONE_GRACE_S`` old and everything received so far has been handled.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh

from uwmap.common.errors import EXIT_SOURCE_GONE
from uwmap.common.keys import SOURCE, MissionKeys

log = logging.getLogger("uwmap.liveliness")
SOURCE_GONE_GRACE_S = 0.5  # how long a final tick may trail the source's dropped token
DISCONNECTED_LIMIT_S = 600.0  # a process cut off from everyone waits this long to rejoin
REJOIN_GRACE_S = 5.0  # after a rejoin, how long the source's token may trail the link


class TokenWatch:
    """Follows the liveliness token ``key`` (a liveliness subscriber with history, so a token
    declared before the watch is seen too). Keep the watch referenced while it is needed."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.key = key
        self.seen = threading.Event()  # the token has been alive at least once
        self.gone = threading.Event()  # ... and then dropped
        self._gone_at: float | None = None
        self._lock = threading.Lock()
        self._subscriber = session.liveliness().declare_subscriber(
            key, self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:  # up, or back (after a lost link)
                self.seen.set()
                self._gone_at = None
                self.gone.clear()
            elif self.seen.is_set() and self._gone_at is None:  # DELETE of a token we saw
                self._gone_at = time.monotonic()
                self.gone.set()

    def gone_for(self, seconds: float) -> bool:
        """Whether the token dropped at least ``seconds`` ago."""
        with self._lock:
            gone_at = self._gone_at
        return gone_at is not None and time.monotonic() - gone_at >= seconds

    def undeclare(self) -> None:
        self._subscriber.undeclare()


def source_gone_line(step: int | None, outputs: Path | None) -> str:
    """The one line a process logs when its source went away."""
    at = f"at step {step}" if step is not None else "before step 0"
    written = (
        f"outputs written to {outputs}" if outputs is not None else "no --out: nothing written"
    )
    return f"mission source went away {at} (its liveliness token dropped); {written}"


class SourceWatch(TokenWatch):
    """The mission source's token, as the agents and the shaper watch it. A process whose
    own link is down loses every token at once: that is not the source going away, so it
    waits (up to ``DISCONNECTED_LIMIT_S``) for the network to come back; once its link is
    back, the tokens follow it a moment later (the router sends them when the session's
    declarations are through), so it gives the source's ``REJOIN_GRACE_S`` to reappear."""

    def __init__(self, session: zenoh.Session, keys: MissionKeys) -> None:
        super().__init__(session, keys.alive(SOURCE))
        self.session = session
        self._cut_since: float | None = None
        self._rejoined_at: float | None = None  # the link back, the source's token not yet

    def went_away(self) -> bool:
        """Whether the source dropped its token long enough ago for a trailing final tick,
        while this process could still hear the network."""
        if not self.gone_for(SOURCE_GONE_GRACE_S):
            if self._cut_since is not None:
                log.info("the network is back after %.0f s", time.monotonic() - self._cut_since)
                self._cut_since = self._rejoined_at = None
            return False
        now = time.monotonic()
        if self._connected():
            if self._cut_since is None:
                return True
            if self._rejoined_at is None:
                self._rejoined_at = now
            return now - self._rejoined_at > REJOIN_GRACE_S
        self._rejoined_at = None
        if self._cut_since is None:
            self._cut_since = now
            log.warning(
                "lost the network (no router or peer); waiting up to %.0f s for it",
                DISCONNECTED_LIMIT_S,
            )
        return now - self._cut_since > DISCONNECTED_LIMIT_S

    def _connected(self) -> bool:
        info = self.session.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()))

    def report(self, step: int | None, outputs: Path | None) -> int:
        """Say (in the log) that the source went away; the exit code to return."""
        log.warning("%s", source_gone_line(step, outputs))
        return EXIT_SOURCE_GONE
