"""Restart without loss: the default mission run with ``uwmap run`` without a fault and
once with one agent SIGKILLed at a random step >= 50 and started again by ``uwmap run``;
the figures of both, side by side.

    python bench/restart.py [--seed 1] [--max-steps N] [--out DIR]
    python bench/restart.py --clock realtime [--speedup 5]

In lockstep the clock waits for the killed agent, so it is restarted after a random delay
of up to 30 wall seconds and no mission time is lost. In realtime nothing waits: it is
restarted after a random delay of up to 15 mission seconds (the delay in wall seconds is
that over the speedup; its start-up adds to it) and what it missed is measured (the steps
it caught up). Realtime runs are not bit-repeatable, so the uninterrupted run is made twice
and the spread between those two is reported beside the restarted run's change.

Prints and saves ``DIR/restart.json``: error per robot every way, edge counts, the kill
step, the delay, the replay time the restarted agent logged and the steps it caught up.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from uwmap.common.run_layout import COUNTERS_FILE, METRICS_FILE, input_log_file, logs_dir, robot_dir
from uwmap.launch.children import agent_pid
from uwmap.mission.loading import load_mission
from uwmap.mission.paths import clock_steps, mission_paths
from uwmap.robot_agent.input_log import last_logged_step

UWMAP = [sys.executable, "-m", "uwmap.cli"]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
REPLAYED = re.compile(r"replayed (\d+) steps in ([\d.]+) s")
CAUGHT_UP = re.compile(r"caught up (\d+) missed steps \((\d+) with their deliveries\)")


def run(out_dir: Path, overrides: list[str], *, kill: tuple[int, int, float] | None) -> dict:
    """``uwmap run`` into ``out_dir``; with ``kill`` = (robot, step, delay), SIGKILL that
    robot's agent once its input log reaches the step. The run's metrics and wall time."""
    argv = [*UWMAP, "run", "--out", str(out_dir), "--quiet", *overrides]
    if kill is not None:
        argv += ["--agent-restart-delay", f"{kill[2]:g}"]
    t0 = time.monotonic()
    launcher = subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    killed_at = None
    try:
        if kill is not None:
            robot, step, _ = kill
            log = input_log_file(robot_dir(out_dir, robot))
            while launcher.poll() is None:
                logged = last_logged_step(log)
                if logged is not None and logged >= step:
                    pid = agent_pid(launcher.pid, robot)
                    if pid is not None:
                        os.kill(pid, signal.SIGKILL)
                        killed_at = logged
                        break
                time.sleep(0.005)
        output, _ = launcher.communicate(timeout=3600)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    text = output.decode(errors="replace")
    if launcher.returncode != 0:
        raise SystemExit(f"uwmap run failed ({launcher.returncode}):\n{text[-3000:]}")
    metrics = json.loads((out_dir / METRICS_FILE).read_text())
    result = {"wall_s": round(time.monotonic() - t0, 1), "metrics": metrics, "killed_at": killed_at}
    if kill is not None:
        agent_log = (logs_dir(out_dir) / f"agent_{kill[0]}.log").read_text(errors="replace")
        found = REPLAYED.search(agent_log)
        result["replayed_steps"] = int(found.group(1)) if found else None
        result["replay_s"] = float(found.group(2)) if found else None
        caught = CAUGHT_UP.search(agent_log)
        result["caught_up_steps"] = int(caught.group(1)) if caught else 0
        result["caught_up_with_deliveries"] = int(caught.group(2)) if caught else 0
        result["restart_lines"] = [line for line in text.splitlines() if "restarting" in line]
    return result


def figures(out_dir: Path, result: dict) -> dict:
    m = result["metrics"]
    counters = {
        r: json.loads((robot_dir(out_dir, int(r)) / COUNTERS_FILE).read_text())
        for r in m["per_robot"]
    }
    return {
        "error_mean_px": m["position_error_px"]["mean"],
        "error_px_per_robot": {r: v["position_mean_px"] for r, v in m["per_robot"].items()},
        "inter_robot_edges": m["inter_robot_edges"],
        "edges_per_robot": {r: sum(c["edges_by_kind"].values()) for r, c in counters.items()},
        "wall_s": result["wall_s"],
    }


def change(a: dict, b: dict) -> dict:
    """How far run ``b``'s figures are from run ``a``'s."""
    per_robot = {
        r: round(abs(b["error_px_per_robot"][r] - e) / e, 6)
        for r, e in a["error_px_per_robot"].items()
    }
    return {
        "robot_error_change": per_robot,
        "worst_robot_error_change": max(per_robot.values()),
        "inter_robot_edges": [a["inter_robot_edges"], b["inter_robot_edges"]],
        "same_inter_robot_edges": a["inter_robot_edges"] == b["inter_robot_edges"],
        "same_edges_per_robot": a["edges_per_robot"] == b["edges_per_robot"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--mission", default="paper")
    parser.add_argument("--max-steps", type=int, help="a shorter mission (clock.max_steps)")
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument(
        "--speedup", type=float, default=5.0, help="realtime: clock.realtime_speedup"
    )
    parser.add_argument("--out", type=Path, help="default: a temporary folder")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="restart-bench-"))
    overrides = ["--mission", args.mission, "--set", f"clock.mode={args.clock}"]
    if args.clock == "realtime":
        overrides += ["--set", f"clock.realtime_speedup={args.speedup:g}"]
    if args.max_steps:
        overrides += ["--set", f"clock.max_steps={args.max_steps}"]
    mission = load_mission(args.mission, overrides[3::2])
    steps = clock_steps(mission, list(mission_paths(mission).values()))
    rng = np.random.default_rng(args.seed)
    robot = int(rng.choice(mission.robot_ids))
    step = int(rng.integers(50, max(51, steps - 10)))
    if args.clock == "realtime":  # mission seconds, then the wall seconds they take
        mission_delay = float(np.round(rng.uniform(1.0, 15.0), 1))
        delay = round(mission_delay * mission.clock.step_s / args.speedup, 2)
    else:
        delay = float(np.round(rng.uniform(1.0, 30.0), 1))
        mission_delay = None
    print(f"{args.clock}: kill agent {robot} at step {step} of {steps}, restart after {delay} s")
    plain = run(out / "uninterrupted", overrides, kill=None)
    a = figures(out / "uninterrupted", plain)
    again = None
    if args.clock == "realtime":
        again = figures(out / "uninterrupted-2", run(out / "uninterrupted-2", overrides, kill=None))
    restarted = run(out / "restarted", overrides, kill=(robot, step, delay))
    b = figures(out / "restarted", restarted)
    summary = {
        "seed": args.seed,
        "mission": args.mission,
        "clock": args.clock,
        "speedup": args.speedup if args.clock == "realtime" else None,
        "steps": steps,
        "killed_robot": robot,
        "kill_step": restarted["killed_at"],
        "restart_delay_wall_s": delay,
        "restart_delay_mission_s": mission_delay,
        "replayed_steps": restarted.get("replayed_steps"),
        "replay_s": restarted.get("replay_s"),
        "caught_up_steps": restarted.get("caught_up_steps"),
        # mission time it was away: the steps it ran as catch-up steps
        "absent_mission_s": restarted.get("caught_up_steps", 0) * mission.clock.step_s,
        "caught_up_with_deliveries": restarted.get("caught_up_with_deliveries"),
        "uninterrupted": a,
        "uninterrupted_again": again,
        "restarted": b,
        "restarted_against_uninterrupted": change(a, b),
        "uninterrupted_again_against_uninterrupted": change(a, again) if again else None,
        "restarted_against_uninterrupted_again": change(again, b) if again else None,
        "restart_lines": restarted.get("restart_lines"),
    }
    (out / "restart.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"saved {out / 'restart.json'}")


if __name__ == "__main__":
    main()
