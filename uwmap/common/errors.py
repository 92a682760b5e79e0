"""The project's one exception base, caught once at the command line."""


class UwmapError(Exception):
    """Base of every error the user should see as one line, without a traceback."""


class MissionError(UwmapError):
    """A mission file or an override is invalid; the message names the key and what is allowed."""


class WireError(UwmapError):
    """A received message is malformed. ``reason`` is a short stable tag to count by."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)
