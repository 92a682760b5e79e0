"""``RerunViewer``: the ``Viewer`` Protocol logged to a Rerun recording stream.

Each process holds its own ``rr.RecordingStream`` (not the global one) with the mission's
application id and the run's recording id, teeing to any of: a spawned or running viewer
(gRPC) and ``.rrd`` files. Images go once as JPEG (``rr.EncodedImage``); afterwards only
their transforms move.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import pyarrow.lib
import rerun as rr

from uwmap.common.frames import wrap_angle
from uwmap.common.vertex import VertexRef
from uwmap.viewer import blueprint as bp
from uwmap.viewer.protocol import Edge, LogLevel, TilePose
from uwmap.viewer.recording import APPLICATION_ID, DEFAULT_URL, rerun_executable


class _NoPandas:
    """A meta path finder for which pandas is not there."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> None:
        if name == "pandas":
            raise ModuleNotFoundError("pandas is kept out of pyarrow here", name=name)


def _pyarrow_without_pandas() -> None:
    """pyarrow imports pandas (42 MB resident in each logging process) the first time it
    converts anything, only to ask whether it was handed a pandas object; a viewer never
    hands it one. Its check is made here with pandas unimportable: pyarrow keeps the
    answer, and pandas stays importable for anyone else."""
    shim = getattr(pyarrow.lib, "_pandas_api", None)
    if shim is None or "pandas" in sys.modules:
        return
    finder = _NoPandas()
    sys.meta_path.insert(0, finder)
    try:
        shim.have_pandas  # noqa: B018 (the property runs the check)
    except Exception:  # another pyarrow: it may import pandas after all
        pass
    finally:
        sys.meta_path.remove(finder)


_pyarrow_without_pandas()  # rerun's import does not convert anything yet
# Arrow's buffers from the C heap, which an agent hands back to the OS every few steps,
# not from mimalloc (pyarrow's default here), which keeps what it freed: in a 16-robot soak
# of 300 steps each agent's peak was 4 MB lower.
pyarrow.lib.set_memory_pool(pyarrow.lib.system_memory_pool())

SCENE_JPEG_QUALITY = 85
POSE_ARROW_PX = 96.0
LINK_FLUSH_STEPS = 10  # the link plot may lag this many steps (half a wall second)
# A tile whose pose moved less than this is not logged again (saves work after small
# re-optimizations; well below a screen pixel at the whole-scene zoom).
MOVE_TOLERANCE_PX = 0.25
MOVE_TOLERANCE_RAD = 0.002
MOVE_TOLERANCE_SCALE = 1e-4


def tile_transform(pose: TilePose, frame_px: int) -> tuple[list[float], list[float], float]:
    """(translation, quat_xyzw, scale) placing a frame_px image at ``pose`` in the world.

    The one place the frame convention meets Rerun. ``mosaic_source/camera.py``: frame pixel
    index (u, v) with centre c = (N - 1) / 2 lands at (x, y) + s R(theta) (u - c, v - c),
    R(a) = [[cos a, -sin a], [sin a, cos a]], theta turning world +x towards +y. Rerun puts
    pixel (u, v) at image coordinates (u + 0.5, v + 0.5), so an image point q lands at
    (x, y) + s R(theta) (q - N / 2) = t + s R(theta) q with t = (x, y) - s R(theta) (N / 2).
    A rotation about +z by theta is that same R in Rerun's 2D view (y down): verified by
    rendering (docs/viewer.md).
    """
    x, y, theta, scale = pose
    half = frame_px / 2.0
    cos, sin = math.cos(theta), math.sin(theta)
    tx = x - scale * (cos * half - sin * half)
    ty = y - scale * (sin * half + cos * half)
    quat_xyzw = [0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0)]
    return [tx, ty, 0.0], quat_xyzw, scale


