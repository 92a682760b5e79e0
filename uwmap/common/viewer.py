"""The live map in Rerun: one small ``Viewer`` Protocol, the flags every process takes.

Every process of a mission logs into ONE Rerun recording: the same application id
(``uwmap``) and a recording id derived from the mission name and the run id, so the
viewer (live) or ``rerun rrd merge`` (afterwards) lays all processes' data side by side.

Two implementations share the Protocol (as kiss-icp's visualizer and its stub):
``RerunViewer`` (``viewer_rerun``) logs; ``NullViewer`` does nothing at about zero cost.
A process builds one with ``viewer_from_args`` and never checks which it got.

Shapes used by the Protocol, in the world frame (scene pixels, x right, y down):

- ``TilePose`` = (x_px, y_px, angle_rad, scale): a vertex's ``pose_world_from_frame``
  (see ``robot_agent/pose.py``); the tile is a frame_px * scale square centred at (x, y),
  its x axis turned by angle_rad from world +x towards world +y. Converted in ONE place:
  ``viewer_rerun.tile_transform``.
- ``EdgeKind`` = "incremental" | "loop" | "inter_robot".
"""

from __future__ import annotations

import argparse
import shutil
import sys
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # VertexRef only for types: common/ must not import a process package
    from uwmap.robot_agent.messages import VertexRef

APPLICATION_ID = "uwmap"
RECORDING_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "uwmap/recording")

EdgeKind = Literal["incremental", "loop", "inter_robot"]
LogLevel = Literal["TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL"]
TilePose = tuple[float, float, float, float]  # x_px, y_px, angle_rad, scale
Edge = tuple["VertexRef", "VertexRef", EdgeKind]


@runtime_checkable
class Viewer(Protocol):
    """What the processes log. Every call is cheap to skip (``NullViewer``)."""

    def set_step(self, step: int, mission_time_s: float) -> None:
        """Stamp everything logged next with timelines ``step`` and ``mission_time``."""

    def log_scene(self, image_gray: np.ndarray, downsample: int = 8) -> None:
        """The source: the scene, reduced ``downsample`` times, as a static backdrop."""

    def log_tile(
        self,
        robot: int,
        owner_ref: VertexRef,
        jpeg_bytes: bytes,
        frame_px: int,
        pose: TilePose | None = None,
    ) -> None:
        """An image now held by ``robot`` (its own or received), logged once as JPEG."""

    def move_tiles(self, robot: int, poses: Mapping[VertexRef, TilePose]) -> None:
        """New pose estimates of ``robot``'s tiles: logs transforms only, never pixels."""

    def log_graph(
        self,
        robot: int,
        vertices: Mapping[VertexRef, tuple[float, float]],
        edges: Sequence[Edge],
    ) -> None:
        """``robot``'s pose graph: vertex positions and edges coloured by kind."""

    def log_pose(self, robot: int, x_px: float, y_px: float, heading_rad: float) -> None:
        """``robot``'s current pose estimate."""

    def log_peer_trajectories(self, robot: int, trajectories: Mapping[int, np.ndarray]) -> None:
        """``robot``'s view of each peer's trajectory (peer id -> N x 2 array, px)."""

    def log_truth(self, robot: int, trajectory: np.ndarray) -> None:
        """``robot``'s true trajectory (N x 2, px), for display only."""

    def log_link(
        self, channel: tuple[int, int], bytes_step: float, capacity: float, backlog: float
    ) -> None:
        """The shaper: bytes sent on ``channel`` this step, its capacity, its queue."""

    def log_event(self, text: str, level: LogLevel = "INFO") -> None:
        """One line in the event log (edge found, image sent, message rejected...)."""

    def send_blueprint(
        self, robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
    ) -> None:
        """The default layout; the launcher sends it once per run."""

    def close(self) -> None:
        """Flush and finish the recording (the .rrd gets its footer)."""


