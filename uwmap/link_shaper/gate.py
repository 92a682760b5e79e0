"""Step 2 of docs/step-protocol.md: before tick k, wait for every robot's
``DoneReport(robot, k-1, tx_total)`` and for the ``tx_total`` envelopes it announces.

Pure bookkeeping; the process supplies wall-clock time. A robot that has not reported
within the timeout is marked absent and is not waited for again until it reports (its
agent died); a restarted agent reports a new ``boot_id`` and counts its envelopes from 0
again: what arrived from it before is then its earlier processes' (``base``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class _Robot:
    received: int = 0  # envelopes seen on its tx key, well-formed or not
    base: int = 0  # envelopes of earlier incarnations of its agent
    done_step: int | None = None
    tx_total: int = 0
    absent: bool = False
    boot_id: int | None = None


@dataclass(frozen=True)
class Missing:
    """A robot the gate is still waiting for at some step."""

    robot: int
    done_step: int | None
    received: int
    expected: int | None

    def describe(self, step: int) -> str:
        if self.done_step is None or self.done_step < step - 1:
            return f"robot {self.robot} did not report step {step - 1} done"
        return (
            f"robot {self.robot} reported step {step - 1} done but only "
            f"{self.received} of its {self.expected} envelopes arrived"
        )


class StepGate:
    """Decides when a lockstep tick may be processed."""

    def __init__(self, robots: tuple[int, ...], *, open_team: bool = False) -> None:
        self._robots = {robot: _Robot() for robot in robots}
        self._first_tick_seen = False
        # open team: an agent not up at the first tick is waited for once it reports
        self.open_team = open_team
        self._members: set[int] | None = None

    def on_envelope(self, robot: int | None) -> None:
        if robot in self._robots:
            self._robots[robot].received += 1

    def on_done(self, robot: int, step: int, tx_total: int, boot_id: int = 0) -> None:
        state = self._robots.get(robot)
        if state is None:
            return
        if state.boot_id is not None and boot_id != state.boot_id:
            # A new process counts from 0; its envelopes went out before its report (one
            # session, in order), so all that arrived before them is the old ones'.
            state.base = state.received - tx_total
        state.boot_id = boot_id
        state.done_step = step
        state.tx_total = tx_total
        state.absent = False

    def missing(self, step: int) -> list[Missing]:
        """Robots not yet done with ``step - 1``; empty means tick ``step`` may go.
        The first tick the shaper sees waits for nobody: nothing came before it."""
        if not self._first_tick_seen:
            return []
        waiting = []
        for robot, state in self._robots.items():
            joined = self._members is None or robot in self._members
            if state.absent or (self.open_team and state.done_step is None and not joined):
                continue
            if state.done_step is None or state.done_step < step - 1:
                waiting.append(Missing(robot, state.done_step, state.received, None))
            elif state.received < state.base + state.tx_total:
                expected = state.base + state.tx_total
                waiting.append(
                    Missing(
                        robot, state.done_step, state.received - state.base, expected - state.base
                    )
                )
        return waiting

    def processed(self, step: int, alive: set[int] | None = None) -> None:
        """Tick ``step`` was processed; ``alive``: the robots whose agents are up (an open
        team's members are those up at the first tick, and those who report later)."""
        if not self._first_tick_seen and self.open_team:
            self._members = set(alive or ())
        self._first_tick_seen = True

    def give_up(self, robots: list[int], step: int | None = None) -> None:
        """Stop waiting for ``robots``: one that did not report ``step - 1`` until it
        reports again; one that reported it but whose announced envelopes did not all
        arrive is forgiven them (counting goes on from what arrived), else every later
        step would wait the whole timeout for envelopes that will never come."""
        for robot in robots:
            state = self._robots[robot]
            reported = step is not None and state.done_step is not None
            if reported and state.done_step >= step - 1:
                state.base = state.received - state.tx_total
            else:
                state.absent = True
