"""The ``uwmap`` command line: quick to start (only the command's module is imported, and
no heavy library before it runs), its exit codes, each one with one line on stderr."""

from __future__ import annotations

import pytest
from helpers import PrivateZenoh, run_python, run_uwmap

from uwmap.cli import COMMANDS, main
from uwmap.common.errors import EXIT_OK, EXIT_TIMEOUT, EXIT_USAGE

HEAVY = ("zenoh", "cv2", "matplotlib", "rerun", "gtsam", "pydantic")
IMPORTED_BY = """
import sys
from uwmap.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as stop:  # --version and --help exit through argparse
    code = stop.code
print("MODULES", *sorted(sys.modules))
sys.exit(code)
"""


def imported_by(*args: str) -> set[str]:
    """The modules a process running ``uwmap *args`` has imported at its end."""
    done = run_python("-c", IMPORTED_BY, *args, timeout_s=60)
    assert done.returncode == EXIT_OK, done.stderr
    line = next(line for line in done.stdout.splitlines() if line.startswith("MODULES "))
    return set(line.split()[1:])


def _top_level(modules: set[str]) -> set[str]:
    return {name.split(".")[0] for name in modules}


def test_version_imports_no_heavy_library_and_no_command() -> None:
    modules = imported_by("--version")
    assert "uwmap.cli" in modules
    assert not _top_level(modules) & set(HEAVY), sorted(_top_level(modules) & set(HEAVY))
    assert not {module for module, _ in COMMANDS.values()} & modules


def test_agent_help_imports_its_command_only_and_no_zenoh_nor_mapping_library() -> None:
    modules = imported_by("agent", "--help")
    heavy = _top_level(modules) & {"zenoh", "gtsam", "cv2", "rerun"}
    assert not heavy, sorted(heavy)
    commands = {module for module, _ in COMMANDS.values()} & modules
    assert commands == {"uwmap.robot_agent.cmd_agent"}, commands


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_commands_help_ends_with_its_exit_codes(command: str, capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    assert stop.value.code == EXIT_OK
    block = capsys.readouterr().out.rstrip("\n").split("\n\n")[-1].splitlines()
    assert block[0] == "exit codes:", block
    codes = [int(row.split()[0]) for row in block[1:]]
    assert codes == sorted(codes) and EXIT_OK in codes and EXIT_USAGE in codes, block


def _one_line(stderr: str) -> str:
    assert stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    return stderr.strip()


def test_a_bad_mission_key_is_exit_2_and_one_line(tmp_path) -> None:
    mission = tmp_path / "old.toml"  # a top-level seed: valid once, not any more
    mission.write_text(
        "seed = 1\n[[robots]]\nid = 1\n[robots.path]\nwaypoints_px = [[300, 300], [900, 300]]\n"
    )
    shown = run_uwmap("mission", "show", str(mission))
    assert shown.returncode == EXIT_USAGE
    assert "seed: unknown key; allowed: camera" in _one_line(shown.stderr)
    source = run_uwmap("source", "--set", "clock.nope=1")
    assert source.returncode == EXIT_USAGE
    assert _one_line(source.stderr).startswith("uwmap source: error: ")
    assert "clock.nope: unknown key" in source.stderr


def test_a_cfg_that_is_not_key_value_is_exit_2_and_one_line() -> None:
    done = run_uwmap("source", "--cfg", "nonsense")
    assert done.returncode == EXIT_USAGE
    assert "--cfg 'nonsense': expected KEY:VALUE" in _one_line(done.stderr)


def test_a_cfg_zenoh_refuses_is_exit_2_and_one_line() -> None:
    # should Zenoh take it after all, the source gives up at once: nobody is there
    done = run_uwmap(
        "source",
        "--cfg",
        "no/such/key:1",
        "--set",
        "clock.done_timeout_s=1",
        "--no-multicast-scouting",
        "--listen",
        "tcp/127.0.0.1:0",
    )
    assert done.returncode == EXIT_USAGE, done.stderr
    line = _one_line(done.stderr)
    assert line.startswith("uwmap source: error: --cfg no/such/key:1: Zenoh refused it"), line


def test_a_source_whose_processes_never_come_is_exit_4_and_one_line() -> None:
    done = run_uwmap(
        "source",
        "--set",
        "clock.done_timeout_s=0.5",
        "--no-multicast-scouting",
        "--listen",
        PrivateZenoh.on_free_port().endpoint,
    )
    assert done.returncode == EXIT_TIMEOUT, done.stderr
    line = _one_line(done.stderr)
    assert line.startswith("uwmap source: error: no sign of agent/1, agent/2"), line
    assert "shaper after 0.5 s (clock.done_timeout_s)" in line


def test_an_interrupt_while_an_extension_initialises_is_exit_130_not_a_traceback(
    monkeypatch,
) -> None:
    """SIGINT during gtsam's import (the launcher stopping a child that is starting) comes
    out as that extension's ImportError, caused by the KeyboardInterrupt."""
    from uwmap.common.errors import EXIT_INTERRUPTED
    from uwmap.robot_agent import cmd_agent

    def interrupted_import(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as stop:
            raise ImportError("initialization failed") from stop

    monkeypatch.setattr(cmd_agent, "run", interrupted_import)
    assert main(["agent", "--robot", "1"]) == EXIT_INTERRUPTED

    def broken_import(args):
        raise ImportError("no module named gtsam")

    monkeypatch.setattr(cmd_agent, "run", broken_import)
    with pytest.raises(ImportError, match="no module named gtsam"):
        main(["agent", "--robot", "1"])
