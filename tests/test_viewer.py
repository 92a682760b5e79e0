"""The Rerun viewer, headless: two OS processes log one synthetic mission into one recording,
the run folder is merged, and the merged .rrd is read back and counted.

Run as a script, this file is one of those processes (``python test_viewer.py ROLE ...``).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from helpers import UwmapProcesses, rrd_rows

from uwmap.common.errors import UwmapError
from uwmap.viewer import NullViewer, Viewer
from uwmap.viewer.flags import add_viewer_args, viewer_from_args
from uwmap.viewer.recording import APPLICATION_ID, recording_id_for

MISSION = "synthetic"
RUN_ID = "run-42"
ROBOT = 1
OWN_TILES, RECEIVED_TILES, STEPS, MOVE_EVERY = 5, 3, 10, 3
CHANNELS = [(1, 2), (1, 3), (2, 3)]


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_viewer_args(parser)
    return parser.parse_args(argv)


def _jpeg(seed: int) -> bytes:
    import cv2

    tile = np.random.default_rng(seed).integers(0, 255, (128, 128), dtype=np.uint8)
    return cv2.imencode(".jpg", tile, [cv2.IMWRITE_JPEG_QUALITY, 30])[1].tobytes()


def log_agent(viewer: Viewer) -> dict[str, int]:
    """Robot 1's map over STEPS steps; returns what it logged (the known answer)."""
    from uwmap.common.vertex import VertexRef

    refs = [VertexRef(ROBOT, v) for v in range(OWN_TILES)]
    refs += [VertexRef(2, 100 + v) for v in range(RECEIVED_TILES)]
    transforms: Counter[str] = Counter()
    held: list = []
    for step in range(STEPS):
        viewer.set_step(step, mission_time_s=1.0 * step)
        if step < len(refs):  # one new tile a step: own first, then received ones
            ref = refs[step]
            held.append(ref)
            viewer.log_tile(ROBOT, ref, _jpeg(step), 128, pose=(200.0 + 40 * step, 300.0, 0.0, 1.0))
            transforms[f"{ref.robot}/{ref.vertex}"] += 1
            viewer.log_event(f"image {ref} held", "INFO")
        if step % MOVE_EVERY == MOVE_EVERY - 1:  # the optimizer moved every estimate
            poses = {
                ref: (200.0 + 40 * i + step, 300.0 + step, 0.05 * step, 1.0)
                for i, ref in enumerate(held)
            }
            viewer.move_tiles(ROBOT, poses)
            transforms.update(f"{ref.robot}/{ref.vertex}" for ref in held)
        vertices = {ref: (200.0 + 40 * i, 300.0) for i, ref in enumerate(held)}
        edges = [(held[i], held[i + 1], "incremental") for i in range(len(held) - 1)]
        if len(held) > OWN_TILES:
            edges.append((held[0], held[-1], "inter_robot"))
            edges.append((held[1], held[3], "loop"))
        viewer.log_graph(ROBOT, vertices, edges)
        viewer.log_pose(ROBOT, 200.0 + 40 * step, 300.0, 0.0)
        viewer.log_peer_trajectories(ROBOT, {2: np.array([[0.0, 0.0], [10.0, 5.0 * step]])})
        viewer.log_truth(ROBOT, np.array([[0.0, 0.0], [40.0 * step, 1.0]]))
    return {"tiles": len(refs), **{f"transforms:{k}": n for k, n in transforms.items()}}


def log_shaper(viewer: Viewer) -> dict[str, int]:
    for step in range(STEPS):
        viewer.set_step(step, mission_time_s=1.0 * step)
        for channel in CHANNELS:
            viewer.log_link(channel, bytes_step=500.0 + step, capacity=600.0, backlog=10.0 * step)
    viewer.log_event("message rejected: bad_length", "WARN")
    return {"link_samples": STEPS}


def _child(role: str, run_dir: str) -> None:
    args = _parse(["--run-id", RUN_ID])
    viewer = viewer_from_args(args, mission=MISSION, process=role, recording_dir=Path(run_dir))
    counts = log_agent(viewer) if role == "agent_1" else log_shaper(viewer)
    viewer.close()
    counts["pandas_imported"] = "pandas" in sys.modules  # 42 MB a process, never used
    Path(run_dir, f"{role}.json").write_text(json.dumps(counts))


def _rows(path: Path) -> dict[str, Counter[str]]:
    """entity path -> non-null rows per column, over every chunk of the recording store."""
    import rerun.chunk as rc

    reader = rc.RrdReader(path)
    (store,) = reader.recordings()  # both processes landed in ONE recording
    assert store.recording_id == recording_id_for(MISSION, RUN_ID)
    assert store.application_id == APPLICATION_ID
    rows = rrd_rows(reader, store)
    assert reader.blueprints(), "the launcher's blueprint is in the merged recording"
    return rows


