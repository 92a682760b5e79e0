"""Where the processes of a run write into its folder (the agents write, the launcher reads)."""

from pathlib import Path

MOSAIC_FILE = "mosaic.png"


def robot_dir(out_dir: Path, robot: int) -> Path:
    """The folder of agent ``robot``'s outputs: graph, trajectories, counters, mosaic."""
    return Path(out_dir) / f"robot_{robot}"


def trajectory_file(robot_folder: Path, owner: int) -> Path:
    """The TUM file of ``owner``'s vertices as a robot's final map holds them."""
    return robot_folder / f"trajectory_robot_{owner}.tum"


def frame_time_s(start_step: int, vertex: int, step_s: float) -> float:
    """Mission time of a robot's vertex: vertex v is its v-th frame, taken at step
    ``start_step + v`` (the TUM timestamp of the vertex)."""
    return (start_step + vertex) * step_s


def vertex_at_time(start_step: int, time_s: float, step_s: float) -> int:
    """Inverse of ``frame_time_s``."""
    return int(round(time_s / step_s)) - start_step
