"""The child processes of a mission: spawned (never forked), logged, watched, stopped."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

# Four agents share two cores: one BLAS thread each avoids oversubscription.
_SINGLE_THREADED = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "PYTHONUNBUFFERED": "1",
}
_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100  # /proc's unit


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen
    stopped: bool = False  # we signalled it: its exit code is ours, not a failure
    excused: bool = False  # its failure was reported and the others go on without it
    restarts: int = 0  # how many times it was started again after dying

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def cpu_seconds(self) -> float | None:
        """The CPU time the child has used so far (all its threads), or None where it
        cannot be read (no /proc, or it has exited)."""
        try:
            fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return None
        # after the command's name: state is field 3, utime and stime fields 14 and 15
        return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS


def interrupt_on_sigterm() -> None:
    """SIGTERM stops a launcher as Ctrl-C does (KeyboardInterrupt), so that it stops its
    children on the way out: they run in sessions of their own, and would outlive it."""

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)


def child_commands(launcher: int) -> dict[int, list[bytes]]:
    """pid -> command line (its argv) of each child of ``launcher`` (Linux: read from /proc);
    empty once the launcher is gone, and a child that ended meanwhile left out."""
    commands: dict[int, list[bytes]] = {}
    try:
        tasks = list(Path(f"/proc/{launcher}/task").iterdir())
        kids = [int(kid) for task in tasks for kid in (task / "children").read_text().split()]
    except OSError:
        return commands
    for kid in kids:
        try:
            commands[kid] = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
    return commands


def agent_pid(launcher: int, robot: int) -> int | None:
    """The pid of robot ``robot``'s agent among the children of ``launcher`` (a ``uwmap
    run``), or None while it has none (for tools that watch a run, such as the restart
    tests and ``bench/restart.py``)."""
    for kid, argv in child_commands(launcher).items():
        if b"agent" in argv and argv[argv.index(b"--robot") + 1] == str(robot).encode():
            return kid
    return None


def uwmap_argv(*args: str) -> list[str]:
    """The command line of a ``uwmap`` subcommand in this interpreter."""
    return [sys.executable, "-m", "uwmap.cli", *args]


def stop_children(children: Sequence[Child], grace_s: float = 10.0) -> None:
    """SIGINT every running one of ``children``, then SIGTERM, then SIGKILL, each after a
    grace time; all of them at once."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [child for child in children if child.returncode is None]
        if not alive:
            return
        for child in alive:
            child.stopped = True
            with contextlib.suppress(ProcessLookupError):
                child.process.send_signal(sig)
        deadline = time.monotonic() + grace_s
        while any(child.returncode is None for child in alive) and time.monotonic() < deadline:
            time.sleep(0.05)


class ProcessGroup:
    """Children started together; the first failure, or the caller, stops them all."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: list[Child] = []
        self.restart_delay_s = 1.0  # before a dead agent is started again (launch/run.py)
        self.agent_restarts = 3  # how often a dead agent is started again

    def start(self, name: str, argv: list[str], *, append: bool = False) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        env = {**os.environ, **_SINGLE_THREADED}
        with log_path.open("ab" if append else "wb") as log:
            process = subprocess.Popen(
                argv,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
            )
        child = Child(name, argv, log_path, process)
        self.children.append(child)
        return child

    def restart(self, child: Child) -> Child:
        """Start ``child`` again with the same command, its log going on in the same file;
        the new child takes its place."""
        with child.log_path.open("ab") as log:
            log.write(f"--- restarted after exit code {child.returncode} ---\n".encode())
        self.children.remove(child)
        again = self.start(child.name, child.argv, append=True)
        again.restarts = child.restarts + 1
        return again

    def failed(self) -> Child | None:
        """The first child that exited with an error, if any (one we stopped did not:
        SIGINT, SIGTERM or SIGKILL from us is no failure of its own)."""
        for child in self.children:
            code = child.returncode
            if code is not None and code != 0 and not child.stopped and not child.excused:
                return child
        return None

    def running(self) -> list[Child]:
        return [child for child in self.children if child.returncode is None]

    def wait(self, names: set[str], timeout_s: float) -> bool:
        """Wait until the named children have exited; False on timeout or a failure."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.failed() is not None:
                return False
            if all(c.returncode is not None for c in self.children if c.name in names):
                return True
            time.sleep(0.05)
        return False

    def stop(self, grace_s: float = 10.0) -> None:
        """SIGINT every running child, then SIGTERM, then SIGKILL, each after a grace time."""
        stop_children(self.children, grace_s)

    @staticmethod
    def tail(child: Child, lines: int = 15) -> str:
        """The last lines a child logged."""
        try:
            with child.log_path.open("r", encoding="utf-8", errors="replace") as log:
                return "".join(deque(log, maxlen=lines))
        except OSError:
            return ""
