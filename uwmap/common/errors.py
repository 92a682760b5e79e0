"""The project's one exception base, caught once at the command line, and the exit codes.

Every command returns one of these codes; each lists the ones it can return in its
``--help``. 2 is kept for what the user typed or wrote (an argument, a mission file):
failures while running have codes of their own.
"""

EXIT_OK = 0
EXIT_FAILURE = 1  # a runtime failure: a process of the run failed, a file could not be written
EXIT_USAGE = 2  # a bad argument or mission
EXIT_SOURCE_GONE = 3  # an agent or the shaper whose source went away without its final tick
EXIT_TIMEOUT = 4  # the processes of a mission did not come up, answer or finish in time
EXIT_INTERRUPTED = 130  # SIGINT or SIGTERM (128 + SIGINT, as shells report it)

EXIT_CODE_TEXT = {
    EXIT_OK: "done",
    EXIT_FAILURE: "a runtime failure (the message names it)",
    EXIT_USAGE: "a bad argument or mission",
    EXIT_SOURCE_GONE: "the source went away without its final tick; outputs written so far",
    EXIT_TIMEOUT: "other processes of the mission did not come up, answer or finish in time",
    EXIT_INTERRUPTED: "interrupted (SIGINT/SIGTERM)",
}


def exit_codes_epilog(codes: dict[int, str | None]) -> str:
    """The ``exit codes:`` block of a command's ``--help``; None takes the common text."""
    rows = [f"  {code:<4} {text or EXIT_CODE_TEXT[code]}" for code, text in sorted(codes.items())]
    return "exit codes:\n" + "\n".join(rows)


class UwmapError(Exception):
    """Base of every error the user should see as one line, without a traceback."""

    exit_code = EXIT_FAILURE


class UsageError(UwmapError):
    """What the user gave is not usable (an argument, a mission); the message says why."""

    exit_code = EXIT_USAGE


class MissionError(UsageError):
    """A mission file or an override is invalid; the message names the key and what is allowed."""


class WaitTimeout(UwmapError):
    """Other processes of the mission did not come up, answer or finish in time."""

    exit_code = EXIT_TIMEOUT


class WireError(UwmapError):
    """A received message is malformed. ``reason`` is a short stable tag to count by."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)
