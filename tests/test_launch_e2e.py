"""`uwmap run` end to end: every process spawned, the run folder complete, the figures
repeatable in lockstep, and evo's APE agreeing with our evaluation."""

import json
import tomllib

import numpy as np
import pytest
from helpers import run_uwmap

from uwmap.common.run_layout import (
    BANDWIDTH_PLOT,
    ERRORS_PLOT,
    GRAPH_FILE,
    LINK_STATS_FILE,
    METRICS_FILE,
    MISSION_FILE,
    REPORT_FILE,
    robot_dir,
    trajectory_file,
    truth_file,
)

pytestmark = pytest.mark.slow

SHORT = ["--set", "clock.max_steps=90", "--quiet"]
TIMING = {"wall_s", "realtime_factor"}


def run_mission(out_dir, *, where: str) -> dict:
    """``uwmap run``, its folder given ``where="--out"`` or as the mission's ``output.dir``
    (no --out); run in an empty folder, so nothing lands in a default ``runs/``."""
    cwd = out_dir.parent / f"{out_dir.name}_cwd"
    cwd.mkdir(parents=True)
    given = ["--out", str(out_dir)] if where == "--out" else ["--set", f"output.dir={out_dir}"]
    result = run_uwmap("run", *given, *SHORT, cwd=cwd, timeout_s=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "report:" in result.stdout
    assert list(cwd.iterdir()) == [], "the run went where it was told"
    return json.loads((out_dir / METRICS_FILE).read_text())


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The same mission twice: once with --out, once with output.dir and no --out."""
    root = tmp_path_factory.mktemp("runs")
    first = run_mission(root / "a", where="--out")
    second = run_mission(root / "b", where="output.dir")
    return root / "a", first, second


def test_run_folder_holds_every_output(two_runs):
    out_dir, metrics, _ = two_runs
    for name in (
        MISSION_FILE,
        METRICS_FILE,
        REPORT_FILE,
        ERRORS_PLOT,
        BANDWIDTH_PLOT,
        LINK_STATS_FILE,
    ):
        assert (out_dir / name).stat().st_size > 0, name
    for robot in (1, 2, 3):
        folder = robot_dir(out_dir, robot)
        assert (folder / GRAPH_FILE).stat().st_size > 0
        assert trajectory_file(folder, robot).stat().st_size > 0
        assert truth_file(out_dir, robot).stat().st_size > 0
    assert metrics["strategy"] == "multi"
    assert metrics["steps"] == 90
    assert metrics["link"]["over_capacity_steps"] == 0
    assert metrics["link"]["max_bytes_per_channel_step"] <= 600
    assert metrics["inter_robot_edges"] > 0


def test_without_out_the_run_folder_is_the_missions_output_dir(two_runs):
    out_dir = two_runs[0].parent / "b"  # run_mission found its metrics there
    for name in (MISSION_FILE, REPORT_FILE, LINK_STATS_FILE):
        assert (out_dir / name).stat().st_size > 0, name
    assert tomllib.loads((out_dir / MISSION_FILE).read_text())["output"]["dir"] == str(out_dir)


def test_lockstep_runs_repeat_exactly(two_runs):
    _, first, second = two_runs
    strip = lambda m: {k: v for k, v in m.items() if k not in TIMING}  # noqa: E731
    assert strip(first) == strip(second)


def test_evo_ape_agrees_with_our_position_error(two_runs):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    out_dir, ours, _ = two_runs
    errors, counts = [], []
    for owner in (1, 2, 3, 4):
        path, truth = trajectory_file(robot_dir(out_dir, 1), owner), truth_file(out_dir, owner)
        if not truth.exists():  # a robot known only by its Start: not flown yet
            continue
        reference = file_interface.read_tum_trajectory_file(str(truth))
        estimate = file_interface.read_tum_trajectory_file(str(path))
        reference, estimate = sync.associate_trajectories(reference, estimate, max_diff=1e-3)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((reference, estimate))  # no alignment: start poses are known
        errors.append(ape.get_statistic(metrics.StatisticsType.mean))
        counts.append(estimate.num_poses)
    evo_mean = float(np.average(errors, weights=counts))
    assert evo_mean == pytest.approx(ours["per_robot"]["1"]["position_mean_px"], rel=0.01)


def test_children_we_stop_are_not_reported_as_failed(tmp_path):
    import sys

    from uwmap.launch.children import ProcessGroup

    group = ProcessGroup(tmp_path)
    group.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    group.start("fails", [sys.executable, "-c", "raise SystemExit(1)"])
    assert group.wait({"fails"}, 30) is False  # its own failure
    assert group.failed().name == "fails"
    group.stop(grace_s=5)
    assert group.children[0].returncode not in (None, 0)  # stopped by us ...
    assert group.failed().name == "fails"  # ... and not the failure named
    other = ProcessGroup(tmp_path / "b")
    other.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    other.stop(grace_s=5)
    assert other.failed() is None


def test_a_child_that_finds_the_mission_bad_stops_the_run_with_its_error_not_restarts(
    tmp_path,
):
    """Exit 2 is a bad mission or flag (found as the child starts): starting that agent
    again would fail the same way, so the run stops with the child's own line, as exit 2."""
    import sys

    from uwmap.common.errors import EXIT_USAGE, UsageError
    from uwmap.launch.children import ProcessGroup
    from uwmap.launch.run import AGENT_CHILD_PREFIX, _check_children

    group = ProcessGroup(tmp_path)
    group.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    says = "import sys; print('uwmap agent: error: link.team_key_file: too short'); sys.exit(2)"
    group.start(f"{AGENT_CHILD_PREFIX}1", [sys.executable, "-c", says])
    assert group.wait({f"{AGENT_CHILD_PREFIX}1"}, 30) is False
    with pytest.raises(UsageError, match="agent.*1: link.team_key_file: too short") as error:
        _check_children(group, started=True)
    assert error.value.exit_code == EXIT_USAGE
    assert len(group.children) == 2 and group.children[1].restarts == 0  # not started again
    assert group.children[0].returncode is not None  # the others are stopped


def test_the_run_waits_for_children_still_writing_and_gives_up_on_idle_ones(tmp_path, monkeypatch):
    """After the mission's end children that keep working (their CPU time grows, even if
    each only a little) are waited for past the timeout; one that only sleeps is named once
    the timeout passes."""
    import sys
    import time

    from uwmap.common.errors import WaitTimeout
    from uwmap.launch import run
    from uwmap.launch.children import ProcessGroup

    monkeypatch.setattr(run, "SHUTDOWN_TIMEOUT_S", 1.0)
    monkeypatch.setattr(run, "BUSY_SAMPLE_S", 0.5)
    monkeypatch.setattr(run, "BUSY_CPU_S", 0.1)
    busy = "import time\nend = time.time() + 4\nwhile time.time() < end: pass"
    group = ProcessGroup(tmp_path / "busy")
    group.start("writer", [sys.executable, "-c", busy])
    start = time.monotonic()
    run._wait_for_exit(group)
    assert time.monotonic() - start > 3 and group.children[0].returncode == 0

    # children that share few cores each get little, and together still work
    slowed = (
        "import time\nend = time.time() + 4\nwhile time.time() < end:\n"
        "    t = time.time()\n    while time.time() - t < 0.003: pass\n    time.sleep(0.017)"
    )  # about 0.075 s of CPU in each 0.5 s sample, under BUSY_CPU_S
    shared = ProcessGroup(tmp_path / "shared")
    for k in range(3):
        shared.start(f"writer-{k}", [sys.executable, "-c", slowed])
    start = time.monotonic()
    run._wait_for_exit(shared)
    assert time.monotonic() - start > 3
    assert all(child.returncode == 0 for child in shared.children)

    idle = ProcessGroup(tmp_path / "idle")
    idle.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    start = time.monotonic()
    try:
        with pytest.raises(WaitTimeout, match="without work.*: sleeper"):
            run._wait_for_exit(idle)
        assert time.monotonic() - start < 10
    finally:
        idle.stop(grace_s=1.0)


def test_a_terminated_run_stops_its_children(tmp_path):
    """SIGTERM to ``uwmap run`` stops the processes it started (they run in sessions of
    their own, so nothing else would)."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from helpers import child_env, wait_until

    def children_of(pid: int) -> list[int]:
        try:
            tasks = Path(f"/proc/{pid}/task").iterdir()
            return [int(c) for t in tasks for c in (t / "children").read_text().split()]
        except OSError:
            return []

    run = subprocess.Popen(
        [sys.executable, "-m", "uwmap.cli", "run", "--quiet", "--out", str(tmp_path / "run")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=child_env(),
    )
    try:
        assert wait_until(lambda: len(children_of(run.pid)) >= 6, 60), "children did not start"
        started = children_of(run.pid)
        time.sleep(2)
        run.send_signal(signal.SIGTERM)
        assert run.wait(timeout=60) == 130  # interrupted
        assert wait_until(lambda: not any(Path(f"/proc/{p}").exists() for p in started), 30)
    finally:
        if run.poll() is None:
            run.kill()
