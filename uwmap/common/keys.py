"""Zenoh key expressions of a mission, defined once for every process.

Everything of one mission lives under ``uw/<mission>/`` so two missions can share a
Zenoh network. Truth topics are published by the source for evaluation only; agents
never subscribe to them.
"""

from dataclasses import dataclass

PREFIX = "uw"
# the processes' names in their liveliness tokens (``alive/<name>``)
SOURCE = "source"
SHAPER = "shaper"


def agent_process(robot: int) -> str:
    """The liveliness name of robot ``robot``'s agent."""
    return f"agent/{robot}"


def waited_processes(robot_ids: list[int]) -> list[str]:
    """What must be up before step 0: every agent, then the shaper."""
    return [agent_process(robot) for robot in robot_ids] + [SHAPER]


@dataclass(frozen=True)
class MissionKeys:
    """Key expressions of one mission."""

    mission: str

    def _key(self, *leaves: object) -> str:
        return "/".join([PREFIX, self.mission, *map(str, leaves)])

    @property
    def mission_all(self) -> str:
        """Every key of the mission."""
        return self._key("**")

    @property
    def clock(self) -> str:
        return self._key("clock")

    def camera(self, robot: int) -> str:
        return self._key("camera", robot)

    def camera_missed(self, robot: int) -> str:
        """The source's queryable of ``robot``'s recent frames, for its restarted agent."""
        return self._key("camera", robot, "missed")

    def truth(self, robot: int) -> str:
        return self._key("truth", robot)

    def modem_tx(self, robot: int) -> str:
        """What ``robot`` hands its modem (the link shaper subscribes)."""
        return self._key("modem", robot, "tx")

    def modem_rx(self, robot: int) -> str:
        """What the link shaper delivers to ``robot``."""
        return self._key("modem", robot, "rx")

    def modem_missed(self, robot: int) -> str:
        """The shaper's queryable of what it recently delivered to ``robot`` (backlog
        reports and envelopes per step), for its restarted agent."""
        return self._key("modem", robot, "missed")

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

    def claim(self, robot: int, stage: str = "*", nonce: str = "*") -> str:
        """Liveliness token of an agent claiming robot ``robot`` (``uwmap agent --robot
        auto``) at ``stage`` (``try``, then ``held``); ``nonce`` tells claimants apart."""
        return self._key("claim", robot, stage, nonce)

    @property
    def claim_all(self) -> str:
        return self._key("claim", "**")

    # --- parsing: the inverse of the keys above -------------------------------------------

    def _leaves(self, key: str) -> list[str] | None:
        prefix = self._key("")
        return key.removeprefix(prefix).split("/") if key.startswith(prefix) else None

    def robot_of(self, key: str) -> int | None:
        """The robot a per-robot key names (``camera/<r>``, ``modem/<r>/tx``, ...), or None
        for a key of another mission or without a robot."""
        leaves = self._leaves(key)
        if not leaves or len(leaves) < 2 or not leaves[1].isdigit():
            return None
        return int(leaves[1]) if leaves[0] in ("camera", "truth", "modem", "agent") else None

    def process_of(self, alive_key: str) -> str | None:
        """The process a liveliness key names (``alive/agent/2`` -> ``agent/2``), or None."""
        leaves = self._leaves(alive_key)
        if not leaves or leaves[0] != "alive" or not "".join(leaves[1:]):
            return None
        return "/".join(leaves[1:])