def test_two_processes_one_recording(tmp_path: Path) -> None:
    from uwmap.common.run_layout import RECORDING_FILE
    from uwmap.launch.recording import merge_recordings

    with UwmapProcesses(tmp_path / "logs") as children:
        for role in ("agent_1", "shaper"):
            children.start_argv(role, [sys.executable, __file__, role, str(tmp_path)])
        launcher = viewer_from_args(
            _parse(["--run-id", RUN_ID]), mission=MISSION, process="launch", recording_dir=tmp_path
        )
        launcher.send_blueprint([1, 2, 3], scene_size_px=(1024, 768))
        launcher.close()
        codes = children.wait_all(60)
        assert codes == {"agent_1": 0, "shaper": 0}, children.logs()

    merged = merge_recordings(tmp_path)
    assert merged == tmp_path / RECORDING_FILE
    rows = _rows(merged)
    agent = json.loads((tmp_path / "agent_1.json").read_text())
    shaper = json.loads((tmp_path / "shaper.json").read_text())
    assert not agent.pop("pandas_imported") and not shaper["pandas_imported"]

    tiles = {p: c for p, c in rows.items() if p.startswith(f"/robot_{ROBOT}/mosaic/")}
    images = {p: c["EncodedImage:blob"] for p, c in tiles.items() if c["EncodedImage:blob"]}
    assert len(images) == agent["tiles"] == OWN_TILES + RECEIVED_TILES
    assert set(images.values()) == {1}, "each image is logged exactly once"
    for key, expected in agent.items():
        if key.startswith("transforms:"):
            path = f"/robot_{ROBOT}/mosaic/robot_{key.split(':')[1]}"
            assert tiles[path]["Transform3D:translation"] == expected, path
    assert sum(c["step"] for c in tiles.values()) > 0 and all(
        c["mission_time"] == c["step"] for c in tiles.values()
    ), "tiles are on both timelines"

    for kind in ("incremental", "loop", "inter_robot"):
        assert rows[f"/robot_{ROBOT}/graph/{kind}"]["LineStrips2D:strips"] > 0
    assert rows[f"/robot_{ROBOT}/graph/vertices"]["Points2D:positions"] == STEPS
    assert rows[f"/robot_{ROBOT}/pose"]["Arrows2D:vectors"] == STEPS
    assert rows[f"/robot_{ROBOT}/peers/robot_2"]["LineStrips2D:strips"] == STEPS
    assert rows[f"/robot_{ROBOT}/truth"]["LineStrips2D:strips"] == STEPS
    for a, b in CHANNELS:
        for series in ("bytes", "capacity", "backlog"):
            assert rows[f"/link/{series}/{a}_{b}"]["Scalars:scalars"] == STEPS
    assert rows["/events/agent_1"]["TextLog:text"] == OWN_TILES + RECEIVED_TILES
    assert rows["/events/shaper"]["TextLog:text"] == 1


def test_null_viewer_matches_the_protocol() -> None:
    from uwmap.viewer.background import BackgroundViewer
    from uwmap.viewer.rerun_viewer import RerunViewer

    def public(cls: type) -> dict[str, list[str]]:
        return {
            name: list(inspect.signature(member).parameters)
            for name, member in inspect.getmembers(cls, inspect.isfunction)
            if not name.startswith("_")
        }

    assert public(NullViewer) == public(RerunViewer) == public(Viewer)
    assert public(BackgroundViewer) == public(Viewer)
    assert isinstance(NullViewer(), Viewer)


def test_viewer_from_args_defaults(tmp_path: Path) -> None:
    assert isinstance(
        viewer_from_args(_parse([]), mission=MISSION, process="p", recording_dir=None), NullViewer
    )
    off = _parse(["--viewer-off"])
    assert isinstance(
        viewer_from_args(off, mission=MISSION, process="p", recording_dir=tmp_path), NullViewer
    )
    viewer = viewer_from_args(_parse([]), mission=MISSION, process="p", recording_dir=tmp_path)
    assert not isinstance(viewer, NullViewer)
    viewer.close()
    assert (tmp_path / "p.rrd").is_file()


def test_recording_id_is_shared_per_run() -> None:
    assert recording_id_for("m", "a") == recording_id_for("m", "a")
    assert (
        len({recording_id_for("m", "a"), recording_id_for("m", "b"), recording_id_for("n", "a")})
        == 3
    )


def test_tile_transform_agrees_with_the_camera() -> None:
    """An image point q (Rerun image coordinates) lands where the camera put pixel q - 0.5."""
    from uwmap.mission.paths import Pose
    from uwmap.mosaic_source.camera import frame_to_world
    from uwmap.viewer.rerun_viewer import tile_transform

    pose = Pose(x_px=500.0, y_px=300.0, heading_rad=0.7, scale=1.3)
    translation, quat_xyzw, scale = tile_transform((500.0, 300.0, 0.7, 1.3), 128)
    angle = 2.0 * math.atan2(quat_xyzw[2], quat_xyzw[3])
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    affine = frame_to_world(pose, 128)
    for q in ([64.0, 64.0], [0.0, 0.0], [128.0, 17.0]):
        rerun_world = np.array(translation[:2]) + scale * rot @ np.array(q)
        camera_world = affine @ np.array([q[0] - 0.5, q[1] - 0.5, 1.0])
        np.testing.assert_allclose(rerun_world, camera_world, atol=1e-9)


def test_view_errors_are_one_line(tmp_path: Path) -> None:
    from uwmap.launch.recording import recording_path

    with pytest.raises(UwmapError, match="no such run folder"):
        recording_path(tmp_path / "missing")
    with pytest.raises(UwmapError, match="no recording.rrd"):
        recording_path(tmp_path)


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2])