class NullViewer:
    """A viewer that logs nothing: logging off costs one method call per use."""

    def set_step(self, step: int, mission_time_s: float) -> None:
        pass

    def log_scene(self, image_gray: np.ndarray, downsample: int = 8) -> None:
        pass

    def log_tile(
        self,
        robot: int,
        owner_ref: VertexRef,
        jpeg_bytes: bytes,
        frame_px: int,
        pose: TilePose | None = None,
    ) -> None:
        pass

    def move_tiles(self, robot: int, poses: Mapping[VertexRef, TilePose]) -> None:
        pass

    def log_graph(
        self,
        robot: int,
        vertices: Mapping[VertexRef, tuple[float, float]],
        edges: Sequence[Edge],
    ) -> None:
        pass

    def log_pose(self, robot: int, x_px: float, y_px: float, heading_rad: float) -> None:
        pass

    def log_peer_trajectories(self, robot: int, trajectories: Mapping[int, np.ndarray]) -> None:
        pass

    def log_truth(self, robot: int, trajectory: np.ndarray) -> None:
        pass

    def log_link(
        self, channel: tuple[int, int], bytes_step: float, capacity: float, backlog: float
    ) -> None:
        pass

    def log_event(self, text: str, level: LogLevel = "INFO") -> None:
        pass

    def send_blueprint(
        self, robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
    ) -> None:
        pass

    def close(self) -> None:
        pass


def rerun_executable() -> str | None:
    """The ``rerun`` CLI of the installed wheel (beside the interpreter, else on PATH)."""
    # a venv's bin/ is often not on PATH when its python is called by full path
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else shutil.which("rerun")


def recording_id_for(mission: str, run_id: str | None) -> str:
    """The recording id every process of one run shares: a UUIDv5 of mission and run id.

    Deterministic, so processes started separately (by the launcher or by hand) agree
    without talking to each other; without a run id, the mission alone names it.
    """
    return str(uuid.uuid5(RECORDING_NAMESPACE, f"{mission}/{run_id or ''}"))


def add_viewer_args(parser: argparse.ArgumentParser) -> None:
    """The Rerun flags every logging process takes (headless by default).

    Modelled on ``rr.script_add_args``, which we cannot call as is: its ``--connect`` flag
    would collide with the Zenoh ``--connect ENDPOINT`` of ``session.add_connection_args``,
    and it spawns a viewer by default where a mission of many processes wants headless.
    """
    group = parser.add_argument_group("rerun viewer")
    group.add_argument(
        "--viewer",
        action="store_true",
        help="spawn a native Rerun viewer (or reuse the one listening on the default port)",
    )
    group.add_argument(
        "--viewer-url",
        metavar="URL",
        help="stream to a running viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    group.add_argument("--viewer-save", metavar="PATH", help="also write the log to this .rrd")
    group.add_argument(
        "--viewer-off", action="store_true", help="log nothing, not even to the run folder"
    )
    group.add_argument(
        "--run-id",
        metavar="ID",
        help="run this process belongs to; every process of a run passes the same value",
    )


def viewer_from_args(
    args: argparse.Namespace, *, mission: str, process: str, recording_dir: Path | None
) -> Viewer:
    """The viewer the command line asks for.

    Sinks: a spawned viewer (``--viewer``), a running one (``--viewer-url``), a file
    (``--viewer-save``) and, when ``recording_dir`` is given, ``<recording_dir>/<process>.rrd``
    (headless runs are merged into one recording afterwards). No sink, or ``--viewer-off``,
    gives a ``NullViewer``.
    """
    if getattr(args, "viewer_off", False):
        return NullViewer()
    save_paths = [Path(args.viewer_save)] if getattr(args, "viewer_save", None) else []
    if recording_dir is not None:
        save_paths.append(Path(recording_dir) / f"{process}.rrd")
    spawn = bool(getattr(args, "viewer", False))
    url = getattr(args, "viewer_url", None)
    if not (spawn or url or save_paths):
        return NullViewer()
    from uwmap.common.viewer_rerun import RerunViewer  # rerun is heavy: only when used
    from uwmap.common.viewer_thread import BackgroundViewer

    return BackgroundViewer(
        RerunViewer(
            recording_id_for(mission, getattr(args, "run_id", None)),
            process=process,
            spawn=spawn,
            url=url,
            save_paths=save_paths,
            recording_name=f"{mission} {args.run_id}" if getattr(args, "run_id", None) else mission,
        )
    )
