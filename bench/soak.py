"""Soak: a large team over a long lockstep mission, and the memory each process holds.

    .venv/bin/python bench/soak.py --robots 16 --steps 1000 --json bench/results/soak.json

Draws a random mission (``uwmap mission random``) of ``--robots`` robots, slows every
robot by ``--speed-factor`` so that its path holds that many times the frames (a random
mission's paths fill a few hundred steps), cuts it to ``--steps`` steps (it is drawn for
``--draw-frames`` frames a robot, so a shorter soak flies the start of the same mission),
runs it with ``uwmap run`` and samples every child's resident memory (VmRSS from /proc)
as the mission goes. Prints and saves, per process, the resident
memory at 25%, 50% and 100% of the mission and its peak (VmHWM), what the resident memory
at the end is made of (anonymous: heaps, Python's objects; file-backed: the libraries;
shared: Zenoh's shared-memory pools), the ratio of the end to the half-way mark (what
memory that grows with the map only keeps near 1-2), the run's figures and its real-time
factor. ``--set``, ``--strategy`` and ``--viewer-off`` go to ``uwmap run`` as they are.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from figures import emit

from uwmap.launch.children import child_commands

REPO = Path(__file__).resolve().parents[1]
SAMPLE_S = 1.0
MARKS = (0.25, 0.5, 1.0)
STEP_LINE = re.compile(rb"step (\d+)/(\d+)")


def _children(pid: int) -> dict[int, str]:
    """pid -> name (``agent_3``, ``shaper``...) of the uwmap processes under ``pid``."""
    out = {}
    for kid, argv in child_commands(pid).items():
        words = [a.decode(errors="replace") for a in argv]
        if "agent" in words and "--robot" in words:
            out[kid] = f"agent_{words[words.index('--robot') + 1]}"
        elif "shaper" in words:
            out[kid] = "shaper"
        elif "source" in words:
            out[kid] = "source"
    return out


SPLIT = ("RssAnon", "RssFile", "RssShmem")  # what VmRSS is the sum of


def _memory_mb(pid: int) -> dict[str, float] | None:
    """VmRSS, VmHWM and the parts of VmRSS (``SPLIT``) of ``pid`` in MB, or None once it
    is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    values = dict(re.findall(r"^(VmRSS|VmHWM|RssAnon|RssFile|RssShmem):\s+(\d+) kB", status, re.M))
    if "VmRSS" not in values:
        return None
    return {key: int(value) / 1024 for key, value in values.items()}


def _sample(
    run: subprocess.Popen, progress: dict, start: float
) -> tuple[dict[str, dict[str, float]], dict[str, float], dict[str, dict[str, float]]]:
    """Every child's resident memory at the marks of the mission, its peak, and the parts
    of its resident memory at the end (``SPLIT``), until ``run`` ends."""
    marks: dict[str, dict[str, float]] = {}
    peaks: dict[str, float] = {}
    split: dict[str, dict[str, float]] = {}
    while run.poll() is None:
        fraction = progress["step"] / progress["of"] if progress["of"] else 0.0
        for pid, name in _children(run.pid).items():
            memory = _memory_mb(pid)
            if memory is None:
                continue
            peaks[name] = max(peaks.get(name, 0.0), memory["VmHWM"])
            for mark in MARKS:
                key = f"{int(mark * 100)}%"
                if fraction >= mark and key not in marks.setdefault(name, {}):
                    marks[name][key] = round(memory["VmRSS"], 1)
                    if mark == 1.0:
                        split[name] = {k: round(memory.get(k, 0.0), 1) for k in SPLIT}
        print(f"\r{progress['step']}/{progress['of']}  {time.monotonic() - start:.0f} s",
              end="", file=sys.stderr, flush=True)  # fmt: skip
        time.sleep(SAMPLE_S)
    return marks, peaks, split


