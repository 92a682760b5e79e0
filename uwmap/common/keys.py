"""Zenoh key expressions of a mission, defined once for every process.

Everything of one mission lives under ``uw/<mission>/`` so two missions can share a
Zenoh network. Truth topics are published by the source for evaluation only; agents
never subscribe to them.
"""

from dataclasses import dataclass

PREFIX = "uw"


@dataclass(frozen=True)
class MissionKeys:
    """Key expressions of one mission."""

    mission: str

    def _key(self, *leaves: object) -> str:
        return "/".join([PREFIX, self.mission, *map(str, leaves)])

    @property
    def clock(self) -> str:
        return self._key("clock")

    def camera(self, robot: int) -> str:
        return self._key("camera", robot)

    def truth(self, robot: int) -> str:
        return self._key("truth", robot)

    def modem_tx(self, robot: int) -> str:
        """What ``robot`` hands its modem (the link shaper subscribes)."""
        return self._key("modem", robot, "tx")

    def modem_rx(self, robot: int) -> str:
        """What the link shaper delivers to ``robot``."""
        return self._key("modem", robot, "rx")

    @property
    def modem_tx_all(self) -> str:
        return self._key("modem", "*", "tx")

    @property
    def modem_stats(self) -> str:
        return self._key("modem", "stats")

    def modem_backlog(self, robot: int) -> str:
        """The shaper's report of ``robot``'s queued bytes per channel (flow control)."""
        return self._key("modem", robot, "backlog")

    def agent_done(self, robot: int) -> str:
        return self._key("agent", robot, "done")

    @property
    def agent_done_all(self) -> str:
        return self._key("agent", "*", "done")

    def alive(self, process: str) -> str:
        """Liveliness token of one process, e.g. ``source``, ``shaper``, ``agent/2``."""
        return self._key("alive", process)

    @property
    def alive_all(self) -> str:
        return self._key("alive", "**")