def _moved(last: TilePose, pose: TilePose) -> bool:
    dtheta = abs(wrap_angle(pose[2] - last[2]))
    return (
        abs(pose[0] - last[0]) > MOVE_TOLERANCE_PX
        or abs(pose[1] - last[1]) > MOVE_TOLERANCE_PX
        or dtheta > MOVE_TOLERANCE_RAD
        or abs(pose[3] - last[3]) > MOVE_TOLERANCE_SCALE
    )


def _ref_keys(refs: Iterable[VertexRef], count: int) -> np.ndarray:
    """One int64 per vertex reference (robot in the high 32 bits), for numpy lookups."""
    return np.fromiter((ref.key for ref in refs), np.int64, count)


class RerunViewer:
    """Logs the live map of one process into the run's shared recording."""

    def __init__(
        self,
        recording_id: str,
        *,
        process: str,
        spawn: bool = False,
        url: str | None = None,
        save_paths: Sequence[Path] = (),
        part_paths: Sequence[Path] = (),
        recording_name: str | None = None,
    ) -> None:
        self.process = process
        self.recording_id = recording_id
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        sinks: list[rr.GrpcSink | rr.FileSink] = []
        if url is None and spawn:
            # reuses a viewer already listening on the port (every process may ask)
            rr.spawn(connect=False, executable_path=rerun_executable(), recording=self._rec)
            url = DEFAULT_URL
        if url is not None:
            sinks.append(rr.GrpcSink(url))
        # A file's footer is a manifest with a row per chunk (every tile's every move is a
        # chunk), which Rerun keeps in memory until the file closes and then builds in one
        # go: 1-3 KB a chunk. A run's part files go without one (``part_paths``); `rerun
        # rrd merge` writes the merged recording's (launch.recording.merge_recordings).
        files = [(path, True) for path in save_paths] + [(path, False) for path in part_paths]
        for path, footer in files:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path), write_footer=footer))
        self._rec.set_sinks(*sinks)
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._tile_frame_px: dict[tuple[int, VertexRef], int] = {}
        self._tile_pose: dict[tuple[int, VertexRef], TilePose] = {}  # last logged
        self._pending_pose: dict[tuple[int, VertexRef], TilePose] = {}  # before its image
        self._channels: set[tuple[int, int]] = set()
        self._pose_styled: set[int] = set()
        # link samples wait here and go out as columns every LINK_FLUSH_STEPS steps: one
        # call per series instead of one per sample (the shaper logs 3 per channel a step)
        self._link_samples: dict[str, list[tuple[int, float, float]]] = {}
        self._step = 0
        self._mission_time_s = 0.0
        self._link_flushed_step = 0
        self._closed = False

    # --- time ------------------------------------------------------------------------

    def set_step(self, step: int, mission_time_s: float) -> None:
        self._rec.set_time("step", sequence=step)
        self._rec.set_time("mission_time", duration=mission_time_s)
        self._step, self._mission_time_s = step, mission_time_s
        if step - self._link_flushed_step >= LINK_FLUSH_STEPS:
            self._flush_link()

    # --- the source ------------------------------------------------------------------

    def log_scene(self, image_gray: np.ndarray, downsample: int = 8) -> None:
        height, width = image_gray.shape[:2]
        small = cv2.resize(
            np.clip(image_gray, 0, 255).astype(np.uint8),
            (max(1, width // downsample), max(1, height // downsample)),
            interpolation=cv2.INTER_AREA,
        )
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, SCENE_JPEG_QUALITY])
        if not ok:
            raise ValueError("the scene could not be JPEG-encoded")
        sx, sy = width / small.shape[1], height / small.shape[0]
        # world (0, 0) is the CENTRE of the top-left scene pixel: its corner is at -0.5
        self._rec.log(
            bp.SCENE,
            rr.EncodedImage(
                contents=jpeg.tobytes(),
                media_type="image/jpeg",
                opacity=bp.SCENE_OPACITY,
                draw_order=bp.SCENE_DRAW_ORDER,
            ),
            rr.Transform3D(translation=[-0.5, -0.5, 0.0], scale=[sx, sy, 1.0]),
            static=True,
        )

    # --- an agent's map --------------------------------------------------------------

    def log_tile(
        self,
        robot: int,
        owner_ref: VertexRef,
        jpeg_bytes: bytes,
        frame_px: int,
        pose: TilePose | None = None,
    ) -> None:
        key = (robot, owner_ref)
        if key in self._tile_frame_px:
            return  # an image is logged once; later only its transform
        self._tile_frame_px[key] = frame_px
        path = bp.tile_path(robot, owner_ref.robot, owner_ref.vertex)
        order = bp.TILE_DRAW_ORDER + 1e-3 * len(self._tile_frame_px)
        image = rr.EncodedImage(contents=jpeg_bytes, media_type="image/jpeg", draw_order=order)
        pose = pose if pose is not None else self._pending_pose.pop(key, None)
        if pose is None:
            self._rec.log(path, image)
            return
        self._rec.log(path, image, self._tile_transform(pose, frame_px))  # one call, one row
        self._tile_pose[key] = pose

    def move_tiles(self, robot: int, poses: Mapping[VertexRef, TilePose]) -> None:
        for ref, pose in poses.items():
            key = (robot, ref)
            frame_px = self._tile_frame_px.get(key)
            if frame_px is None:
                self._pending_pose[key] = pose  # its image may come later
                continue
            last = self._tile_pose.get(key)
            if last is None or _moved(last, pose):
                path = bp.tile_path(robot, ref.robot, ref.vertex)
                self._log_tile_transform(path, key, pose, frame_px)

    @staticmethod
    def _tile_transform(pose: TilePose, frame_px: int) -> rr.Transform3D:
        translation, quat_xyzw, scale = tile_transform(pose, frame_px)
        # from_fields writes only these three components (the constructor clears the rest)
        return rr.Transform3D.from_fields(
            translation=translation,
            quaternion=rr.Quaternion(xyzw=quat_xyzw),
            scale=[scale, scale, 1.0],
        )

    def _log_tile_transform(
        self, path: str, key: tuple[int, VertexRef], pose: TilePose, frame_px: int
    ) -> None:
        self._rec.log(path, self._tile_transform(pose, frame_px))
        self._tile_pose[key] = pose

    def log_graph(
        self,
        robot: int,
        vertices: Mapping[VertexRef, tuple[float, float]],
        edges: Sequence[Edge],
    ) -> None:
        # vectorised: a graph of ~1000 edges is logged every step (hashing VertexRefs is slow)
        xy = np.asarray(list(vertices.values()), dtype=np.float32).reshape(-1, 2)
        keys = _ref_keys(vertices, len(xy))
        palette = np.asarray(bp.ROBOT_COLORS, dtype=np.uint8)
        self._rec.log(
            bp.graph_path(robot, "vertices"),
            rr.Points2D(
                xy,
                colors=palette[((keys >> 32) - 1) % len(palette)],
                radii=rr.Radius.ui_points(2.0),
                draw_order=bp.GRAPH_DRAW_ORDER,
            ),
        )
        order = np.argsort(keys)
        sorted_keys = keys[order]
        known = np.ones(len(edges), dtype=bool)
        index = []
        for end in (0, 1):
            end_keys = _ref_keys((edge[end] for edge in edges), len(edges))
            slot = np.searchsorted(sorted_keys, end_keys).clip(0, max(len(keys) - 1, 0))
            if len(keys):
                known &= sorted_keys[slot] == end_keys
                index.append(order[slot])
            else:
                known[:] = False
                index.append(slot)
        kinds = np.asarray([edge[2] for edge in edges], dtype=object)
        for kind in bp.EDGE_KINDS:
            chosen = known & (kinds == kind)
            strips = np.stack([xy[index[0][chosen]], xy[index[1][chosen]]], axis=1)  # (M, 2, 2)
            self._rec.log(
                bp.graph_path(robot, kind),
                rr.LineStrips2D(
                    strips,
                    colors=bp.EDGE_COLORS[kind],
                    radii=rr.Radius.ui_points(1.0 if kind == "incremental" else 1.5),
                    draw_order=bp.GRAPH_DRAW_ORDER,
                ),
            )

    def log_pose(self, robot: int, x_px: float, y_px: float, heading_rad: float) -> None:
        # heading as in mission/paths.py: from +x towards +y (y down)
        vector = [POSE_ARROW_PX * math.cos(heading_rad), POSE_ARROW_PX * math.sin(heading_rad)]
        path = bp.pose_path(robot)
        if robot not in self._pose_styled:  # the style once, as static data
            self._pose_styled.add(robot)
            self._rec.log(
                path,
                rr.Arrows2D.from_fields(
                    colors=bp.robot_color(robot),
                    radii=rr.Radius.ui_points(3.0),
                    labels=f"robot {robot}",
                    draw_order=bp.POSE_DRAW_ORDER,
                ),
                static=True,
            )
        self._rec.log(path, rr.Arrows2D.from_fields(origins=[[x_px, y_px]], vectors=[vector]))

    def log_peer_trajectories(self, robot: int, trajectories: Mapping[int, np.ndarray]) -> None:
        for peer, trajectory in trajectories.items():
            self._rec.log(
                bp.peer_path(robot, peer),
                rr.LineStrips2D(
                    [np.asarray(trajectory, dtype=np.float32).reshape(-1, 2)],
                    colors=bp.robot_color(peer),
                    radii=rr.Radius.ui_points(1.5),
                    draw_order=bp.GRAPH_DRAW_ORDER,
                ),
            )

    def log_truth(self, robot: int, trajectory: np.ndarray) -> None:
        self._rec.log(
            bp.truth_path(robot),
            rr.LineStrips2D(
                [np.asarray(trajectory, dtype=np.float32).reshape(-1, 2)],
                colors=bp.TRUTH_COLOR,
                radii=rr.Radius.ui_points(1.0),
                draw_order=bp.TRUTH_DRAW_ORDER,
            ),
        )

    # --- the shaper ------------------------------------------------------------------

    def log_link(
        self, channel: tuple[int, int], bytes_step: float, capacity: float, backlog: float
    ) -> None:
        a, b = sorted(channel)
        if (a, b) not in self._channels:  # series styles once, as static data
            self._channels.add((a, b))
            color = bp.ROBOT_COLORS[len(self._channels) % len(bp.ROBOT_COLORS)]
            name = f"{a}-{b}"
            self._rec.log(
                bp.link_path("bytes", channel),
                rr.SeriesLines(colors=color, names=name),
                static=True,
            )
            self._rec.log(
                bp.link_path("capacity", channel),
                rr.SeriesLines(colors=bp.CAPACITY_COLOR, names=f"capacity {name}", widths=1.0),
                static=True,
            )
            self._rec.log(
                bp.link_path("backlog", channel),
                rr.SeriesLines(colors=color, names=name),
                static=True,
            )
        for series, value in (("bytes", bytes_step), ("capacity", capacity), ("backlog", backlog)):
            samples = self._link_samples.setdefault(bp.link_path(series, channel), [])
            samples.append((self._step, self._mission_time_s, float(value)))

    def _flush_link(self) -> None:
        """Send the buffered link samples, one column batch per series."""
        for path, samples in self._link_samples.items():
            if not samples:
                continue
            steps, times, values = zip(*samples, strict=True)
            self._rec.send_columns(
                path,
                indexes=[
                    rr.TimeColumn("step", sequence=steps),
                    rr.TimeColumn("mission_time", duration=times),
                ],
                columns=rr.Scalars.columns(scalars=values),
            )
            samples.clear()
        self._link_flushed_step = self._step

    # --- everyone --------------------------------------------------------------------

    def log_event(self, text: str, level: LogLevel = "INFO") -> None:
        self._rec.log(bp.event_path(self.process), rr.TextLog(text, level=level))

    def send_blueprint(
        self, robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
    ) -> None:
        self._rec.send_blueprint(bp.default_blueprint(robot_ids, scene_size_px))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._flush_link()
        self._rec.flush()
        self._rec.disconnect()  # drops the sinks: a file sink writes its footer
