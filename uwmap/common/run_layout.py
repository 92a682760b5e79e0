"""Where the processes of a run write into its folder (the agents write, the launcher reads)."""

from pathlib import Path


def robot_dir(out_dir: Path, robot: int) -> Path:
    """The folder of agent ``robot``'s outputs: graph, trajectories, counters, mosaic."""
    return Path(out_dir) / f"robot_{robot}"


def trajectory_file(robot_folder: Path, owner: int) -> Path:
    """The TUM file of ``owner``'s vertices as a robot's final map holds them."""
    return robot_folder / f"trajectory_robot_{owner}.tum"
