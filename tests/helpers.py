"""Small helpers shared by the tests (imported as ``helpers``: pytest puts tests/ on the path).

- ``wait_until``: the one polling loop;
- ``run_uwmap`` (and ``run_python``): ``uwmap <command> ...`` as a subprocess, to its end
  (a CompletedProcess);
- ``UwmapProcesses``: ``uwmap`` processes started together, each logging to a file, stopped
  (SIGINT, then SIGKILL) and waited for however the test ends;
- ``PrivateZenoh``: a Zenoh network of the test's own, on a free loopback port without
  multicast scouting, and ``AliveTokens``, the processes of a mission whose tokens are up;
- ``crossing_mission``: a small two-robot mission whose paths cross, as TOML;
- ``rrd_rows``: what a Rerun recording holds, counted.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from uwmap.common.connection import ConnectionOptions, free_tcp_port
from uwmap.common.keys import MissionKeys
from uwmap.launch.children import agent_pid  # noqa: F401 (the tests import it from here)

UWMAP = (sys.executable, "-m", "uwmap.cli")
# Several processes share two cores: one BLAS thread each, and logs as they are written.
CHILD_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "PYTHONUNBUFFERED": "1",
}


def wait_until(
    condition: Callable[[], object],
    timeout_s: float,
    *,
    give_up: Callable[[], object] | None = None,
) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes (or ``give_up`` holds);
    its last value, as bool."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        if give_up is not None and give_up():
            break
        time.sleep(0.01)
    return bool(condition())


def child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a child process: ours, single-threaded BLAS, then ``extra``."""
    return {**os.environ, **CHILD_ENV, **(extra or {})}


def run_python(
    *args: str,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    timeout_s: float = 120.0,
) -> subprocess.CompletedProcess[str]:
    """``python *args`` (this interpreter) in a subprocess, to its end: its exit code,
    stdout and stderr (text)."""
    return subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        env=child_env(env),
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        timeout=timeout_s,
    )


def run_uwmap(
    *args: str,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    timeout_s: float = 120.0,
) -> subprocess.CompletedProcess[str]:
    """``uwmap *args`` in a subprocess, to its end (see ``run_python``)."""
    return run_python(*UWMAP[1:], *args, env=env, cwd=cwd, timeout_s=timeout_s)


class UwmapProcesses:
    """Processes a test starts together, as a context manager: leaving it (the test passed
    or failed) SIGINTs those still running, kills what is left after ``grace_s`` and
    waits for every exit. Each child's output (stdout and stderr) goes to
    ``<log_dir>/<name>.log``; ``logs()`` tails them for assertion messages."""

    def __init__(
        self,
        log_dir: Path,
        *,
        common: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
        grace_s: float = 20.0,
    ) -> None:
        self.log_dir = Path(log_dir)
        self.common = list(common)  # appended to every ``start``: --mission, the network
        self.env = child_env(env)
        self.grace_s = grace_s
        self.procs: dict[str, subprocess.Popen] = {}

    def __enter__(self) -> UwmapProcesses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, name: str, *args: str) -> subprocess.Popen:
        """``uwmap *args *common`` as the child ``name``."""
        return self.start_argv(name, [*UWMAP, *args, *self.common])

    def start_argv(self, name: str, argv: Sequence[str]) -> subprocess.Popen:
        """Any command line as the child ``name`` (same log, environment and stop)."""
        assert name not in self.procs, f"{name} started twice"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with self.log_path(name).open("wb") as log:  # the child keeps its own descriptor
            proc = subprocess.Popen(
                list(argv),
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=self.env,
            )
        self.procs[name] = proc
        return proc

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{name}.log"

    def log(self, name: str) -> str:
        """Everything child ``name`` has written so far."""
        try:
            return self.log_path(name).read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return ""

    def logs(self, tail_chars: int = 3000) -> dict[str, str]:
        """The end of every child's log, by name (for assertion messages)."""
        return {name: self.log(name)[-tail_chars:] for name in self.procs}

    def returncodes(self) -> dict[str, int | None]:
        return {name: proc.poll() for name, proc in self.procs.items()}

    def failed(self) -> dict[str, int]:
        """The children that exited with an error, and their codes."""
        return {name: code for name, code in self.returncodes().items() if code not in (None, 0)}

    def exited(self, names: Sequence[str] | None = None) -> bool:
        """Whether the named children (default: all) have exited."""
        return all(self.procs[n].poll() is not None for n in (names or self.procs))

    def wait_for(
        self,
        condition: Callable[[], object],
        timeout_s: float,
        what: str,
        *,
        fail_on_error_exit: bool = True,
    ) -> None:
        """``wait_until(condition)``; an AssertionError naming ``what``, with the logs, if
        it does not hold in time or (unless told otherwise) a child exits with an error."""
        give_up = self.failed if fail_on_error_exit else None
        if wait_until(condition, timeout_s, give_up=give_up):
            return
        failed = self.failed()
        why = f"{failed} exited while waiting" if failed else f"timed out after {timeout_s:g} s"
        raise AssertionError(f"waiting for {what}: {why}; logs: {self.logs()}")

    def wait_all(self, timeout_s: float) -> dict[str, int | None]:
        """Wait until every child has exited (whatever its code); the exit codes."""
        self.wait_for(self.exited, timeout_s, "every process to exit", fail_on_error_exit=False)
        return self.returncodes()

    def stop(self) -> None:
        """SIGINT the children still running, SIGKILL those left after ``grace_s``, and
        wait for every exit."""
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.grace_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@dataclass(frozen=True)
class PrivateZenoh:
    """A Zenoh network of one test: the test's session listens on ``endpoint`` (a free
    loopback port), every process connects to it, nobody scouts by multicast; so tests
    and runs on one machine never meet."""

    endpoint: str

    @classmethod
    def on_free_port(cls) -> PrivateZenoh:
        return cls(f"tcp/127.0.0.1:{free_tcp_port()}")

    @property
    def listen(self) -> ConnectionOptions:
        """The options of the session that listens (the test's, usually)."""
        return ConnectionOptions(listen=(self.endpoint,), multicast_scouting=False)

    @property
    def connect(self) -> ConnectionOptions:
        """The options of a session that joins it."""
        return ConnectionOptions(connect=(self.endpoint,), multicast_scouting=False)

    def child_args(self) -> list[str]:
        """The flags of a ``uwmap`` process that joins it (and listens on a port of its
        own, as ``uwmap run`` starts its children)."""
        return ConnectionOptions(
            connect=(self.endpoint,), listen=("tcp/127.0.0.1:0",), multicast_scouting=False
        ).to_args()

    def open(self, *, listening: bool = True):  # -> zenoh.Session (a context manager)
        """A session on this network: the one that listens, or one that joins."""
        from uwmap.common.session import open_session

        return open_session(self.listen if listening else self.connect)