def slowed_mission(robots: int, draw_frames: int, seed: int, speed_factor: float):
    """The soak's mission: ``uwmap mission random --seed SEED --robots ROBOTS --frames
    DRAW_FRAMES``, every robot flying ``speed_factor`` times as fast."""
    from uwmap.mission.random_mission import random_mission

    mission = random_mission(seed, robots=robots, max_frames=draw_frames)
    changed = []
    for robot in mission.robots:
        speed = robot.path.speed_px_per_step * speed_factor
        updated = robot.path.model_copy(update={"speed_px_per_step": speed, "frames": None})
        changed.append(robot.model_copy(update={"path": updated}))
    return mission.model_copy(update={"robots": changed})


def soak_mission(path: Path, robots: int, draw_frames: int, seed: int, speed_factor: float) -> None:
    """Write the soak's mission (``slowed_mission``) to ``path``."""
    from uwmap.mission.loading import mission_to_toml

    path.write_text(mission_to_toml(slowed_mission(robots, draw_frames, seed, speed_factor)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=16)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument(
        "--draw-frames", type=int, default=1000, help="frames a robot the mission is drawn with"
    )
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--speed-factor", type=float, default=0.4)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one mission value, as `uwmap run --set` (repeatable)",
    )
    parser.add_argument("--strategy", help="the strategy flown (default: the mission's)")
    parser.add_argument(
        "--viewer-off", action="store_true", help="the processes log nothing to Rerun"
    )
    parser.add_argument("--json", metavar="OUT", help="also write the figures to this file")
    args = parser.parse_args()
    run_options = [word for item in args.set for word in ("--set", item)]
    run_options += ["--strategy", args.strategy] if args.strategy else []
    run_options += ["--viewer-off"] if args.viewer_off else []
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    uwmap = [sys.executable, "-m", "uwmap.cli"]
    with tempfile.TemporaryDirectory(prefix="uwmap-soak-") as tmp:
        mission = Path(tmp) / "soak.toml"
        soak_mission(mission, args.robots, args.draw_frames, args.seed, args.speed_factor)
        out_dir = Path(tmp) / "run"
        run = subprocess.Popen(
            [*uwmap, "run", "--mission", str(mission), "--set",
             f"clock.max_steps={args.steps}", "--out", str(out_dir), *run_options],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, cwd=REPO,
        )  # fmt: skip
        progress = {"step": 0, "of": None}
        log: list[bytes] = []

        def follow() -> None:
            assert run.stdout is not None
            for chunk in iter(lambda: run.stdout.read1(4096), b""):
                log.append(chunk)
                for step, total in STEP_LINE.findall(chunk):
                    progress["step"], progress["of"] = int(step), int(total)

        reader = threading.Thread(target=follow, daemon=True)
        reader.start()
        start = time.monotonic()
        try:
            marks, peaks, split = _sample(run, progress, start)
        finally:
            if run.poll() is None:  # interrupted: uwmap run stops its children
                run.terminate()
                run.wait(timeout=60)
        reader.join(timeout=5)
        wall_s = time.monotonic() - start
        print(file=sys.stderr)
        metrics_path = out_dir / "metrics.json"
        if run.returncode != 0 or not metrics_path.exists():
            sys.stderr.write(b"".join(log)[-3000:].decode(errors="replace"))
            print(f"uwmap run failed with exit code {run.returncode}", file=sys.stderr)
            return 1
        metrics = json.loads(metrics_path.read_text())
    agents = {n: m for n, m in marks.items() if n.startswith("agent_")}
    ratios = {
        n: round(m["100%"] / m["50%"], 2) for n, m in agents.items() if "50%" in m and "100%" in m
    }
    figures = {
        "robots": args.robots,
        "run_options": run_options,
        "steps": metrics.get("steps"),
        "completed": metrics.get("mission_ended"),
        "wall_s": round(wall_s, 1),
        "realtime_factor": metrics.get("realtime_factor"),
        "position_error_px": metrics["position_error_px"]["mean"],
        "inter_robot_edges": metrics.get("inter_robot_edges"),
        "rss_mb_at": marks,
        "peak_rss_mb": {n: round(v, 1) for n, v in peaks.items()},
        "rss_split_mb_at_end": split,
        "agent_rss_end_over_half": ratios,
        "agent_rss_end_over_half_max": max(ratios.values()) if ratios else None,
        "agent_peak_rss_mb_max": max((peaks[n] for n in agents), default=None),
    }
    emit(figures, Path(args.json) if args.json else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
