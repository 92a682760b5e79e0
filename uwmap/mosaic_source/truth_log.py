"""The source's record of a run: what it published as the truth, written into the run
folder it is given, so that any run (``uwmap run``, or processes started by hand) can be
evaluated from its folder alone (``uwmap report DIR``).

    <run>/mission.toml       the mission as the source flew it
    <run>/truth/robot_<r>.tum each robot's true trajectory (TUM, time = the frame's)
    <run>/clock.json         the steps run, mission and wall seconds, whether it ended;
                             written last, once the other processes have gone (their
                             outputs are in), so its presence says the run is complete
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from uwmap.common.errors import UwmapError
from uwmap.common.run_layout import CLOCK_FILE, mission_file, truth_file
from uwmap.common.tum import read_vertex_poses, write_tum
from uwmap.common.wire import TruthPose
from uwmap.mission.loading import mission_to_toml
from uwmap.mission.model import Mission

Poses = dict[tuple[int, int], tuple[float, float, float]]


class TruthLog:
    """Collects the truth as it is published and writes it at the mission's end."""

    def __init__(self, out_dir: Path, mission: Mission) -> None:
        self.out_dir = Path(out_dir)
        self.mission = mission
        self.poses: list[TruthPose] = []
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / CLOCK_FILE).unlink(missing_ok=True)  # a previous run's: not this one's
        mission_file(self.out_dir).write_text(mission_to_toml(mission), encoding="utf-8")

    def add(self, pose: TruthPose) -> None:
        self.poses.append(pose)

    def close(
        self, *, steps: int, wall_s: float, ended: bool, still_running: Sequence[str] = ()
    ) -> None:
        """Write every robot's trajectory and the clock's summary (``ended``: the clock
        ran to the mission's last step, not stopped early; ``still_running``: processes
        that had not gone when it was written)."""
        step_s = self.mission.clock.step_s
        for robot in self.mission.robot_ids:
            own = [p for p in self.poses if p.robot == robot]
            if own:  # a robot that never flew has no trajectory
                rows = [(p.step * step_s, p.x_px, p.y_px, p.heading_rad) for p in own]
                write_tum(truth_file(self.out_dir, robot), rows)
        summary = {
            "steps": steps,
            "mission_s": steps * step_s,
            "wall_s": wall_s,
            "frames": len(self.poses),
            "ended": ended,
            "still_running": list(still_running),
        }
        text = json.dumps(summary, indent=2) + "\n"
        (self.out_dir / CLOCK_FILE).write_text(text, encoding="utf-8")


def read_truth(out_dir: Path, mission: Mission) -> Poses:
    """The true pose of every frame of the run in ``out_dir``, keyed (robot, vertex)."""
    files = {robot: truth_file(out_dir, robot) for robot in mission.robot_ids}
    files = {robot: path for robot, path in files.items() if path.exists()}  # others never flew
    starts = {robot.id: robot.path.start_step for robot in mission.robots}
    poses, _ = read_vertex_poses(files, starts, mission.clock.step_s)
    if not poses:
        raise UwmapError(f"{out_dir}: no truth; was the source given --out {out_dir}?")
    return poses


def read_clock(out_dir: Path) -> dict:
    """The source's summary of the run in ``out_dir``."""
    path = Path(out_dir) / CLOCK_FILE
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UwmapError(
            f"{path}: no clock summary; was the source given --out {out_dir}?"
        ) from None
    except (OSError, ValueError) as exc:
        raise UwmapError(f"{path}: cannot read the clock summary: {exc}") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("steps"), int):
        raise UwmapError(f"{path}: not a clock summary")
    return summary