class AliveTokens:
    """The processes of a mission whose liveliness tokens are up (``agent/2``, ``shaper``),
    followed from ``session`` for as long as the ``with`` block lasts."""

    def __init__(self, session: object, keys: MissionKeys) -> None:
        self.keys = keys
        self._session = session
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._subscriber = None

    def _on_sample(self, sample: object) -> None:
        name = self.keys.process_of(str(sample.key_expr))  # type: ignore[attr-defined]
        if name is None:
            return
        up = str(sample.kind).endswith("PUT")  # type: ignore[attr-defined]
        with self._lock:
            (self._alive.add if up else self._alive.discard)(name)

    def __enter__(self) -> AliveTokens:
        self._subscriber = self._session.liveliness().declare_subscriber(  # type: ignore[attr-defined]
            self.keys.alive_all, self._on_sample, history=True
        )
        return self

    def __exit__(self, *exc: object) -> None:
        self._subscriber.undeclare()  # type: ignore[union-attr]

    @property
    def names(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def up(self, *processes: str) -> bool:
        """Whether every one of ``processes`` is alive now."""
        return set(processes) <= self.names


@contextlib.contextmanager
def subscriptions(
    session: object, handlers: Mapping[str, Callable[[object], None]]
) -> Iterator[list]:
    """Subscribers on ``session`` for ``{key expression: callback}``, undeclared on leaving."""
    subs = [session.declare_subscriber(k, f) for k, f in handlers.items()]  # type: ignore[attr-defined]
    try:
        yield subs
    finally:
        for sub in subs:
            sub.undeclare()


def rrd_rows(reader: object, store: object) -> dict[str, Counter[str]]:
    """entity path -> non-null rows per column, over every chunk of a recording store."""
    rows: dict[str, Counter[str]] = {}
    for chunk in reader.stream(store=store):  # type: ignore[attr-defined]
        batch = chunk.to_record_batch()
        per = rows.setdefault(chunk.entity_path, Counter())
        for name in batch.schema.names:
            per[name] += len(batch) - batch.column(name).null_count
    return rows


__all__ = [
    "CHILD_ENV",
    "UWMAP",
    "AliveTokens",
    "PrivateZenoh",
    "UwmapProcesses",
    "child_env",
    "rrd_rows",
    "run_python",
    "run_uwmap",
    "subscriptions",
    "wait_until",
]


def crossing_mission(
    name: str,
    cache_dir: Path,
    *,
    speed_px_per_step: float,
    frames: int,
    clock: str = 'mode = "lockstep"\ndone_timeout_s = 30.0',
) -> str:
    """A two-robot mission over a small generated scene: robot 1 flies east, robot 2 south,
    their paths crossing at the centre; ``clock`` is the body of its ``[clock]`` table."""
    robots = ""
    for robot, waypoints in (
        (1, "[[160.0, 512.0], [900.0, 512.0]]"),
        (2, "[[512.0, 160.0], [512.0, 900.0]]"),
    ):
        robots += (
            f'[[robots]]\nid = {robot}\n[robots.path]\nkind = "waypoints"\n'
            f"waypoints_px = {waypoints}\nspeed_px_per_step = {speed_px_per_step}\n"
            f"frames = {frames}\n"
        )
    return (
        f'name = "{name}"\n[scene]\nwidth_px = 1024\nheight_px = 1024\nseed = 5\n'
        f'cache_dir = "{cache_dir}"\n[strategy]\nname = "multi"\n[clock]\n{clock}\n{robots}'
    )
