"""The run folder, named once: every process and the launcher write and read it through
these names.

    <run>/mission.toml                     the mission as it was used
    <run>/logs/<process>.log               each child's output (uwmap run)
    <run>/access/acl.json5                 the access control a run enforced (uwmap run; the
                                           passwords beside it are deleted at its end)
    <run>/truth/robot_<r>.tum, clock.json   the true trajectories, the clock's summary (source)
    <run>/link_stats.jsonl, link_totals.json   the shaper's accounting
    <run>/robot_<r>/graph.g2o, trajectory_robot_<o>.tum, counters.json, mosaic.png,
                   estimates_over_time.npz
    <run>/robot_<r>/input.log              what the agent acted on, step by step (it resumes
                                           from it after a crash; robot_agent/input_log.py)
    <run>/metrics.json, report.md, errors.png, bandwidth.png, mosaic.png
    <run>/<process>.rrd -> recording.rrd   the Rerun recording, merged after the run
    <run>/experiment.json, table.md        uwmap experiment (one sub-folder per strategy)
    <sweep>/sweep.json, sweep.md, plots, cells/<cell>/   uwmap sweep (a run folder per cell)
"""

from pathlib import Path

MISSION_FILE = "mission.toml"
MOSAIC_FILE = "mosaic.png"  # a robot's final mosaic, and the launcher's sheet of them all
LINK_STATS_FILE = "link_stats.jsonl"  # one JSON object per channel per step
LINK_TOTALS_FILE = "link_totals.json"  # end-to-end totals and refusals by reason
CLOCK_FILE = "clock.json"  # the source's summary: steps run, mission and wall seconds
RECORDING_FILE = "recording.rrd"
COUNTERS_FILE = "counters.json"
INPUT_LOG_FILE = "input.log"  # an agent's append-only log of each step's inputs
GRAPH_FILE = "graph.g2o"
ESTIMATE_HISTORY_FILE = "estimates_over_time.npz"  # an agent's estimates every few steps
METRICS_FILE = "metrics.json"
REPORT_FILE = "report.md"
ERRORS_PLOT = "errors.png"
BANDWIDTH_PLOT = "bandwidth.png"
EXPERIMENT_FILE = "experiment.json"
TABLE_FILE = "table.md"


def mission_file(run_dir: Path) -> Path:
    return Path(run_dir) / MISSION_FILE


def logs_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "logs"


def access_dir(run_dir: Path) -> Path:
    """Each process's credentials, the dictionary and the ACL (``common/access.py``)."""
    return Path(run_dir) / "access"


def truth_file(run_dir: Path, robot: int) -> Path:
    """The TUM file of ``robot``'s true trajectory."""
    return Path(run_dir) / "truth" / f"robot_{robot}.tum"


def report_file(run_dir: Path) -> Path:
    return Path(run_dir) / REPORT_FILE


def robot_dir(out_dir: Path, robot: int) -> Path:
    """The folder of agent ``robot``'s outputs: graph, trajectories, counters, mosaic."""
    return Path(out_dir) / f"robot_{robot}"


def input_log_file(robot_folder: Path) -> Path:
    """The agent's input log in its robot folder (``robot_agent/input_log.py``)."""
    return Path(robot_folder) / INPUT_LOG_FILE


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


# uwmap sweep: one folder per cell under <sweep>/cells/, each a run folder of `uwmap run`
#     <sweep>/sweep.json, sweep.md, sweep_rate.png, sweep_loss.png, sweep_bytes.png,
#     sweep_time.png
#     <sweep>/cells/<cell>/run.log (the child's stdout and stderr), then its run folder
SWEEP_FILE = "sweep.json"
SWEEP_TABLE_FILE = "sweep.md"
SWEEP_RATE_PLOT = "sweep_rate.png"
SWEEP_LOSS_PLOT = "sweep_loss.png"
SWEEP_BYTES_PLOT = "sweep_bytes.png"
SWEEP_TIME_PLOT = "sweep_time.png"
SWEEP_CELLS_DIR = "cells"
RUN_LOG_FILE = "run.log"


def sweep_cell_dir(sweep_dir: Path, cell: str) -> Path:
    """The run folder of one cell of a sweep."""
    return Path(sweep_dir) / SWEEP_CELLS_DIR / cell
